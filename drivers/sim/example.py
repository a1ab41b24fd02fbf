"""A ready-made simulated rig (a plain dict in the rig file's format, docs/CONTRACT.md):
a UR5, a 7x5 ChArUco board, one wrist camera and one fixed camera with lens distortion.
Used by tests and the demo; ``yaml.safe_dump(example_rig())`` is a valid rig file."""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf


def _T(rotvec, t) -> list:
    T = np.eye(4)
    T[:3, :3] = tf.exp_so3(np.asarray(rotvec, dtype=float))
    T[:3, 3] = t
    return np.round(T, 12).tolist()


def _look_at(eye, target, up=(0.0, 0.0, 1.0)) -> list:
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return np.round(T, 12).tolist()


def example_rig(width: int = 1280, height: int = 720, wrist_dist=None, fixed_dist=None) -> dict:
    """The example rig; image size and distortion coefficients can be changed."""
    s = width / 1280.0
    wrist_dist = [-0.12, 0.08, 0.0006, -0.0004, -0.02] if wrist_dist is None else list(wrist_dist)
    fixed_dist = [0.09, -0.21, -0.0005, 0.0008, 0.11] if fixed_dist is None else list(fixed_dist)
    return {
        "board": {"type": "charuco", "squares": [7, 5], "square_length_m": 0.04, "marker_length_m": 0.03,
                  "dictionary": "DICT_5X5_100", "legacy_pattern": False},
        "robot": {"driver": "sim"},
        "cameras": {
            "wrist": {
                "mount": "wrist", "driver": "sim",
                # camera beside the flange, looking along the tool axis, slightly rotated
                "true_pose": _T([0.03, -0.05, -1.52], [0.002, -0.075, 0.035]),
                "intrinsics": {"size": [width, height],
                               "K": [[910.0 * s, 0, 641.5 * s], [0, 908.0 * s, 358.7 * s], [0, 0, 1]],
                               "dist": wrist_dist},
            },
            "fixed": {
                "mount": "fixed", "driver": "sim",
                # on a post beside the robot, looking down at the work area in front of it
                "true_pose": _look_at([-0.45, 0.42, 0.62], [-0.38, -0.08, 0.02]),
                "intrinsics": {"size": [width, height],
                               "K": [[1050.0 * s, 0, 636.2 * s], [0, 1049.0 * s, 362.4 * s], [0, 0, 1]],
                               "dist": fixed_dist},
            },
        },
    }

"""Messages on Foxglove's well-known schemas (JSON encoding), so a recording opens in Foxglove
with the images, the detected corners over them, the camera calibrations and the frame tree.

Every function returns a plain dict that validates against the matching schema in
:mod:`recordings.schemas`; ``bytes`` fields are base64 strings.
"""

from __future__ import annotations

import base64

import numpy as np
from hybrid_handeye import transforms as tf

GREEN = {"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0}
RED = {"r": 1.0, "g": 0.2, "b": 0.1, "a": 1.0}
WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
SHADE = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.6}
CLEAR = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}


def timestamp(ns: int) -> dict:
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def timestamp_ns(t: dict) -> int:
    return int(t["sec"]) * 1_000_000_000 + int(t["nsec"])


def compressed_image(camera: str, time_ns: int, data: bytes, image_format: str) -> dict:
    return {
        "timestamp": timestamp(time_ns),
        "frame_id": camera,
        "data": base64.b64encode(data).decode("ascii"),
        "format": image_format,
    }


def image_bytes(msg: dict) -> bytes:
    return base64.b64decode(msg["data"])


def distortion_model(dist) -> tuple[str, list[float]]:
    """Foxglove's model name and coefficients for OpenCV's distortion vector: 4 or 5 values are
    ``plumb_bob`` (k1 k2 p1 p2 k3); 8 or more are ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5
    k6; the thin-prism and tilt terms of 12 and 14 have no Foxglove model and are left out: the
    viewer's undistortion is approximate for those, the recording's metadata keeps them all)."""
    d = [float(v) for v in np.asarray(dist, dtype=float).ravel()]
    if len(d) <= 5:
        return "plumb_bob", d + [0.0] * (5 - len(d))
    return "rational_polynomial", (d + [0.0] * 8)[:8]


def camera_calibration(camera: str, time_ns: int, intrinsics: dict) -> dict:
    """From ``{size: [w, h], K: 3x3, dist: [...]}`` (the rig file's intrinsics)."""
    K = np.asarray(intrinsics["K"], dtype=float).reshape(3, 3)
    w, h = (int(v) for v in intrinsics["size"])
    model, D = distortion_model(intrinsics.get("dist", [0, 0, 0, 0, 0]))
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "timestamp": timestamp(time_ns),
        "frame_id": camera,
        "width": w,
        "height": h,
        "distortion_model": model,
        "D": D,
        "K": [float(v) for v in K.ravel()],
        "R": [float(v) for v in np.eye(3).ravel()],
        "P": [float(v) for v in P.ravel()],
    }


def frame_transform(parent: str, child: str, T: np.ndarray, time_ns: int) -> dict:
    """``T`` is T_parent_child (4x4, metres)."""
    T = np.asarray(T, dtype=float)
    q = tf.quat_from_matrix(tf.orthonormalize(T[:3, :3]))  # x, y, z, w
    return {
        "timestamp": timestamp(time_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
        "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


def transform_matrix(msg: dict) -> np.ndarray:
    """T_parent_child of a FrameTransform message."""
    r, t = msg["rotation"], msg["translation"]
    T = np.eye(4)
    T[:3, :3] = tf.matrix_from_quat([r["x"], r["y"], r["z"], r["w"]])
    T[:3, 3] = [t["x"], t["y"], t["z"]]
    return T


def corner_annotations(time_ns: int, corners_px, accepted: bool, label: str) -> dict:
    """The detected corners as points (green when the view was accepted, red when rejected) and a
    one-line label in the top-left corner. OpenCV puts (0, 0) at the centre of the top-left pixel,
    Foxglove at its top-left corner: the points are shifted by half a pixel."""
    ts = timestamp(time_ns)
    pts = np.asarray(corners_px, dtype=float).reshape(-1, 2) + 0.5
    colour = GREEN if accepted else RED
    points = []
    if len(pts):
        points.append({
            "timestamp": ts,
            "type": 1,
            "points": [{"x": float(x), "y": float(y)} for x, y in pts],
            "outline_color": colour,
            "outline_colors": [],
            "fill_color": colour,
            "thickness": 4.0,
        })
    texts = [{
        "timestamp": ts,
        "position": {"x": 8.0, "y": 24.0},
        "text": label,
        "font_size": 18.0,
        "text_color": WHITE,
        "background_color": SHADE,
    }]
    return {"circles": [], "points": points, "texts": texts}

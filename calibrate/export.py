"""Exports of a :class:`~calibrate.result.CalibrationResult` for other tools: ROS 2 and JSON.

- ``ros2_static_tf.sh``: one ``ros2 run tf2_ros static_transform_publisher`` line per camera, in
  the named-argument form of ROS 2 Humble and later (``--x .. --qw .. --frame-id P
  --child-frame-id C``), the rotation as a quaternion.
- ``calibration.launch.py``: the same publishers as a ROS 2 Python launch file.
- ``calibration.urdf.xacro``: a xacro macro ``handeye_cameras`` with one ``<joint type="fixed">``
  per camera (``<origin xyz rpy>``, rpy = fixed-axis roll about x, then pitch about y, then yaw
  about z: ``R = Rz(yaw) Ry(pitch) Rx(roll)``, as URDF defines it); its parameters are the parent
  link names, so ``<xacro:handeye_cameras tcp="tool0" base="base"/>`` places the cameras on a
  UR description (ur_description's ``base`` is the controller's base frame; its ``base_link``
  is turned 180 degrees about z from it; ``tool0`` is the flange, equal to the controller's TCP
  only when the TCP offset set on the pendant is zero).
- ``calibration_joints.urdf``: the same joints and camera links as plain URDF to paste into a
  robot description.
- ``calibration.json``: every camera's matrix, translation, quaternion, rotation vector, rpy,
  1-sigma and covariance.

Every export is the transform that goes with the controller's reported TCP poses
(:func:`calibrate.result.deploy_with_reported_poses`); where the solve estimated the arm's
kinematic corrections, the physical transform is written beside it (JSON ``physical``, a
commented line in the others), named as such: it holds only with those corrections applied.

Frame names are the contract's (``tcp``, ``base``, camera names) unless ``frames`` maps them,
e.g. ``{"tcp": "tool0", "base": "base", "wrist": "wrist_camera_optical_frame"}``. The
camera frames are OpenCV optical frames (x right, y down, z forward), which is ROS's
``*_optical_frame`` convention (REP 103), not a ROS body frame (x forward).

Numbers are written with Python's shortest round-trip float repr, so parsing an export back
gives the matrix to machine precision.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.export_ros2 import write_ros2_exports
from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult
from hybrid_handeye.recordings.model import plain

# beside the transform to deploy (the one that goes with the controller's reported TCP poses), the
# physical one where the solve corrected the arm's kinematics: named so nobody deploys it by mistake
PHYSICAL_TEXT = ("physical transform: only with the arm's kinematic corrections (calibration.yaml "
                 "robot_kinematics.correction) applied to the robot description")
URDF_RPY_SEQ = "xyz"  # extrinsic x, then y, then z: URDF's fixed-axis roll-pitch-yaw


def _num(v: float) -> str:
    v = float(v)
    if v == 0.0:
        v = 0.0  # no "-0.0"
    return repr(v)


def frame_name(name: str, frames: Mapping[str, str] | None) -> str:
    """The exported name of contract frame ``name`` (``frames`` maps contract names to yours)."""
    return (frames or {}).get(name, name)


def _cameras(result: CalibrationResult) -> list[CameraResult]:
    return [result.cameras[k] for k in result.cameras]


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """URDF roll, pitch, yaw (radians) of rotation ``R``: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    R = tf.orthonormalize(np.asarray(R, dtype=float))
    # Closed form (no scipy warning at gimbal lock): pitch from R[2, 0]; roll and yaw from the
    # rest, or, at pitch = +-90 degrees, roll = 0 and yaw carries the whole remaining rotation.
    sp = -np.clip(R[2, 0], -1.0, 1.0)
    pitch = float(np.arcsin(sp))
    cp = np.hypot(R[0, 0], R[1, 0])
    if cp > 1e-9:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    else:
        roll = 0.0
        pitch = float(np.arctan2(-R[2, 0], cp))
        yaw = float(np.arctan2(-R[0, 1], R[1, 1]))
    return np.array([roll, pitch, yaw])


def matrix_from_rpy(rpy) -> np.ndarray:
    """Inverse of :func:`rpy_from_matrix`."""
    return tf.matrix_from_euler(rpy, URDF_RPY_SEQ)


# ---------------------------------------------------------------- ROS 2 static TF -----------------------
def static_tf_arguments(cam: CameraResult, frames: Mapping[str, str] | None = None, T=None) -> list[str]:
    """``static_transform_publisher`` arguments (ROS 2 Humble+ named form) for one camera (``T``:
    another transform of it, e.g. its physical one; None: ``cam.T``)."""
    T = np.asarray(cam.T if T is None else T, dtype=float)
    q = tf.quat_from_matrix(T[:3, :3])
    args = []
    for key, v in zip(("--x", "--y", "--z"), T[:3, 3]):
        args += [key, _num(v)]
    for key, v in zip(("--qx", "--qy", "--qz", "--qw"), q):
        args += [key, _num(v)]
    args += ["--frame-id", frame_name(cam.parent, frames), "--child-frame-id", frame_name(cam.name, frames)]
    return args


def static_tf_commands(result: CalibrationResult, frames: Mapping[str, str] | None = None) -> list[str]:
    """One shell command line per camera."""
    return ["ros2 run tf2_ros static_transform_publisher " + " ".join(static_tf_arguments(c, frames))
            for c in _cameras(result)]


def _sigma_text(cam: CameraResult) -> str:
    if cam.sigma_rotation_deg is None or cam.sigma_translation_mm is None:
        return "1-sigma not estimated"
    return f"1-sigma {cam.sigma_translation_mm:.3f} mm, {cam.sigma_rotation_deg:.4f} deg"


def static_tf_script(result: CalibrationResult, frames: Mapping[str, str] | None = None) -> str:
    lines = ["#!/bin/sh",
             f"# hybrid-handeye calibration (method {result.method}, {result.samples_used} samples).",
             "# One static transform per camera; camera frames are OpenCV optical frames",
             "# (x right, y down, z forward). Each publisher runs in the background.", ""]
    for cam, cmd in zip(_cameras(result), static_tf_commands(result, frames)):
        lines.append(f"# T_{cam.parent}_{cam.name} ({cam.mount} camera, {_sigma_text(cam)})")
        lines.append(cmd + " &")
        if cam.T_physical is not None:
            phys = " ".join(static_tf_arguments(cam, frames, cam.T_physical))
            lines += [f"# {PHYSICAL_TEXT}, instead of the line above:",
                      f"#   ros2 run tf2_ros static_transform_publisher {phys} &"]
    lines += ["wait", ""]
    return "\n".join(lines)


def launch_file(result: CalibrationResult, frames: Mapping[str, str] | None = None) -> str:
    """A ROS 2 Python launch file starting one static transform publisher per camera."""
    nodes = []
    for cam in _cameras(result):
        a = static_tf_arguments(cam, frames)
        pairs = "".join(f"                {_py(a[i])}, {_py(a[i + 1])},\n" for i in range(0, len(a), 2))
        node_name = f"handeye_{frame_name(cam.name, frames)}_tf".replace("-", "_").replace("/", "_")
        # one option per line: the file passes a linter (ruff, flake8) in a project that keeps it
        physical = "" if cam.T_physical is None else (
            f"        # {PHYSICAL_TEXT}: arguments\n        #   "
            + " ".join(static_tf_arguments(cam, frames, cam.T_physical)) + "\n")
        nodes.append(
            physical + f"        # T_{cam.parent}_{cam.name} ({_sigma_text(cam)})\n"
            "        Node(\n"
            '            package="tf2_ros",\n'
            '            executable="static_transform_publisher",\n'
            f"            name={_py(node_name)},\n"
            f"            arguments=[\n{pairs}            ],\n"
            "        ),"
        )
    return (
        f'"""Static transforms from hybrid-handeye (method {result.method}, {result.samples_used} samples)."""\n\n'
        "from launch import LaunchDescription\n"
        "from launch_ros.actions import Node\n\n\n"
        "def generate_launch_description() -> LaunchDescription:\n"
        '    """One static transform publisher per calibrated camera."""\n'
        "    return LaunchDescription([\n" + "\n".join(nodes) + "\n    ])\n"
    )


def _py(text: str) -> str:
    """A double-quoted Python string literal (the common linters' preferred quote)."""
    return json.dumps(str(text))


# ---------------------------------------------------------------- URDF ----------------------------------
def urdf_origin(T: np.ndarray) -> tuple[str, str]:
    """``(xyz, rpy)`` attribute strings of a URDF ``<origin>`` for transform ``T``."""
    T = np.asarray(T, dtype=float)
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(v) for v in rpy_from_matrix(T[:3, :3]))
    return xyz, rpy


def _joint_xml(cam: CameraResult, parent: str, child: str, indent: str) -> str:
    xyz, rpy = urdf_origin(cam.T)
    physical = ""
    if cam.T_physical is not None:
        pxyz, prpy = urdf_origin(cam.T_physical)
        physical = f"{indent}<!-- {PHYSICAL_TEXT}: <origin xyz=\"{pxyz}\" rpy=\"{prpy}\"/> -->\n"
    return physical + (
        f"{indent}<!-- T_{cam.parent}_{cam.name}: {cam.mount} camera, OpenCV optical frame; {_sigma_text(cam)} -->\n"
        f"{indent}<link name={quoteattr(child)}/>\n"
        f"{indent}<joint name={quoteattr(f'{parent}_to_{child}')} type=\"fixed\">\n"
        f"{indent}  <parent link={quoteattr(parent)}/>\n"
        f"{indent}  <child link={quoteattr(child)}/>\n"
        f"{indent}  <origin xyz=\"{xyz}\" rpy=\"{rpy}\"/>\n"
        f"{indent}</joint>\n"
    )


def urdf_snippet(result: CalibrationResult, frames: Mapping[str, str] | None = None) -> str:
    """Plain URDF: the camera links and fixed joints, wrapped in ``<robot>`` so it parses."""
    body = "".join(_joint_xml(c, frame_name(c.parent, frames), frame_name(c.name, frames), "  ")
                   for c in _cameras(result))
    return (
        '<?xml version="1.0"?>\n'
        f"<!-- hybrid-handeye calibration (method {result.method}). Paste the links and joints into your\n"
        "     robot description; the parent links must exist there. -->\n"
        '<robot name="handeye_calibration">\n' + body + "</robot>\n"
    )


def xacro_macro(result: CalibrationResult, frames: Mapping[str, str] | None = None) -> str:
    """A xacro macro ``handeye_cameras`` whose parameters ``tcp`` and ``base`` name the parent links."""
    tcp, base = frame_name("tcp", frames), frame_name("base", frames)
    body = "".join(_joint_xml(c, "${" + c.parent + "}", frame_name(c.name, frames), "    ")
                   for c in _cameras(result))
    return (
        '<?xml version="1.0"?>\n'
        f"<!-- hybrid-handeye calibration (method {result.method}). Use:\n"
        '       <xacro:include filename="calibration.urdf.xacro"/>\n'
        f'       <xacro:handeye_cameras tcp="{tcp}" base="{base}"/> -->\n'
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        f'  <xacro:macro name="handeye_cameras" params="tcp:={tcp} base:={base}">\n'
        + body + "  </xacro:macro>\n</robot>\n"
    )


# ---------------------------------------------------------------- JSON ----------------------------------
def to_json_dict(result: CalibrationResult, frames: Mapping[str, str] | None = None) -> dict:
    cams = {}
    for cam in _cameras(result):
        T = np.asarray(cam.T, dtype=float)
        entry = {
            "mount": cam.mount,
            "parent": cam.parent,
            "parent_frame": frame_name(cam.parent, frames),
            "child_frame": frame_name(cam.name, frames),
            "transform": f"T_{cam.parent}_{cam.name}",
            "matrix": T.tolist(),
            "translation_m": T[:3, 3].tolist(),
            "quaternion_xyzw": tf.quat_from_matrix(T[:3, :3]).tolist(),
            "rotation_vector_rad": tf.log_so3(T[:3, :3]).tolist(),
            "rpy_rad": rpy_from_matrix(T[:3, :3]).tolist(),
            "sigma": None if cam.sigma_rotation_deg is None or cam.sigma_translation_mm is None else
            {"rotation_deg": float(cam.sigma_rotation_deg), "translation_mm": float(cam.sigma_translation_mm)},
        }
        if cam.T_physical is not None:
            P = cam.T_physical
            entry["physical"] = {"note": PHYSICAL_TEXT, "matrix": P.tolist(), "translation_m": P[:3, 3].tolist(),
                                 "quaternion_xyzw": tf.quat_from_matrix(P[:3, :3]).tolist(),
                                 "rpy_rad": rpy_from_matrix(P[:3, :3]).tolist()}
        if cam.covariance is not None:
            entry["covariance_dt_dphi"] = np.asarray(cam.covariance, dtype=float).tolist()
        if cam.intrinsics is not None:
            entry["intrinsics"] = plain(cam.intrinsics)
        cams[cam.name] = entry
    return {"cameras": cams, "method": result.method, "samples_used": int(result.samples_used),
            "warnings": list(result.warnings), "units": {"length": "m", "angle": "rad"}}


# ---------------------------------------------------------------- all of them ---------------------------
# the files every export writes; the UR kinematics (KINEMATICS_FILE) only where they were estimated
EXPORT_FILES = ("ros2_static_tf.sh", "calibration.launch.py", "calibration.urdf.xacro",
                "calibration_joints.urdf", "calibration.json")


class FrameNames(Mapping[str, str]):
    """The exports' frame names: contract names (``tcp``, ``base``, camera names) mapped to yours,
    parsed once from ``--frame-name OURS=THEIRS`` items; a name not mapped keeps its own."""

    def __init__(self, renames: Mapping[str, str] | None = None):
        self._renames = dict(renames or {})

    @classmethod
    def parse(cls, items) -> FrameNames:
        """``["tcp=tool0", "wrist=wrist_camera_optical_frame"]`` -> the mapping."""
        renames = {}
        for item in items or []:
            ours, sep, theirs = (part.strip() for part in str(item).partition("="))
            if not sep or not ours or not theirs or any(c.isspace() for c in theirs):
                raise CalibrationInputError(f"--frame-name {item!r} must be OURS=THEIRS without spaces, e.g. "
                                            "--frame-name tcp=tool0 --frame-name base=base.")
            renames[ours] = theirs
        return cls(renames)

    def __getitem__(self, key: str) -> str:
        return self._renames[key]

    def __iter__(self):
        return iter(self._renames)

    def __len__(self) -> int:
        return len(self._renames)

    def __repr__(self) -> str:
        return f"FrameNames({self._renames!r})"

    def check(self, cameras) -> None:
        """Only ``tcp``, ``base`` and the given camera names may be renamed."""
        known = {"tcp", "base", *cameras}
        unknown = sorted(set(self) - known)
        if unknown:
            raise CalibrationInputError(f"--frame-name renames {', '.join(unknown)}, which this calibration does "
                                        f"not have; the frames are {', '.join(sorted(known))}.")


def write_exports(result: CalibrationResult, out_dir: str | Path,
                  frames: Mapping[str, str] | None = None) -> dict[str, Path]:
    """Write every export into ``out_dir``; returns ``{file name: path}``."""
    FrameNames(frames).check(result.cameras)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    texts = {
        "ros2_static_tf.sh": static_tf_script(result, frames),
        "calibration.launch.py": launch_file(result, frames),
        "calibration.urdf.xacro": xacro_macro(result, frames),
        "calibration_joints.urdf": urdf_snippet(result, frames),
        "calibration.json": json.dumps(to_json_dict(result, frames), indent=2) + "\n",
    }
    paths = {}
    for name, text in texts.items():
        p = out / name
        p.write_text(text, encoding="utf-8")
        paths[name] = p
    paths["ros2_static_tf.sh"].chmod(0o755)
    paths.update(write_ros2_exports(result, out))  # the UR description's kinematics, where estimated
    return paths

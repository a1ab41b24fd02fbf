"""The UR description's kinematics YAML (``ur_kinematics.yaml``), written beside the other
exports where the solve estimated the arm's DH corrections (``--kinematics estimate`` or auto).

It is the format the UR ROS 2 driver's own calibration step (``ur_calibration``) produces and
``ur_description`` takes as ``kinematics_params``: for each joint (shoulder, upper_arm, forearm,
wrist_1, wrist_2, wrist_3) the fixed transform from the previous joint's frame to this joint's,
as ``x, y, z`` (metres) and URDF ``roll, pitch, yaw``, before the joint turns about its z axis.
From the standard DH chain ``Rz(q + theta0) Tz(d) Tx(a) Rx(alpha)`` regrouped around each
``Rz(q)``: the shoulder's is ``Tz(d1) Rz(theta0_1)``, joint i's ``Tx(a_{i-1}) Rx(alpha_{i-1})
Tz(d_i) Rz(theta0_i)``; ``tool0`` is the last joint's frame when ``a6 = alpha6 = 0`` (the
description has no place for other values, so they are named in the file's header).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.kinematics import DHParameters

KINEMATICS_FILE = "ur_kinematics.yaml"
SEGMENTS = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")
HASH = "calib_handeye"  # not the controller's checksum: the driver reports the difference


def estimated_parameters(result) -> tuple[str, DHParameters] | None:
    """``(model, corrected DH parameters)`` when the solve estimated the arm's kinematics, else None."""
    from hybrid_handeye.ur_arms import ARMS

    kin = (getattr(result, "extra", None) or {}).get("robot_kinematics") or {}
    nominal = ARMS.get(str(kin.get("model") or ""))
    if not kin.get("applied") or not kin.get("correction") or nominal is None:
        return None
    values = {k: np.asarray(getattr(nominal, k), float).copy() for k in ("a", "d", "alpha", "theta0")}
    for name, entry in kin["correction"].items():
        kind, joint = name[:-1], int(name[-1]) - 1
        v = float(entry["value"])
        values[kind][joint] += v * 1e-3 if kind in ("a", "d") else np.radians(v)  # mm / deg (kinematic._unit)
    return str(kin["model"]), DHParameters(**{k: tuple(float(x) for x in v) for k, v in values.items()})


def segment_transforms(p: DHParameters) -> list[np.ndarray]:
    """The six joint origins (4x4) of the UR description for DH parameters ``p``."""
    def rz(t):
        return tf.make_T(tf.exp_so3(np.array([0.0, 0.0, t])), np.zeros(3))

    def link(i):  # Tx(a_i) Rx(alpha_i)
        return tf.make_T(tf.exp_so3(np.array([p.alpha[i], 0.0, 0.0])), np.array([p.a[i], 0.0, 0.0]))

    def tz(d):
        return tf.make_T(np.eye(3), np.array([0.0, 0.0, d]))

    out = [tz(p.d[0]) @ rz(p.theta0[0])]
    out += [link(i - 1) @ tz(p.d[i]) @ rz(p.theta0[i]) for i in range(1, 6)]
    return out


def kinematics_yaml(result) -> str | None:
    """The kinematics YAML text, or None when the kinematics were not estimated."""
    from hybrid_handeye.calibrate.export import rpy_from_matrix

    found = estimated_parameters(result)
    if found is None:
        return None
    model, p = found
    lines = [f"# {model} kinematics estimated by handeye calibrate (DH corrections to the nominal table),",
             "# for ur_description: kinematics_params:=<this file> (ur_robot_driver's launch files take it too).",
             f"# hash is not the controller's calibration checksum ({HASH}); the driver reports the difference."]
    if abs(p.a[5]) > 1e-9 or abs(p.alpha[5]) > 1e-9:
        lines.append(f"# not representable here: a6 = {p.a[5] * 1e3:.4f} mm, alpha6 = {np.degrees(p.alpha[5]):.5f} "
                     "deg (tool0 is taken as the wrist_3 frame).")
    lines.append("kinematics:")
    for name, T in zip(SEGMENTS, segment_transforms(p)):
        rpy = rpy_from_matrix(T[:3, :3])
        lines.append(f"  {name}:")
        lines += [f"    {k}: {float(v)!r}" for k, v in zip(("x", "y", "z"), T[:3, 3])]
        lines += [f"    {k}: {float(v)!r}" for k, v in zip(("roll", "pitch", "yaw"), rpy)]
    lines.append(f"  hash: {HASH}")
    return "\n".join(lines) + "\n"


def write_ros2_exports(result, out_dir: str | Path) -> dict[str, Path]:
    """``ur_kinematics.yaml`` in ``out_dir`` where the kinematics were estimated; ``{name: path}``."""
    text = kinematics_yaml(result)
    if text is None:
        return {}
    path = Path(out_dir) / KINEMATICS_FILE
    path.write_text(text, encoding="utf-8")
    return {KINEMATICS_FILE: path}

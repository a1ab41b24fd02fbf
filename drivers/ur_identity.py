"""Which arm a UR controller drives: the dashboard queries its version answers, and the model read
from the RTDE stream where the dashboard cannot tell it.

The dashboard server's commands came with PolyScope releases (UR client library and forum
sources, docs/EMULATED_CONTROLLER.md): ``get robot model`` and ``get serial number`` need 3.12 on a
CB3 and 5.6 on an e-Series, ``safetystatus`` 5.4 (older ones answer ``safetymode``), ``is in remote
control`` 5.6; an older controller answers ``could not understand``. ur_rtde's own
``DashboardClient.getRobotModel`` sends the same ``get robot model``, and no RTDE output names the
arm, so on 5.0-5.5 (and CB3 before 3.12) the model is told from the stream itself: the joints and
the TCP pose the controller reports, through each UR table of the controller's generation
(:func:`model_from_kinematics`)."""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.base import RobotInfo
from hybrid_handeye.drivers.ur_safety import dashboard_query
from hybrid_handeye.kinematics import ArmKinematics
from hybrid_handeye.ur_arms import ARMS, E_SERIES_MAJOR, e_series, family

# the dashboard command -> the first version answering it, CB3 (3.x) and e-Series (5.x and later)
SINCE = {"get robot model": ((3, 12), (5, 6)), "get serial number": ((3, 12), (5, 6)),
         "safetystatus": ((99, 0), (5, 4)), "is in remote control": ((99, 0), (5, 6)),
         "PolyscopeVersion": ((3, 0), (5, 0))}
# a reported pose further than this from every table's names no model: a factory calibration
# misses the nominal table by millimetres (the arm table check's bound, calibrate/bundle/arm_models,
# is 25 mm), while the tables of one generation put the TCP centimetres apart
MODEL_MATCH_M = 0.025


def dashboard_knows(command: str, version) -> bool:
    """Whether a controller of ``version`` ``(major, minor, ...)`` answers dashboard ``command``
    (True for a command not in :data:`SINCE`)."""
    if command not in SINCE:
        return True
    cb3, eseries = SINCE[command]
    major_minor = tuple(int(v) for v in tuple(version)[:2])
    return major_minor >= (eseries if major_minor[0] >= E_SERIES_MAJOR else cb3)


def not_understood(reply: str) -> bool:
    """A dashboard reply saying the controller does not know the command."""
    return not reply or reply.lower().startswith("could not understand")


def model_from_kinematics(q, reported_pose, tcp_offset, version) -> tuple[str | None, float]:
    """``(family name, miss in metres)`` of the UR table (of the controller's generation: e-Series
    tables on a 5.x or later, CB3 ones on a 3.x) whose forward kinematics at joints ``q``, with the
    TCP offset ``tcp_offset``, lands nearest the ``reported_pose`` ``[x, y, z, rx, ry, rz]``; the
    name is ``None`` when even the nearest misses by more than :data:`MODEL_MATCH_M`. The family
    (``UR5`` for a UR5e) is what the dashboard would have answered."""
    T = tf.T_from_pose6(np.asarray(reported_pose, dtype=float))
    newer = int(tuple(version)[0]) >= E_SERIES_MAJOR
    best, miss = None, float("inf")
    for name, params in ARMS.items():
        if e_series(name) != newer:
            continue
        fk = ArmKinematics(tcp_offset=list(tcp_offset), params=params).fk(np.asarray(q, dtype=float))
        d = float(np.linalg.norm(fk[:3, 3] - T[:3, 3]))
        if d < miss:
            best, miss = name, d
    return (family(best) if best is not None and miss <= MODEL_MATCH_M else None), miss


def robot_info(host: str, version, settings, rx, ctl) -> RobotInfo:
    """The :class:`drivers.base.RobotInfo` of a connected controller: the dashboard queries its
    ``version`` answers (best effort), the TCP offset from the control interface (else the rig
    file's), and the model from the RTDE stream when the dashboard cannot name it."""
    replies: dict[str, str] = {}
    queries = [c for c in ("get robot model", "get serial number", "PolyscopeVersion") if dashboard_knows(c, version)]
    if settings.dashboard_port and queries:
        try:
            replies = dashboard_query(host, queries, int(settings.dashboard_port), min(1.0, settings.connect_timeout_s))
        except OSError:
            pass
    model, serial = (replies.get(k, "") for k in ("get robot model", "get serial number"))
    model, serial = ("" if not_understood(v) else v for v in (model, serial))
    offset, known = settings.tcp_offset, False
    if ctl is not None:
        try:
            offset, known = list(ctl.getTCPOffset()), True
        except RuntimeError:  # the controller did not answer: fall back to the rig file's offset
            pass
    offset = tuple(float(v) for v in (offset or [0.0] * 6))
    model_from = "dashboard" if model else "unknown"
    if not model:
        name, miss = model_from_kinematics(rx.getActualQ(), rx.getActualTCPPose(), offset, version)
        if name is not None:
            model, model_from = name, f"RTDE kinematics (the reported pose is {miss * 1e3:.1f} mm from its table)"
    return RobotInfo(
        model=model or "UR",
        controller_version=".".join(str(v) for v in version),
        serial=serial,
        tcp_offset=offset,
        extra={"host": host, "control": ctl is not None, "tcp_offset_from_controller": known,
               "polyscope": replies.get("PolyscopeVersion", ""), "rtde_frequency": settings.frequency,
               "model_from": model_from, "upper_range_registers": settings.upper_range_registers},
    )

"""The one gate every motion command of a session passes through: the rig file's safety envelope.

The envelope (rig file section ``motion:``, all optional)::

    motion:
      allow: false                   # real robots: no motion unless this or --move
      speed_m_s: 0.05                # the speed moves are asked for (capped by max_speed_m_s)
      acceleration_m_s2: 0.2
      max_speed_m_s: 0.1             # tool speed cap (at most the UR's 3 m/s); a faster request is
      max_acceleration_m_s2: 0.3     # clamped to it (at most 15 m/s^2)
      max_distance_from_start_m: 0.25    # |t_target - t_start| of the TCP
      max_rotation_from_start_deg: 35    # angle of R_target R_start^T (at most 90)
      workspace_box_m: {min: [x, y, z], max: [x, y, z]}   # TCP position, base frame

``start`` is the TCP pose when the session connected (where the operator left the arm).

Why checking the two ends of every move is enough: the UR controller's linear move
interpolates the position on a straight line and the orientation along the shortest rotation.
The ball around the start position and the box are convex, and a ball of rotations of radius
below 90 degrees is geodesically convex, so a linear move between two poses inside the
envelope stays inside it. The limiter therefore refuses a move when the target *or the pose
the robot is at now* is outside. With a path checker (``paths``, :mod:`acquire.path_check`: joint
limits, singularities, joint speed, collisions along the whole path from the joints the arm is at)
it also refuses a move whose path that checker refuses; the planner checks the same beforehand, so
a planned move is never refused here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.drivers.errors import LimitViolation
from hybrid_handeye.drivers.ur import MAX_TOOL_ACCELERATION_M_S2, MAX_TOOL_SPEED_M_S
from hybrid_handeye.settings import keys, parse_section, setting

POSITION_TOL_M = 1e-4  # slack for the robot's own positioning noise when checking the current pose
ROTATION_TOL_DEG = 0.05
POSITIVE = dict(lo=0, lo_open=True)


@dataclass(frozen=True)
class WorkspaceBox:
    """``motion.workspace_box_m``: the TCP position's box in the base frame, metres."""

    min: tuple[float, float, float] = setting(help="[x, y, z] in metres in the robot base frame")
    max: tuple[float, float, float] = setting(help="[x, y, z] in metres in the robot base frame")


@dataclass(frozen=True)
class MotionLimits:
    """The envelope; the field defaults are the conservative ones for a real robot."""

    allow: bool = False
    speed_m_s: float = setting(0.05, **POSITIVE)
    acceleration_m_s2: float = setting(0.2, **POSITIVE)
    max_speed_m_s: float = setting(0.1, **POSITIVE)
    max_acceleration_m_s2: float = setting(0.3, **POSITIVE)
    max_distance_from_start_m: float = setting(0.25, **POSITIVE)
    max_rotation_from_start_deg: float = setting(35.0, lo=0, hi=90, lo_open=True)
    workspace_box_m: WorkspaceBox | None = None

    @property
    def box_min(self) -> np.ndarray | None:
        return None if self.workspace_box_m is None else np.asarray(self.workspace_box_m.min, float)

    @property
    def box_max(self) -> np.ndarray | None:
        return None if self.workspace_box_m is None else np.asarray(self.workspace_box_m.max, float)

    @classmethod
    def from_section(cls, section: dict | None, simulated: bool, where: str = "rig file") -> MotionLimits:
        """Limits from a rig file's ``motion:`` mapping, with the defaults for a real or a simulated
        robot. Raises :class:`SessionError` naming the key for a bad value."""
        lim = parse_section(cls, section, where, error=SessionError, prefix="motion.",
                            base=SIMULATED if simulated else None)
        for cap, most, what in (("max_speed_m_s", MAX_TOOL_SPEED_M_S, "the UR's tool speed limit"),
                                ("max_acceleration_m_s2", MAX_TOOL_ACCELERATION_M_S2, "what the UR driver accepts")):
            if getattr(lim, cap) > most:
                raise SessionError(f"{where}: motion.{cap} is {getattr(lim, cap):g}, above {what} ({most:g}); set it "
                                   f"to at most {most:g} (a calibration is best taken far slower, e.g. "
                                   f"{getattr(cls(), cap):g}).")
        if lim.box_min is not None and not np.all(lim.box_min < lim.box_max):
            raise SessionError(f"{where}: motion.workspace_box_m.min must be below .max on every axis, got "
                               f"min {lim.box_min.tolist()} max {lim.box_max.tolist()}.")
        return lim

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in keys(MotionLimits) if k != "workspace_box_m"}
        if self.workspace_box_m is not None:
            d["workspace_box_m"] = {"min": list(self.workspace_box_m.min), "max": list(self.workspace_box_m.max)}
        return d


# Roomier limits for the simulated UR5.
SIMULATED = MotionLimits(allow=True, speed_m_s=0.25, acceleration_m_s2=1.0, max_speed_m_s=0.5,
                         max_acceleration_m_s2=2.0, max_distance_from_start_m=0.6, max_rotation_from_start_deg=80.0)


@dataclass
class Command:
    T_base_tcp: np.ndarray
    speed_m_s: float
    acceleration_m_s2: float


@dataclass
class MotionLimiter:
    """Wraps a robot: :meth:`move_to` is the only way the session moves it."""

    robot: object  # drivers.base.Robot
    limits: MotionLimits
    T_start: np.ndarray  # TCP pose at connection
    allowed: bool  # --move / motion.allow (always true for the simulated robot)
    commands: list[Command] = field(default_factory=list)
    paths: object | None = None  # acquire.path_check.PathChecker: every move's whole path (None: ends only)

    def __post_init__(self) -> None:
        self.T_start = np.asarray(self.T_start, dtype=float)
        problem = self.violation(self.T_start, slack=True)
        if problem:
            raise SessionError(f"the arm's start pose is outside the rig file's motion envelope: {problem}. "
                               "Jog the arm inside the workspace box (or widen motion.workspace_box_m) and retry.")

    # ------------------------------------------------------------------ checks
    def violation(self, T: np.ndarray, slack: bool = False) -> str | None:
        """Why pose ``T`` (4x4 T_base_tcp) is outside the envelope, or None."""
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4) or not tf.is_rigid(T, 1e-6):
            return "the target is not a rigid 4x4 transform"
        lim = self.limits
        p_tol = POSITION_TOL_M if slack else 0.0
        r_tol = ROTATION_TOL_DEG if slack else 0.0
        p = T[:3, 3]
        dist = float(np.linalg.norm(p - self.T_start[:3, 3]))
        if dist > lim.max_distance_from_start_m + p_tol:
            return (f"TCP at {_fmt(p)} m is {dist:.3f} m from the start pose "
                    f"(motion.max_distance_from_start_m = {lim.max_distance_from_start_m})")
        ang = float(np.degrees(tf.rotation_angle(T[:3, :3] @ self.T_start[:3, :3].T)))
        if ang > lim.max_rotation_from_start_deg + r_tol:
            return (f"TCP orientation is {ang:.1f} deg from the start pose "
                    f"(motion.max_rotation_from_start_deg = {lim.max_rotation_from_start_deg})")
        if lim.box_min is not None:
            if np.any(p < lim.box_min - p_tol) or np.any(p > lim.box_max + p_tol):
                return (f"TCP at {_fmt(p)} m is outside motion.workspace_box_m "
                        f"(min {_fmt(lim.box_min)}, max {_fmt(lim.box_max)})")
        return None

    def contains(self, T: np.ndarray) -> bool:
        return self.violation(T) is None

    def capped(self, speed: float | None, acceleration: float | None) -> tuple[float, float]:
        """The speed and acceleration a move will use: the request (or the configured default)
        clamped to the caps."""
        lim = self.limits
        s = lim.speed_m_s if speed is None else float(speed)
        a = lim.acceleration_m_s2 if acceleration is None else float(acceleration)
        if not (np.isfinite(s) and s > 0 and np.isfinite(a) and a > 0):
            raise LimitViolation(f"speed {s} m/s and acceleration {a} m/s^2 must be positive numbers.")
        return min(s, lim.max_speed_m_s), min(a, lim.max_acceleration_m_s2)

    # ------------------------------------------------------------------ motion
    def move_to(self, T: np.ndarray, speed: float | None = None, acceleration: float | None = None) -> None:
        """Check and send one linear move (blocking). Raises :class:`SessionError` when motion is
        not allowed and :class:`drivers.errors.LimitViolation` when the target or the current pose
        is outside the envelope; nothing is sent then."""
        if not self.allowed:
            raise SessionError("this rig drives a real robot and motion is not enabled: pass --move "
                               "(or set motion.allow: true in the rig file) to let the tool move the arm, "
                               "--dry-run to only print the planned poses, or --freedrive to move it by hand.")
        T = np.asarray(T, dtype=float)
        problem = self.violation(T)
        if problem:
            raise LimitViolation(f"refused move to {_fmt(tf.pose6_from_T(T)) if T.shape == (4, 4) else T}: "
                                 f"{problem}. Nothing was sent to the robot.")
        now = self.robot.state()
        here = now.T_base_tcp
        problem = self.violation(here, slack=True)
        if problem:
            raise LimitViolation(f"refused move: the robot is now outside the envelope ({problem}); a linear "
                                 "move from there could leave it. Jog the arm back inside and resume.")
        s, a = self.capped(speed, acceleration)
        if self.paths is not None:
            verdict = self.paths.check(now.joints, T, here, speed_m_s=s)
            if not verdict.ok:
                raise LimitViolation(f"refused move to {_fmt(tf.pose6_from_T(T))}: path check: {verdict.reason}. "
                                     "Nothing was sent to the robot.")
        self.commands.append(Command(T.copy(), s, a))
        self.robot.move_to(T, s, a)


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in np.asarray(v, dtype=float).ravel()) + "]"


def robot_reachable(robot) -> Callable[[np.ndarray], bool | None] | None:
    """The robot's own reachability check (``reachable(T)``), if it has one."""
    for obj in (robot, getattr(robot, "kin", None)):  # the simulated UR5 answers through its kinematics
        fn = getattr(obj, "reachable", None)
        if callable(fn):
            return fn
    return None


def check_motion_enabled(robot_cfg: dict, mode: str, allowed: bool, where: str) -> None:
    """Before a session that records (not a dry run) connects: an automatic session needs motion
    enabled, and moving or freedrive on a UR needs its control interface."""
    if not allowed and mode == "auto":
        raise SessionError(f"{where} drives a real robot and motion is not enabled: pass --move (or set "
                           "motion.allow: true in the rig file) to let the tool move the arm within the rig "
                           "file's motion limits, --dry-run to only print the planned poses, or --freedrive "
                           "to move it by hand.")
    if robot_cfg.get("driver") == "ur" and robot_cfg.get("control", True) is False and (mode == "freedrive" or allowed):
        what = "freedrive" if mode == "freedrive" else "moving the arm (--move / motion.allow)"
        raise SessionError(f"{where} sets robot.control: false (a read-only connection), but {what} needs "
                           "the control interface. Set robot.control: true, or leave out --move / --freedrive "
                           "and use --dry-run.")

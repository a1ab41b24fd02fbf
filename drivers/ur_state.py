"""Reading a UR controller's state: its TCP pose format (checked both ways) and the staleness of
its stream. ``ur_rtde``'s getters keep returning the last cached packet after a drop, so the
driver watches the controller clock against the host clock (:class:`ClockWatch`); whether the
controller gave up an asynchronous move (:class:`MoveWatch`)."""

from __future__ import annotations

import time

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.errors import DriverError, RobotFault


def pose_to_matrix(pose) -> np.ndarray:
    """``[x, y, z, rx, ry, rz]`` (metres, rotation vector) from the controller -> 4x4 ``T``."""
    p = np.asarray(pose, dtype=float).ravel()
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise RobotFault(f"the controller sent an invalid TCP pose {list(p)}.")
    return tf.T_from_pose6(p)


def matrix_to_pose(T) -> list[float]:
    """4x4 -> ``[x, y, z, rx, ry, rz]`` for the controller; checks that ``T`` is a rigid transform."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DriverError(f"a target pose must be a finite 4x4 matrix, got shape {T.shape}.")
    R = T[:3, :3]
    if (np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1) > 1e-6
            or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9):
        raise DriverError("a target pose is not a rigid transform (rotation not orthonormal "
                          "or last row not [0, 0, 0, 1]).")
    return [float(v) for v in tf.pose6_from_T(T)]


class ClockWatch:
    """How far the controller clock lags behind the host clock, relative to the best (smallest)
    offset seen; a stream that stopped lags by the time since it stopped, even between calls.
    The baseline may creep up by 100 ppm of elapsed time (clock drift), and a clock that jumps
    back (controller restart) resets it."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        """Forget the baseline (after a (re)connect)."""
        self._baseline: float | None = None
        self._prev_ts: float | None = None
        self._prev_now = 0.0

    def lag(self, ts: float, now: float) -> float:
        """The lag (s) of controller time ``ts`` read at host monotonic time ``now``."""
        offset = now - ts
        if self._baseline is None or (self._prev_ts is not None and ts < self._prev_ts):
            self._baseline = offset
        else:
            self._baseline = min(offset, self._baseline + 1e-4 * max(0.0, now - self._prev_now))
        self._prev_ts, self._prev_now = ts, now
        return offset - self._baseline


class MoveWatch:
    """Whether the controller gave up an asynchronous move: the control script stopped, or its
    progress word (``getAsyncOperationProgressEx``) says the operation ended while the arm is
    still and not at the target (seen twice 50 ms apart, so a package in flight cannot fool it)."""

    CHECK_EVERY_S = 0.02  # each look is two calls to the control process: not at every state read

    def __init__(self, ctl):
        self.ctl = ctl
        self._since: float | None = None
        self._looked = -1.0

    def abandoned(self, moving: bool) -> str:
        ctl = self.ctl
        if ctl is None or not hasattr(ctl, "getAsyncOperationProgressEx"):
            return ""
        if time.monotonic() - self._looked < self.CHECK_EVERY_S:
            return ""
        self._looked = time.monotonic()
        if not ctl.isProgramRunning():
            why = "the control program stopped"
        elif not moving and not ctl.getAsyncOperationProgressEx().isAsyncOperationRunning():
            why = "the move operation ended"
        else:
            self._since = None
            return ""
        now = time.monotonic()
        if self._since is None:
            self._since = now
        return why if now - self._since >= 0.05 else ""


class MoveClock:
    """A move's time budget, counted in the controller's time scaled by the share of the commanded
    speed the arm moves at (the pendant's speed slider): at 30 % a move may take 1/0.3 times as
    long, and time in which no fresh package came (a stall) is not counted. A bound in the host's
    time (:data:`WALL_FACTOR` times the budget at the slowest speed seen, plus a minute) ends a move
    whose controller never moves it on (a paused program)."""

    WALL_FACTOR = 3.0
    MIN_FRACTION = 0.01  # a slider at 0 still lets the host's bound run out

    def __init__(self, budget_s: float):
        self.budget_s = budget_s
        self.used_s = 0.0
        self.slowest = 1.0
        self._ts: float | None = None
        self._wall0 = time.monotonic()

    def over(self, controller_time_s: float, fraction: float) -> bool:
        """Counts the controller time since the last call at ``fraction`` of full speed; True once
        the budget is used up."""
        fraction = min(1.0, max(self.MIN_FRACTION, float(fraction)))
        self.slowest = min(self.slowest, fraction)
        if self._ts is not None and controller_time_s > self._ts:
            self.used_s += (controller_time_s - self._ts) * fraction
        self._ts = controller_time_s
        wall = time.monotonic() - self._wall0
        return self.used_s > self.budget_s or wall > self.WALL_FACTOR * self.budget_s / self.slowest + 60.0

    def describe(self) -> str:
        slider = f" at {self.slowest:.0%} speed" if self.slowest < 0.995 else ""
        return f"{self.budget_s:.1f} s of full-speed time{slider}"

"""Reading a UR controller's state: its TCP pose format (checked both ways) and the staleness of
its stream. ``ur_rtde``'s getters keep returning the last cached packet after a drop, so the
driver watches the controller clock against the host clock (:class:`ClockWatch`); whether the
controller gave up an asynchronous move (:class:`MoveWatch`); a link that dropped or a stream that
stalls (:class:`StreamWatch`)."""

from __future__ import annotations

import time

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.errors import LINK_LOST, STALL, DriverError, RobotFault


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


class StreamWatch:
    """Whether the RTDE stream of the controller at ``host`` is live: the link still up (ur_rtde's
    ``isConnected()``, and the control interface's process not gone), and the controller clock
    advancing. A stream that stalls while the link stays up is waited out for ``stall_timeout_s``
    (a loaded machine, a busy controller); only a lost link or a longer stall is a fault.
    ``settings()``: the driver's current :class:`drivers.ur_settings.URSettings`."""

    def __init__(self, host: str, settings):
        self.host, self._settings = host, settings
        self.clock = ClockWatch()
        self.stalls: list[float] = []  # the data stalls waited out (s; the latest 100)

    @property
    def settings(self):
        return self._settings()

    @property
    def data_timeout_s(self) -> float:
        return max(0.25, self.settings.stale_timeout_s)

    def await_fresh(self, rx) -> None:
        """Forget the clock baseline and wait (up to ``stale_timeout_s``) for a packet newer
        than the one cached before (re)connecting."""
        self.clock.reset()
        before = float(rx.getTimestamp())
        deadline = time.monotonic() + max(self.settings.stale_timeout_s, 0.1)
        while time.monotonic() < deadline:
            if rx.isConnected() and float(rx.getTimestamp()) != before:
                return
            time.sleep(0.002)
        raise RobotFault(f"connected to the UR controller at {self.host} but it sends no data "
                         f"(no RTDE package within {self.settings.stale_timeout_s} s). Check that "
                         "no other client saturates the controller and that RTDE is enabled.", kind=STALL)

    def check_link(self, rx, ctl, on_lost) -> None:
        """Raises :class:`RobotFault` (``link_lost``) when the receive link or the control
        interface ``ctl`` (None: read-only) is gone; ``on_lost()`` first ends the control link
        when the receive link dropped."""
        if not rx.isConnected():
            if ctl is not None:
                on_lost()
            raise RobotFault(f"lost the RTDE connection to the UR controller at {self.host}: the "
                             "values it returns are stale. Check the network and the controller, "
                             "then reconnect.", kind=LINK_LOST)
        gone = getattr(ctl, "gone", "")  # the control interface's process ended: why
        if gone:
            raise RobotFault(f"lost the control connection to the UR controller at {self.host} ({gone}). "
                             "Check the network and the controller, then reconnect.", kind=LINK_LOST)

    def fresh_timestamp(self, rx, ctl, on_lost) -> tuple[float, bool]:
        """The controller time of the latest package, and whether a stall was waited out for it
        (:meth:`check_link` first)."""
        self.check_link(rx, ctl, on_lost)
        ts = float(rx.getTimestamp())
        lag = self.clock.lag(ts, time.monotonic())
        if lag <= self.settings.stale_timeout_s:
            return ts, False
        return self._wait_out_stall(rx, ts, lag, ctl, on_lost), True

    def _wait_out_stall(self, rx, ts: float, lag: float, ctl, on_lost) -> float:
        """Waits for a package newer than ``ts`` while the link stays up; its timestamp, or a
        :class:`RobotFault` (kind ``stall``) after ``stall_timeout_s``."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.settings.stall_timeout_s:
            time.sleep(0.005)
            self.check_link(rx, ctl, on_lost)  # a drop ends the wait: a lost link, not a stall
            fresh = float(rx.getTimestamp())
            if fresh != ts:
                self.stalls = self.stalls[-99:] + [lag + time.monotonic() - t0]
                self.clock.lag(fresh, time.monotonic())
                return fresh
        raise RobotFault(f"the UR controller at {self.host} sent no fresh data for "
                         f"{lag + self.settings.stall_timeout_s:.1f} s while the connection stayed up "
                         f"(stall_timeout_s {self.settings.stall_timeout_s}): the controller or this "
                         "computer is overloaded, or the network drops packages. Close what loads them, "
                         "then continue.", kind=STALL)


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

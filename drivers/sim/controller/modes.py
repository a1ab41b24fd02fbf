"""The emulated controller's robot mode as time passes: power on and brake release go through the
modes a UR passes on its way (POWER_OFF -> POWER_ON -> BOOTING -> IDLE, then BACKDRIVE while the
brakes release -> RUNNING), each taking a while (:data:`STEP_S`, scaled by the emulator's
``delay_scale`` so that tests can run them fast; 1 is a controller's pace)."""

from __future__ import annotations

import threading
import time

from hybrid_handeye.drivers.ur_safety import (
    ROBOT_MODE_BACKDRIVE,
    ROBOT_MODE_BOOTING,
    ROBOT_MODE_IDLE,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_POWER_ON,
    ROBOT_MODE_RUNNING,
)

# how long the arm stays in each passing mode (s at delay_scale 1): a UR takes seconds to power its
# joints and boot them, and about a second to release its brakes
STEP_S = {ROBOT_MODE_POWER_ON: 0.5, ROBOT_MODE_BOOTING: 3.0, ROBOT_MODE_BACKDRIVE: 1.5}
HISTORY = 64  # modes kept in the history


class RobotModes:
    """The robot mode now, and the steps still due. ``set(mode)`` is at once (a fault, power off);
    :meth:`power_on` and :meth:`brake_release` plan the passing modes from now."""

    def __init__(self, mode: int = ROBOT_MODE_RUNNING, delay_scale: float = 1.0):
        self.delay_scale = float(delay_scale)
        self._mode = mode
        self._steps: list[tuple[float, int]] = []  # (monotonic time, mode from then on)
        self._passed: list[tuple[float, int]] = [(time.monotonic(), mode)]  # (since, mode), the latest last
        self._lock = threading.Lock()

    @property
    def mode(self) -> int:
        with self._lock:
            self._advance()
            return self._mode

    def _advance(self) -> None:
        now = time.monotonic()
        while self._steps and self._steps[0][0] <= now:
            t, self._mode = self._steps.pop(0)
            self._passed.append((t, self._mode))
        del self._passed[:-HISTORY]

    def history(self) -> list[tuple[float, int]]:
        """The modes the arm has been in, each with the monotonic time it began (the last
        :data:`HISTORY`), whatever a client happened to sample of them."""
        with self._lock:
            self._advance()
            return list(self._passed)

    @property
    def settled(self) -> int:
        """The mode once every planned step has passed."""
        with self._lock:
            return self._steps[-1][1] if self._steps else self._mode

    def set(self, mode: int) -> None:
        with self._lock:
            self._advance()
            self._mode, self._steps = mode, []
            self._passed.append((time.monotonic(), mode))

    def _plan(self, modes: list[int], final: int) -> None:
        """From the end of the steps already planned (or now): each mode of ``modes`` for its
        STEP_S, then ``final``."""
        t = self._steps.pop()[0] if self._steps else time.monotonic()  # the settled mode's step is replaced
        for mode in modes:
            self._steps.append((t, mode))
            t += STEP_S[mode] * self.delay_scale
        self._steps.append((t, final))

    def power_on(self) -> None:
        """POWER_OFF -> POWER_ON -> BOOTING -> IDLE (nothing when already on or powering on)."""
        if self.mode != ROBOT_MODE_POWER_OFF or self.settled != ROBOT_MODE_POWER_OFF:
            return
        with self._lock:
            self._plan([ROBOT_MODE_POWER_ON, ROBOT_MODE_BOOTING], ROBOT_MODE_IDLE)

    def brake_release(self) -> None:
        """Powers on first when off (as a UR's brake release does), then BACKDRIVE -> RUNNING."""
        self.power_on()
        if self.settled != ROBOT_MODE_IDLE:
            return
        with self._lock:  # while booting: the brakes release once it is done, without resting in IDLE
            self._plan([ROBOT_MODE_BACKDRIVE], ROBOT_MODE_RUNNING)

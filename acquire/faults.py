"""The session's guard against robot faults, acting on what happened (``RobotFault.kind``):

- a move the controller refused (:class:`drivers.errors.MoveRejected`: its program ended with a
  runtime error as the move was sent) is skipped with a note and never sent again;
- a protective stop that ended a move pauses the session until it is cleared, then the arm backs
  off to where that move started and the pose is skipped with a note (the same move would run into
  whatever stopped it);
- a stop from the pendant, an emergency stop, power off, a lost link or a long data stall pause the
  session until the fault is cleared (simulated: by itself after ``session.robot_fault_wait_s``;
  real: only once the operator confirms; a fault still there is reported and waited for again),
  then the read, move, reachability query or capture is tried again, at most
  :data:`MAX_FAULT_RECOVERIES` times (the move was not the cause);
- a speed slider below 100 % is reported (once per setting) before the next move."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.drivers.errors import DriverError, LimitViolation, MoveRejected, RobotFault

MAX_FAULT_RECOVERIES = 3  # per move
FULL_SPEED = 0.995  # a speed slider at or above this is at 100 %


class FaultGuard:
    """``event(kind, group, message, data)`` records what happened; ``progress`` tells the operator."""

    def __init__(self, robot, operator, *, simulated: bool, wait_s: float, progress: Callable[[str], None],
                 event: Callable[..., None], sleep: Callable[[float], None]):
        self.robot = robot
        self.operator = operator
        self.simulated = simulated
        self.wait_s = wait_s
        self.progress = progress
        self.event = event
        self.sleep = sleep
        self._slider: float | None = None  # the slider setting last reported

    def retry(self, fn: Callable, group: int | None, gave_up: str):
        """``fn()``, recovering from robot faults; ``gave_up`` is the SessionError's message when
        the faults keep coming."""
        for _ in range(MAX_FAULT_RECOVERIES + 1):
            try:
                return fn()
            except RobotFault as exc:
                self.recover(exc, group)
        raise SessionError(gave_up)

    def state(self):
        return self.retry(self.robot.state, None, "the robot connection could not be re-established; check the "
                          "network and the controller, then --resume the recording.")

    def reachable(self, fn: Callable, T: np.ndarray) -> bool | None:
        """``fn(T)``, the robot's own reachability check, pausing on a fault as a move does: a stop
        or a dropped link while the session plans is recovered from instead of ending the session."""
        return self.retry(lambda: fn(T), None, "the robot kept faulting while the session planned its moves; "
                          "check the cell and --resume.")

    def recover(self, exc: Exception, group: int | None) -> None:
        """Pause after a protective stop or a lost connection until the robot is usable again.
        A fault still there after the pause (an e-stop not yet released, the arm still powered
        off, a controller that does not answer yet) is reported and waited for again, at most
        :data:`MAX_FAULT_RECOVERIES` times, instead of ending the session."""
        self.progress(f"robot fault: {exc}; pausing")
        self.event("fault", group, str(exc)[:500], {"type": type(exc).__name__})
        message, still = f"The robot stopped: {exc}", None
        for _ in range(MAX_FAULT_RECOVERIES + 1):
            self._wait(message)
            try:
                self._restore()
                break
            except DriverError as err:  # a RobotFault, or a controller that does not answer yet
                still = err
                self.progress(f"the robot is not ready yet: {still}")
                message = f"The robot is still not ready: {still}"
        else:
            raise SessionError(f"the robot is still not ready after {MAX_FAULT_RECOVERIES + 1} pauses: {still} "
                               "Clear it on the teach pendant, then --resume the recording.")
        self.event("resume", group, "robot fault cleared; continuing")
        self.progress("robot fault cleared; continuing")

    def _wait(self, message: str) -> None:
        if self.simulated:
            self.sleep(self.wait_s)
            return
        # a real robot's stop (a collision, a safety input) is cleared only after a person has
        # looked at the cell: an operator that cannot confirm falls back to the terminal prompt
        wait = getattr(self.operator, "wait_for_fault_cleared", None)
        if wait is None:
            from hybrid_handeye.acquire.operator import PromptOperator

            wait = PromptOperator(self.progress).wait_for_fault_cleared
        wait(message)

    def _restore(self) -> None:
        """Reconnect if the link is gone, then clear what the robot can clear itself."""
        try:
            st = self.robot.state()
        except RobotFault:
            self.robot.reconnect()
            st = self.robot.state()
        if st.fault:
            self.robot.clear_fault()

    def robot_ok(self) -> bool:
        try:
            return self.robot.state().fault is None
        except RobotFault:
            return False

    def move(self, limiter, T: np.ndarray, group: int) -> bool:
        """Move through ``limiter``, acting on what stops it (the module docstring); False when
        the pose was given up."""
        target = {"target": tf.pose6_from_T(T).tolist()}
        for _ in range(MAX_FAULT_RECOVERIES + 1):
            self._report_slider(group)
            start = self._here()
            try:
                limiter.move_to(T)
                return True
            except MoveRejected as exc:
                self._skip(group, f"the controller refused the move, not sent again: {exc}", target)
                return False
            except RobotFault as exc:
                if exc.kind == "protective_stop" and exc.sent:
                    self.recover(exc, group)
                    self._skip(group, "a protective stop ended the move to this pose: not sent again; "
                               f"{self._back_off(limiter, start)}", target)
                    return False
                if not exc.kind and self.robot_ok():
                    # connected and no fault: the controller itself aborted the move
                    self._skip(group, f"the robot did not complete the move: {exc}", target)
                    return False
                self.recover(exc, group)
            except (LimitViolation, DriverError) as exc:
                # refused by the envelope or by the robot itself (out of reach, a path through a
                # singularity, the controller's own limits): nothing moved, try the next pose
                self._skip(group, str(exc), target)
                return False
        self.event("skip", group, "gave up a pose after repeated robot faults", target)
        return False

    def _skip(self, group: int, why: str, data: dict) -> None:
        self.event("skip", group, why[:500], data)
        self.progress(f"  skipped a pose: {why}")

    def _here(self) -> np.ndarray | None:
        try:
            return self.robot.state().T_base_tcp
        except DriverError:
            return None

    def _back_off(self, limiter, start: np.ndarray | None) -> str:
        """Back along the stopped move's path to where it started (a pose the arm was at)."""
        if start is None:
            return "the arm stays where it stopped"
        try:
            limiter.move_to(start)
        except DriverError as exc:
            return f"backing off to where the move started failed ({str(exc)[:200]}); the arm stays where it stopped"
        return "the arm backed off to where the move started"

    def _report_slider(self, group: int) -> None:
        """Says once per setting that the pendant's speed slider is below 100 % (the driver scales
        its move deadlines to it; the moves only take longer)."""
        read = getattr(self.robot, "speed_fraction", None)
        if read is None:
            return
        try:
            fraction = float(read())
        except (DriverError, RuntimeError):
            return
        if fraction >= FULL_SPEED:
            self._slider = None
            return
        if self._slider is not None and abs(fraction - self._slider) < 0.01:
            return
        self._slider = fraction
        why = (f"the speed slider is at {fraction:.0%}: each move takes {1 / max(fraction, 0.01):.1f} times its "
               "planned time (the move deadlines follow it); set the slider to 100 % on the teach pendant for the "
               "planned pace")
        self.progress(f"  {why}")
        self.event("note", group, why, {"speed_fraction": fraction})

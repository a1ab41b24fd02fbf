"""A Universal Robots arm over RTDE (``ur_rtde``): :class:`URRobot`.

State comes from ``rtde_receive.RTDEReceiveInterface`` (TCP pose -> ``T_base_tcp``, joints,
the controller's clock next to the host's), motion and freedrive from
``rtde_control.RTDEControlInterface`` (``moveL``, ``teachMode``/``endTeachMode``, ``stopL``,
``isSteady``, ``getTCPOffset``, and ``isPoseWithinSafetyLimits`` for :meth:`URRobot.reachable`).
Both are imported lazily inside :meth:`URRobot.connect`.

The control interface uploads and runs a URScript program on the controller (the robot must
be in remote control on e-Series); pass ``control=False`` (or ``control: false`` in the rig
file) for a read-only connection that uploads nothing, e.g. to list the robot or to record
poses while the operator moves the arm with the pendant's freedrive button.

Settings: :class:`drivers.ur_settings.URSettings`. Parts: :mod:`drivers.ur_probe` (reaching the
controller), :mod:`drivers.ur_state` (pose format, the stream's staleness and stalls, the move clock),
:mod:`drivers.ur_safety` (fault words, the dashboard), :mod:`drivers.ur_identity` (model and version
queries). Moves are sent asynchronously and waited for in Python, so Ctrl-C, a fault or a lost link
stops the arm with ``stopL``.

Faults, named by what happened (:class:`drivers.errors.RobotFault` ``kind``): a protective or
emergency stop (``safety_status_bits`` / ``safety_mode``) shows in ``state().fault`` and makes
:meth:`URRobot.move_to`, :meth:`URRobot.set_freedrive` and :meth:`URRobot.check` raise
``RobotFault`` with what to do (``sent`` says whether it ended a move that had been sent); a move the
controller refuses (its program ends as the move is sent, the arm still) is
:class:`drivers.errors.MoveRejected`; a stop from the pendant mid-move is ``program_stopped``. The
arm passing through a robot mode on its way to RUNNING (booting, releasing its brakes) is waited for.
``ur_rtde``'s getters keep returning the last cached packet after a drop: the client must report
``isConnected()`` (else ``link_lost``), and a controller clock that stops advancing for
``stale_timeout_s`` is a stall, waited out for ``stall_timeout_s`` before it is a ``stall`` fault.
Move deadlines are counted in the controller's time at the speed slider's setting
(:meth:`URRobot.speed_fraction`). The control interface runs in a child process
(:mod:`drivers.ur_control` says why: ur_rtde 1.6.5's own reconnect after a dropped link crashes the
process that hosts it); a dropped link ends that process, :meth:`URRobot.state` raises
``RobotFault`` and :meth:`URRobot.reconnect` starts a new one, whose program upload stops whatever
the old one left running. The upper RTDE register range (``upper_range_registers``) is ur_rtde's
``FLAG_UPPER_RANGE_REGISTERS``; an input register another client holds is named (``IN_USE``).
An unreachable host fails in ``connect_timeout_s`` with a :class:`drivers.errors.DriverError`.
"""

from __future__ import annotations

import time

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.base import Robot, RobotInfo, RobotState
from hybrid_handeye.drivers.errors import LINK_LOST, MODE_WAIT, DriverError, MoveRejected, RobotFault
from hybrid_handeye.drivers.ur_control import ControlProcess, control_flags, in_use_message
from hybrid_handeye.drivers.ur_identity import robot_info
from hybrid_handeye.drivers.ur_probe import RTDE_PORT, rtde_controller_version, unreachable_message
from hybrid_handeye.drivers.ur_safety import (
    FAULT_HELP,
    PASSING_MODES,
    ROBOT_MODES,
    dashboard_query,
    fault_from_bits,
    fault_from_robot_mode,
    fault_text,
    unlock_protective_stop,
)
from hybrid_handeye.drivers.ur_settings import DASHBOARD_PORT, URSettings, host_problem
from hybrid_handeye.drivers.ur_state import MoveClock, MoveWatch, StreamWatch, matrix_to_pose, pose_to_matrix

__all__ = ["ARRIVED_M", "ARRIVED_RAD", "DASHBOARD_PORT", "FAULT_HELP", "MAX_TOOL_ACCELERATION_M_S2",
           "MAX_TOOL_SPEED_M_S", "RTDE_PORT", "URRobot", "URSettings", "dashboard_query", "fault_from_bits",
           "host_problem", "matrix_to_pose", "pose_to_matrix", "rtde_controller_version", "unreachable_message"]

# moveL limits this driver accepts: the UR's tool speed limit (ur_rtde's UR_TOOL_VELOCITY_MAX) and a
# tool acceleration far below ur_rtde's own 150 m/s^2 bound; a calibration never needs more.
MAX_TOOL_SPEED_M_S = 3.0
MAX_TOOL_ACCELERATION_M_S2 = 15.0
STOP_DECELERATION_M_S2 = 2.0  # stopL after Ctrl-C or a failed wait
ARRIVED_M = 1e-3  # a move is done when the arm is still within this of the target ...
ARRIVED_RAD = np.radians(0.25)  # ... and this angle
PROGRAM_START_S = 5.0  # an uploaded control script must be running within this (ur_rtde's own bound)

class URRobot(Robot):
    """A UR arm over RTDE. ``cfg`` is the rig file's ``robot`` mapping or a :class:`URSettings`;
    ``control`` overrides its ``control``."""

    control_in_process = False  # for a fake rtde_control in tests (the real one crashes on a drop)

    def __init__(self, cfg: dict | URSettings, control: bool | None = None):
        self.settings = URSettings.parse(cfg)
        self.host: str = self.settings.host
        self.control = self.settings.control if control is None else bool(control)
        self._rx = None
        self._ctl = None
        self._info: RobotInfo | None = None
        self._stream = StreamWatch(self.host, lambda: self.settings)
        self._freedrive = False
        self._program_lost = False  # a move was abandoned because the control script stopped

    # -- connection --------------------------------------------------------------------------
    def connect(self) -> None:
        if self._rx is not None:
            return
        version = rtde_controller_version(self.host, self.settings.connect_timeout_s,
                                          data_timeout_s=self._stream.data_timeout_s)
        import rtde_receive

        try:
            self._rx = rtde_receive.RTDEReceiveInterface(self.host, self.settings.frequency, [], False,
                                                         self.settings.upper_range_registers)
        except RuntimeError as exc:
            self._rx = None
            raise DriverError(f"{unreachable_message(self.host, RTDE_PORT, str(exc).strip())}") from None
        try:
            self._stream.await_fresh(self._rx)
            if self.control:
                self._connect_control()
            self._info = robot_info(self.host, version, self.settings, self._rx, self._ctl)
        except BaseException:
            self.close()
            raise

    def _connect_control(self) -> None:
        self._wait_for_passing_mode()  # a booting arm runs no program yet, but will
        fault = self.state().fault  # a powered-off or stopped arm runs no program: say so at once
        if fault is not None:
            raise DriverError(f"connected to the UR controller at {self.host} but it cannot run the control "
                              f"program: {fault_text(fault)}")
        upper = self.settings.upper_range_registers
        try:
            if self.control_in_process:
                import rtde_control

                self._ctl = rtde_control.RTDEControlInterface(self.host, self.settings.frequency,
                                                              control_flags(rtde_control, upper))
            else:
                self._ctl = ControlProcess(self.host, self.settings.frequency, upper_range_registers=upper)
        except RuntimeError as exc:
            self._ctl = None
            in_use = in_use_message(str(exc), self.host, upper)
            if in_use:
                raise DriverError(in_use) from None
            fault = self.state().fault
            if fault is not None:
                raise DriverError(f"could not start the control program on the UR controller at {self.host}: "
                                  f"{fault_text(fault)}") from None
            raise DriverError(
                f"connected to the UR controller at {self.host} but could not start the control "
                f"program ({str(exc).strip()}). Put the robot in remote control (e-Series: "
                "pendant top-right, Remote), make sure no other program or client is driving it, "
                "clear any popup or protective stop on the pendant, and check that ports 29999 "
                "and 30003 are reachable. For a read-only connection set 'control: false' under "
                "robot in the rig file."
            ) from None

    def close(self) -> None:
        if self._ctl is not None and self._freedrive:
            try:  # never leave the arm in freedrive behind a closed connection
                self._ctl.endTeachMode()
            except Exception:  # noqa: BLE001 - closing must not raise
                pass
            self._freedrive = False
        if self._ctl is not None:
            try:  # ur_rtde's disconnect leaves its control script running on the controller
                self._ctl.stopScript()
            except Exception:  # noqa: BLE001 - closing must not raise
                pass
        for iface in (self._ctl, self._rx):
            if iface is None:
                continue
            try:
                getattr(iface, "close", iface.disconnect)()  # a ControlProcess also ends its child
            except Exception:  # noqa: BLE001 - closing must not raise
                pass
        self._ctl = None
        self._rx = None

    def reconnect(self) -> None:
        """Re-establish the RTDE link(s) after a drop; raises :class:`DriverError` if the
        controller still does not answer."""
        if self._rx is None:
            self.connect()
            return
        # Make sure data flows before handing over: ur_rtde's reconnect waits without limit.
        rtde_controller_version(self.host, self.settings.connect_timeout_s, data_timeout_s=self._stream.data_timeout_s)
        if not self._rx.isConnected():
            try:
                ok = self._rx.reconnect()
            except RuntimeError as exc:
                raise DriverError(unreachable_message(self.host, RTDE_PORT, str(exc).strip())) from None
            if not ok or not self._rx.isConnected():
                raise RobotFault(f"reconnecting to the UR controller at {self.host} failed; check the "
                                 "network and that the controller is running, then retry.", kind=LINK_LOST)
        # else: the link survived a stall; fresh packages resume on the same connection.
        self._stream.await_fresh(self._rx)
        if self._ctl is not None and not self._control_alive():
            # never ur_rtde's reconnect() on a dropped control interface (see drivers.ur_control):
            # a new interface, whose upload stops the program the old one left running
            self._drop_control()
            dead, self._ctl = self._ctl, None
            try:
                self._connect_control()
            finally:
                self._ctl = self._ctl or dead  # still lost if the new one failed

    def _control_alive(self) -> bool:
        try:
            return getattr(self._ctl, "alive", True) and bool(self._ctl.isConnected())
        except (RuntimeError, RobotFault):
            return False

    def _drop_control(self) -> None:
        """A control link is gone: end its process now (kept in ``_ctl`` for reconnect())."""
        kill = getattr(self._ctl, "kill", None)
        if kill is not None:
            kill("ended by the driver when the RTDE link dropped")
        self._freedrive = False
        self._program_lost = False

    def _require_rx(self):
        if self._rx is None:
            raise DriverError(f"the UR robot at {self.host} is not connected; call connect() first "
                              "(or use the driver as a context manager).")
        return self._rx

    def _require_ctl(self, what: str):
        self._require_rx()
        if self._ctl is None:
            raise DriverError(f"{what} needs the RTDE control interface, but the UR robot at "
                              f"{self.host} is connected read-only (control: false). Set "
                              "'control: true' under robot in the rig file.")
        return self._ctl

    # -- state -------------------------------------------------------------------------------
    @property
    def stalls(self) -> list[float]:
        """The data stalls waited out (s; the latest 100)."""
        return self._stream.stalls

    def info(self) -> RobotInfo:
        if self._info is None:
            raise DriverError(f"the UR robot at {self.host} is not connected; call connect() first.")
        return self._info

    def state(self) -> RobotState:
        """The latest state. A stream that stalls while the link stays up (a loaded machine, a busy
        controller) is waited out for up to ``stall_timeout_s``: only a lost link or a longer stall
        raises :class:`RobotFault`."""
        rx = self._require_rx()
        host_ns = time.time_ns()
        ts, waited = self._stream.fresh_timestamp(rx, self._ctl, self._drop_control)
        if waited:
            host_ns = time.time_ns()
        T = pose_to_matrix(rx.getActualTCPPose())
        q = np.asarray(rx.getActualQ(), dtype=float)
        qd = np.asarray(rx.getActualQd(), dtype=float)
        moving = bool(qd.size and np.abs(qd).max() > self.settings.moving_threshold)
        fault = fault_from_bits(rx.getSafetyStatusBits(), rx.getSafetyMode()) or fault_from_robot_mode(
            rx.getRobotMode())
        if fault is None and self._program_lost and self._ctl is not None and not self._ctl.isProgramRunning():
            fault = "program_stopped"  # from the pendant or the dashboard, mid-move: pause, not skip
        return RobotState(T_base_tcp=T, joints=q, controller_time_s=ts, host_time_ns=host_ns,
                          moving=moving, fault=fault)

    def check(self) -> RobotState:
        """The state, raising :class:`RobotFault` (``kind`` the fault) if a fault stops the robot."""
        s = self.state()
        if s.fault is not None:
            raise RobotFault(f"UR robot at {self.host}: {fault_text(s.fault)}", kind=s.fault)
        return s

    def speed_fraction(self) -> float:
        """The speed slider's setting on the pendant (``target_speed_fraction``, 0-1) times the
        controller's own trajectory scaling (``speed_scaling``): the share of the commanded speed
        the arm moves at."""
        rx = self._require_rx()
        return float(rx.getTargetSpeedFraction()) * float(rx.getSpeedScaling())

    def is_steady(self) -> bool:
        if self._ctl is not None:
            return bool(self._ctl.isSteady())
        return not self.state().moving

    # -- motion ------------------------------------------------------------------------------
    def move_to(self, T_base_tcp: np.ndarray, speed: float, acceleration: float) -> None:
        pose = matrix_to_pose(T_base_tcp)
        if not (0 < float(speed) <= MAX_TOOL_SPEED_M_S) or not (0 < float(acceleration) <= MAX_TOOL_ACCELERATION_M_S2):
            raise DriverError(f"moveL speed {speed} m/s / acceleration {acceleration} m/s^2 out of "
                              f"range (0, {MAX_TOOL_SPEED_M_S:g}] / (0, {MAX_TOOL_ACCELERATION_M_S2:g}].")
        ctl = self._require_ctl("moving the arm")
        if self._freedrive:
            raise DriverError("the arm is in freedrive; end freedrive before commanding a move.")
        self._wait_for_passing_mode()
        start = self.check().T_base_tcp
        self._ensure_program()
        try:
            ok = ctl.moveL(pose, float(speed), float(acceleration), True)
        except RuntimeError as exc:
            self._raise_after_failed_move(str(exc).strip(), start)
        if not ok:
            self._raise_after_failed_move("moveL returned False", start)
        try:
            self._wait_for_move(np.asarray(T_base_tcp, dtype=float), start, float(speed), float(acceleration))
        except BaseException:
            # Ctrl-C, a fault, a lost link or a move that never ends: the arm must not go on by itself
            try:
                ctl.stopL(STOP_DECELERATION_M_S2)
            except Exception:  # noqa: BLE001 - the original error is the one to report
                pass
            raise
        self.check()

    def _wait_for_passing_mode(self) -> None:
        """Waits while the arm passes through a robot mode on its way to RUNNING (booting after
        power on, releasing its brakes, a safety confirmation on the pendant): not a fault."""
        deadline = time.monotonic() + self.settings.mode_wait_s
        while (mode := int(self._rx.getRobotMode())) in PASSING_MODES:
            if time.monotonic() > deadline:
                raise RobotFault(f"the UR robot at {self.host} stayed in robot mode {ROBOT_MODES[mode]} for "
                                 f"{self.settings.mode_wait_s:g} s (mode_wait_s). Finish what the teach pendant "
                                 "asks for (power on, brake release, confirm the safety settings), then continue.",
                                 kind=MODE_WAIT)
            self.state()  # the link and stall checks
            time.sleep(0.05)

    def _wait_for_move(self, T: np.ndarray, start: np.ndarray, speed: float, acceleration: float) -> None:
        """Waits (in Python, so Ctrl-C is seen) until the arm is still at ``T``. The move was sent
        asynchronously because ur_rtde's blocking moveL cannot be interrupted and waits forever
        for a move the controller never finishes (a paused program, a popup). Raises
        :class:`RobotFault` on a stop, a lost connection or when the move takes far longer than
        its speed and acceleration allow at the speed slider's setting (``move_timeout_margin_s``
        on top), counted in the controller's time, so a stalled stream does not use it up."""
        dist = float(np.linalg.norm(T[:3, 3] - start[:3, 3]))
        angle = float(tf.rotation_angle(T[:3, :3] @ start[:3, :3].T))  # UR reads v and a as rad/s, rad/s^2 for turns
        expected = max(dist, angle) / speed + 2.0 * speed / acceleration
        clock = MoveClock(2.0 * expected + self.settings.move_timeout_margin_s)
        watch = MoveWatch(self._ctl)
        while True:
            s = self.state()
            if s.fault is not None:
                raise RobotFault(f"the UR robot at {self.host} stopped mid-move: {fault_text(s.fault)}",
                                 kind=s.fault, sent=True)
            here = s.T_base_tcp
            if (not s.moving and np.linalg.norm(here[:3, 3] - T[:3, 3]) <= ARRIVED_M
                    and tf.rotation_angle(here[:3, :3] @ T[:3, :3].T) <= ARRIVED_RAD):
                return
            abandoned = watch.abandoned(s.moving)
            if abandoned:
                self._program_lost = abandoned == "the control program stopped"
                raise RobotFault(f"the UR controller at {self.host} abandoned the move short of the target "
                                 f"({abandoned}). Check the teach pendant for a stopped program or a popup, "
                                 "then retry.", kind="program_stopped" if self._program_lost else "", sent=True)
            if clock.over(s.controller_time_s, self.speed_fraction()):
                raise RobotFault(f"the UR robot at {self.host} did not complete the move within "
                                 f"{clock.describe()} (it was stopped). Check the teach pendant for a paused "
                                 "program or a popup, then retry.", sent=True)
            time.sleep(0.008)

    def _ensure_program(self) -> None:
        """A protective stop or a pendant action ends ur_rtde's control script; upload it again."""
        ctl = self._ctl
        if not hasattr(ctl, "isProgramRunning") or ctl.isProgramRunning():
            return
        try:
            ok = ctl.reuploadScript()
        except RuntimeError as exc:
            ok, why = False, str(exc)
        else:
            why = "reuploadScript returned False"
        deadline = time.monotonic() + PROGRAM_START_S  # the controller starts it a moment after the upload
        while ok and not ctl.isProgramRunning() and time.monotonic() < deadline:
            time.sleep(0.01)
        self._program_lost = self._program_lost and not (ok and ctl.isProgramRunning())
        if not ok or not ctl.isProgramRunning():
            raise RobotFault(f"the ur_rtde control program on {self.host} is not running and could not be "
                             f"restarted ({why}). Check the teach pendant (remote control, popups), then "
                             "reconnect.")

    def _raise_after_failed_move(self, why: str, start: np.ndarray):
        """The controller did not take the move. A safety fault seen within 0.2 s (the safety words
        may take a package or two to arrive) is the answer; else a control program that ended while
        the arm stayed where it was is the controller refusing the move (its runtime error: a target
        or a path it cannot follow): :class:`MoveRejected`, never sent again as it is."""
        deadline = time.monotonic() + 0.2
        s = self.state()
        while not s.fault and time.monotonic() < deadline:
            time.sleep(0.01)
            s = self.state()
        if s.fault:
            raise RobotFault(f"the UR robot at {self.host} stopped as the move was sent: {fault_text(s.fault)}",
                             kind=s.fault, sent=True)
        stayed = float(np.linalg.norm(s.T_base_tcp[:3, 3] - start[:3, 3])) <= ARRIVED_M and not s.moving
        running = self._ctl.isProgramRunning() if hasattr(self._ctl, "isProgramRunning") else True
        if stayed and not running:
            raise MoveRejected(f"the UR controller at {self.host} refused the move ({why}): its control program "
                               "ended as the move was sent, as it does on a runtime error (a target or a path it "
                               "cannot follow: out of reach, through a singularity, past a joint limit). Nothing "
                               "moved; the pose is not sent again. The pendant's log names the error.")
        if not running:
            self._program_lost = True
            raise RobotFault(f"the UR robot at {self.host} did not complete the move: {fault_text('program_stopped')}",
                             kind="program_stopped", sent=True)
        raise RobotFault(f"the UR robot at {self.host} did not complete the move ({why}). Check "
                         "the teach pendant for a popup or a stopped program, then retry.", sent=True)

    def reachable(self, T_base_tcp: np.ndarray) -> bool | None:
        """Whether the controller can reach ``T_base_tcp`` inside its own safety settings
        (``isPoseWithinSafetyLimits``: an inverse-kinematics solution, the safety planes, the tool
        orientation limits and the arm's range), or ``None`` when it cannot be asked (read-only
        connection, or freedrive on). Nothing moves; raises :class:`RobotFault` when the control
        interface fails."""
        pose = matrix_to_pose(T_base_tcp)
        self._require_rx()
        if self._ctl is None or self._freedrive:
            return None
        self._ensure_program()
        try:
            return bool(self._ctl.isPoseWithinSafetyLimits(pose))
        except RuntimeError as exc:
            raise RobotFault(f"could not ask the UR controller at {self.host} whether a pose is reachable "
                             f"({str(exc).strip()}); check the connection and the teach pendant, then "
                             "reconnect.") from None

    def stop(self) -> None:
        if self._ctl is not None:
            try:
                self._ctl.stopL(2.0)
            except RuntimeError as exc:
                raise RobotFault(f"stopL failed on the UR robot at {self.host} ({exc}).") from None

    def set_freedrive(self, enabled: bool) -> None:
        ctl = self._require_ctl("freedrive")
        if enabled:
            self.check()
            self._ensure_program()
            ok = ctl.teachMode()
        else:
            ok = ctl.endTeachMode()
        if ok is False:
            s = self.state()
            raise RobotFault(f"the UR robot at {self.host} refused to {'enter' if enabled else 'leave'} "
                             f"freedrive{': ' + s.fault.replace('_', ' ') if s.fault else ''}. "
                             f"{FAULT_HELP.get(s.fault, 'Check the teach pendant for a popup.')}")
        self._freedrive = bool(enabled)

    def clear_fault(self) -> None:
        """Unlock a protective stop through the dashboard server (the arm must have been
        stopped for 5 s, as on the pendant); other faults need the pendant."""
        s = self.state()
        if s.fault is None:
            return
        if s.fault == "program_stopped":
            self._ensure_program()
            return
        if s.fault != "protective_stop":
            raise RobotFault(f"UR robot at {self.host}: {s.fault.replace('_', ' ')} cannot be cleared "
                             f"remotely. {FAULT_HELP.get(s.fault, '')}")
        unlock_protective_stop(self.host, self.settings.dashboard_port or DASHBOARD_PORT,
                               self.settings.connect_timeout_s, self.settings.unlock_wait_s)
        deadline = time.monotonic() + 2.0
        while self.state().fault == "protective_stop" and time.monotonic() < deadline:
            time.sleep(0.02)
        if self._ctl is not None:
            self._ensure_program()


"""The simulated UR arm (a UR5 unless ``robot.sim.model`` names another of
:data:`ur_arms.ARMS`): real kinematics, moves that take time, faults on request.

Like a real controller it reports its TCP pose through its own calibrated kinematics (``kin``:
the arm's nominal DH table, ``nominal_kin``, plus the factory calibration drawn once per robot,
``robot.sim.factory_calibration``) while the true arm (``true_kin``: the calibrated table
perturbed once per robot by the calibration's residual, ``robot.sim.kinematic_error``) is what
moves and what the cameras see, and every reading carries fresh noise
(``robot.sim.reading_noise``). Joints are reported exactly; moves are planned through the
calibrated table, as the controller does. The error model: :mod:`drivers.sim.robot_settings`.

Settings: the rig file's ``robot`` section, parsed into
:class:`drivers.sim.robot_settings.SimRobotSettings` (its docstring lists the keys).

A move is a straight line in Cartesian space (translation linear, rotation along the geodesic)
with a trapezoidal velocity profile honouring ``speed``/``acceleration`` (and the rotational
limits); the joint path is computed by inverse kinematics along the line before the move starts,
so an unreachable target, a path leaving the workspace or crossing a singularity is refused with
:class:`DriverError` and nothing moves. Every command (accepted or refused) is appended to
``commanded_targets``.

The controller clock (``controller_time_s``) is the simulated clock (:class:`SimClock`): seconds
since the simulated controller started, running ``time_scale`` times faster than the host clock
(``robot.sim.clock: wall``, the default), or advancing only by what the simulation waits for
(``virtual``: every reading, frame and controller time is then a function of the rig, its seeds
and the commands, not of the host's timing; ``wait_clock()`` hands that clock to a session's
steady wait). Host times are real ``time.time_ns()``.

Faults for tests: ``inject_fault("protective_stop" | "emergency_stop", after_s=...)`` (simulated
seconds from now; a move in progress halts where it is at that instant), ``clear_fault()``,
``inject_disconnect(after_s=...)`` (then ``state()`` and ``move_to`` raise :class:`RobotFault`
until ``reconnect()``). ``snapshot()`` is the physical truth whatever the connection state and
``rtde_values()`` the same as RTDE variables (for the loopback controller,
:mod:`drivers.sim.controller`); the fault names are :data:`drivers.sim.faults.FAULT_KINDS`.

Beyond the interface: ``move_to(..., asynchronous=True)`` + ``wait_until_steady()``; freedrive
moves only through ``drag_to(T_base_tcp)`` (the operator's hand); ``teleport(joints)`` sets up
a test scene; ``joints_at(t)`` / ``T_base_tcp_at(t)`` (the controller's table, noise-free) /
``true_T_base_tcp_at(t)`` (the true arm: rendering, motion blur) give the pose at a past simulated
instant of the current move; ``kin``, ``nominal_kin`` and ``true_kin`` are
:class:`kinematics.ArmKinematics`.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.base import Robot, RobotInfo, RobotState
from hybrid_handeye.drivers.errors import DriverError, RobotFault
from hybrid_handeye.drivers.sim.clock import CLOCKS, SimClock
from hybrid_handeye.drivers.sim.cycles import CycleTable
from hybrid_handeye.drivers.sim.faults import FAULT_KINDS, FAULTS
from hybrid_handeye.drivers.sim.motion import Motion, trapezoid
from hybrid_handeye.drivers.sim.robot_settings import DEFAULT_START_JOINTS, SimRobotSettings
from hybrid_handeye.kinematics import ArmKinematics
from hybrid_handeye.ur_arms import ARMS, controller_identity

__all__ = ["CLOCKS", "DEFAULT_START_JOINTS", "FAULT_KINDS", "CommandedTarget", "SimClock", "SimRobot", "trapezoid"]
_PATH_STEP_M = 0.01
_PATH_STEP_RAD = 0.05
_MAX_JOINT_STEP = 0.35  # rad between consecutive path samples; more means a singularity or a flip
FROZEN_RATE = 1e-9  # a frozen move's own time runs this fast (freeze_move: it stands still)


@dataclass(frozen=True)
class CommandedTarget:
    T_base_tcp: np.ndarray
    speed: float
    acceleration: float
    controller_time_s: float
    accepted: bool
    reason: str = ""


class SimRobot(Robot):
    """A simulated UR arm behind the :class:`drivers.base.Robot` interface. ``info()`` answers as
    its controller would: the family name (``UR5`` for a UR5e too) and a 3.x (CB3) or 5.x
    (e-Series) controller version."""

    def __init__(self, cfg: dict | SimRobotSettings | None = None):
        self.settings = settings = SimRobotSettings.parse(cfg)
        self.clock = SimClock(settings.time_scale, mode=settings.sim.clock)
        self.arm = settings.arm
        try:
            self.nominal_kin = ArmKinematics(tcp_offset=settings.tcp_offset, joint_limits=settings.joint_limits,
                                             params=ARMS[self.arm])
        except ValueError as exc:
            raise DriverError(f"robot: {exc}.") from None
        sim = settings.sim
        self.arm_error = sim.arm_error
        rng = np.random.default_rng  # one stream per drawn thing: the arm's residual 1, readings 2, calibration 3
        calibrated = sim.factory_error.perturb(ARMS[self.arm], rng((sim.factory_seed, 3)))
        self.kin = ArmKinematics(self.nominal_kin.tcp_offset, self.nominal_kin.joint_limits, params=calibrated)
        true_params = self.arm_error.perturb(calibrated, rng((sim.kinematic_seed, 1)))
        self.true_kin = ArmKinematics(self.kin.tcp_offset, self.kin.joint_limits, params=true_params)
        self._reading_rng = rng((sim.seed, 2))
        self._cycles = CycleTable(self.kin, self.arm_error.read, self._reading_rng)
        self.max_speed = sim.max_speed
        self.max_acceleration = sim.max_acceleration
        self.rot_speed = sim.rot_speed
        self.rot_acceleration = sim.rot_acceleration
        self.max_joint_speed = sim.max_joint_speed
        self._slider = 1.0  # the pendant's speed slider (an emulated controller sets it)
        q0 = np.array(DEFAULT_START_JOINTS if sim.start_joints is None else sim.start_joints, dtype=float)
        if not self.kin.within_limits(q0):
            raise DriverError(f"rig file: robot.sim.start_joints must be six joint angles (rad) inside the joint "
                              f"limits, got {q0.tolist()!r}.")
        self._lock = threading.RLock()
        self._q = q0.copy()
        self._motion: Motion | None = None
        self._freezes: list[tuple[int, float]] = []  # (target number, s into its move) to stand still at
        self._frozen: Motion | None = None
        self._fault: str | None = None
        self._pending: list[tuple[float, str]] = []  # (sim time, fault kind or "disconnect")
        self._connected = False
        self._link_lost = False
        self._freedrive = False
        self._stop_requested = False
        self.commanded_targets: list[CommandedTarget] = []

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        with self._lock:
            self._connected = True
            self._link_lost = False

    def close(self) -> None:
        with self._lock:
            self.stop()  # a blocking move_to in another thread raises
            self._connected = False

    def reconnect(self) -> None:
        with self._lock:
            self._update()
            self._connected = True
            self._link_lost = False

    def info(self) -> RobotInfo:
        model, version = controller_identity(self.arm)
        return RobotInfo(model=model, controller_version=f"{version}-sim", serial=f"sim-{self.arm.lower()}",
                         tcp_offset=tuple(float(x) for x in self.kin.tcp_offset),
                         extra={"simulated": True, "time_scale": self.clock.time_scale,
                                "clock": self.clock.mode})

    def wait_clock(self) -> SimClock | None:
        """The virtual clock (simulated seconds), for waits on this arm that must count its time
        rather than the host's (:func:`acquire.capture.wait_until_steady`); None on the wall clock."""
        return self.clock if self.clock.virtual else None

    # ------------------------------------------------------------------ state
    def _update(self) -> float:
        """Advance the simulation to now (apply due faults, finish moves); returns sim time."""
        now = self.clock.now()
        if self._freezes:
            self._apply_freezes(now)
        if self._pending:
            due = sorted(p for p in self._pending if p[0] <= now)
            self._pending = [p for p in self._pending if p[0] > now]
            for t, kind in due:
                if self._motion is not None and t < self._motion.end:
                    self._q = self._motion.joints_at(max(t, self._motion.t0))
                    self._motion = None
                if kind == "disconnect":
                    self._link_lost = True
                else:
                    self._fault = kind
        if self._motion is not None and now >= self._motion.end:
            self._q = self._motion.joints_at(self._motion.end)
            self._motion = None
        return now

    def joints_at(self, t: float | None = None) -> np.ndarray:
        """Joint angles at simulated time ``t`` (default now; clamped to now) in the current move."""
        with self._lock:
            now = self._update()
            m = self._motion
            if m is None:
                return self._q.copy()
            return m.joints_at(now if t is None else min(t, now))

    def T_base_tcp_at(self, t: float | None = None) -> np.ndarray:
        """The pose the controller's table gives for the joints at ``t`` (no reading noise)."""
        return self.kin.fk(self.joints_at(t))

    def true_T_base_tcp_at(self, t: float | None = None) -> np.ndarray:
        """The true arm's TCP pose at ``t`` (what the cameras see)."""
        return self.true_kin.fk(self.joints_at(t))

    def current_fault(self) -> str | None:
        """The fault now (cheap: no pose, no reading drawn), whatever the connection state."""
        with self._lock:
            self._update()
            return self._fault

    def is_moving(self) -> bool:
        with self._lock:
            self._update()
            return self._motion is not None

    def snapshot(self) -> RobotState:
        """The physical state, never raising (the connection state does not matter)."""
        with self._lock:
            now = self._update()
            moving = self._motion is not None
            q = self._motion.joints_at(now) if moving else self._q.copy()
            fault = self._fault
            T = self.arm_error.read(self.kin.fk(q), self._reading_rng)
        return RobotState(T_base_tcp=T, joints=q, controller_time_s=now,
                          host_time_ns=time.time_ns(), moving=moving, fault=fault)

    def joint_velocities(self, dt: float = 1e-3) -> np.ndarray:
        """Joint speeds (rad/s, simulated time) by a central difference around now."""
        with self._lock:
            now = self._update()
            m = self._motion
            if m is None:
                return np.zeros(6)
            return (m.joints_at(now + dt) - m.joints_at(now - dt)) / (2 * dt)

    def tcp_velocity(self, dt: float = 1e-3) -> np.ndarray:
        """TCP twist [vx, vy, vz, wx, wy, wz] in the base frame (m/s, rad/s) around now."""
        with self._lock:
            now = self._update()
            m = self._motion
            if m is None:
                return np.zeros(6)
            Ta, Tb = self.kin.fk(m.joints_at(now - dt)), self.kin.fk(m.joints_at(now + dt))
        w = tf.log_so3(Tb[:3, :3] @ Ta[:3, :3].T) / (2 * dt)
        return np.concatenate([(Tb[:3, 3] - Ta[:3, 3]) / (2 * dt), w])

    def rtde_values(self) -> dict:
        """The physical state as RTDE output variables (UR's names and units), e.g. the
        ``state_source`` of :class:`drivers.sim.controller.RTDEServer`; a fault sets ``safety_mode``
        and ``safety_status_bits`` as the controller does. The values of the latest controller cycle
        (its time is ``timestamp``; :mod:`drivers.sim.cycles` computes them a chunk of cycles at a
        time: the emulator streams this at up to 500 Hz)."""
        with self._lock:
            now = self._update()
            values = self._cycles.values(now, self._motion, self._q)
            fault = self._fault
        if fault is not None:
            values.update(FAULTS.get(fault, {}))
        return values

    def state(self) -> RobotState:
        with self._lock:
            self._check_link()
        return self.snapshot()

    def _check_link(self) -> None:
        if not self._connected:
            raise DriverError("the simulated robot is not connected; call connect() (or use it as a "
                              "context manager) first.")
        self._update()
        if self._link_lost:
            raise RobotFault("lost the connection to the simulated robot (injected disconnect); "
                             "call reconnect().")

    # ------------------------------------------------------------------ motion
    def move_to(self, T_base_tcp: np.ndarray, speed: float, acceleration: float,
                asynchronous: bool = False, rotation_limits: tuple[float, float] | None = None) -> None:
        """``rotation_limits`` (rad/s, rad/s^2): the turn's speed and acceleration, as a UR controller
        reads moveL's ``v`` and ``a`` for the tool's rotation; default the arm's own
        ``rot_speed``/``rot_acceleration``."""
        T = np.array(T_base_tcp, dtype=float)
        with self._lock:
            now = self._update()
            try:
                self._check_link()
                motion = self._plan(T, speed, acceleration, rotation_limits or (self.rot_speed, self.rot_acceleration))
            except DriverError as exc:
                self.commanded_targets.append(CommandedTarget(T, float(speed), float(acceleration), now,
                                                              False, str(exc)))
                raise
            self.commanded_targets.append(CommandedTarget(T, float(speed), float(acceleration), now, True))
            self._stop_requested = False
            self._motion = motion
        if asynchronous:
            return
        self.wait_until_steady()

    def wait_until_steady(self, timeout_s: float | None = None) -> None:
        """Block until the current move ends; raises RobotFault if it ended in a fault or a lost
        link, DriverError if it was stopped."""
        wall0 = time.monotonic()
        while True:
            with self._lock:
                self._update()
                if self._link_lost:
                    raise RobotFault("lost the connection to the simulated robot during the move; "
                                     "call reconnect().")
                if self._fault is not None:
                    raise RobotFault(f"{self._fault.replace('_', ' ')} during the move; the robot halted. "
                                     "Clear the fault (clear_fault()) before moving again.")
                if self._motion is None:
                    if self._stop_requested:
                        self._stop_requested = False
                        raise DriverError("the move was interrupted by stop(); the robot halted short of "
                                          "the target.")
                    return
                until = self._motion.end
                if self._pending:
                    until = min(until, min(p[0] for p in self._pending))
            if timeout_s is not None and time.monotonic() - wall0 > timeout_s:
                raise DriverError(f"the simulated robot was still moving after {timeout_s} s.")
            self.clock.wait_until(until)

    def _plan(self, T: np.ndarray, speed: float, acceleration: float, rotation: tuple[float, float]) -> Motion:
        if self._fault is not None:
            raise RobotFault(f"the robot is in a {self._fault.replace('_', ' ')}; clear it before moving.")
        if self._freedrive:
            raise DriverError("freedrive is on; turn it off (set_freedrive(False)) before a programmed move.")
        if self._motion is not None:
            raise DriverError("the simulated robot is already moving; wait for the move to end or stop() it.")
        for name, v, hi in (("speed", speed, self.max_speed), ("acceleration", acceleration,
                                                                 self.max_acceleration)):
            if not np.isfinite(v) or v <= 0 or v > hi:
                raise DriverError(f"move {name} {v!r} is outside (0, {hi}] (the simulated UR5's limit).")
        if not tf.is_rigid(T):
            raise DriverError("move target must be a 4x4 rigid transform T_base_tcp.")
        R = T[:3, :3]
        q_start = self._q.copy()
        if self.kin.ik(T, near=q_start) is None:
            p = np.round(T[:3, 3], 3).tolist()
            raise DriverError(f"move target at {p} m is out of the simulated UR5's reach or joint limits.")
        T0 = self.kin.fk(q_start)
        L = float(np.linalg.norm(T[:3, 3] - T0[:3, 3]))
        R0 = T0[:3, :3]
        turn = tf.log_so3(R0.T @ R)  # the turn in the start's frame: the path is R0 exp(s turn), s in [0, 1]
        theta = float(np.linalg.norm(turn))
        n = int(max(2, np.ceil(L / _PATH_STEP_M) + 1, np.ceil(theta / _PATH_STEP_RAD) + 1))
        s = np.linspace(0.0, 1.0, n)
        path = np.tile(np.eye(4), (n, 1, 1))
        path[:, :3, :3] = [R0 @ tf.exp_so3(si * turn) for si in s]
        path[:, :3, 3] = T0[:3, 3] + s[:, None] * (T[:3, 3] - T0[:3, 3])
        # every sample after the start, each nearest the one before (the whole path's inverse at once)
        qs = np.vstack([q_start, self.kin.ik_path(path[1:], near=q_start)])
        for i in range(1, n):
            if i == len(qs):
                raise DriverError(f"the straight path to the target leaves the simulated UR5's workspace at "
                                  f"{np.round(path[i, :3, 3], 3).tolist()} m; choose a nearer target.")
            if np.max(np.abs(qs[i] - qs[i - 1])) > _MAX_JOINT_STEP:
                raise DriverError(f"the straight path to the target passes near a singularity at "
                                  f"{np.round(path[i, :3, 3], 3).tolist()} m (a joint would flip); "
                                  "choose another target.")
        rot_speed, rot_acc = (float(v) for v in rotation)
        dur_t, prof_t = trapezoid(L, float(speed), float(acceleration))
        dur_r, prof_r = trapezoid(theta, rot_speed, rot_acc)
        if dur_t >= dur_r:
            duration, profile, scale = dur_t, prof_t, L
            peak_ds_dt = min(float(speed), np.sqrt(float(acceleration) * L)) / L if L > 0 else 0.0
        else:
            duration, profile, scale = dur_r, prof_r, theta
            peak_ds_dt = min(rot_speed, np.sqrt(rot_acc * theta)) / theta
        dq_ds = np.abs(np.diff(qs, axis=0)) / np.diff(s)[:, None]
        peak_qd = float(dq_ds.max()) * peak_ds_dt if n > 1 else 0.0
        if peak_qd > self.max_joint_speed:
            k = int(np.argmax(dq_ds.max(axis=1)))
            where = np.round(T0[:3, 3] + s[k] * (T[:3, 3] - T0[:3, 3]), 3).tolist()
            raise DriverError(f"the move would turn joint {int(np.argmax(dq_ds[k])) + 1} at {peak_qd:.2f} rad/s "
                              f"(limit {self.max_joint_speed:.2f}) near {where} m, close to a singularity; "
                              "move slower or choose another target.")
        # the move starts once planned (planning takes wall time, i.e. simulated time too)
        return Motion(t0=self.clock.now(), duration=duration, profile=profile, s_samples=s, q_samples=qs,
                       scale=max(scale, 1e-9), rate=self._slider)

    def _halt(self) -> None:
        if self._motion is not None:
            self._q = self._motion.joints_at(self.clock.now())
            self._motion = None

    def stop(self, deceleration: float | None = None) -> None:
        """Halt at once, or with ``deceleration`` (m/s^2, rad/s^2 for a turn) slow down along the
        path to a stop as a real arm does on ``stopL(a)``."""
        with self._lock:
            now = self._update()
            if self._motion is None:
                return
            slowing = None if deceleration is None else self._motion.stopping(now, float(deceleration))
            if slowing is None:
                self._halt()
            else:
                self._motion = slowing
            self._stop_requested = True

    def set_speed_fraction(self, fraction: float) -> None:
        """The pendant's speed slider (0.01-1): moves, also the one under way, run at that share of
        their speed."""
        with self._lock:
            now = self._update()
            self._slider = min(1.0, max(0.01, float(fraction)))
            if self._motion is not None:
                self._motion.rescale(now, self._slider)

    # ------------------------------------------------------------------ freedrive and operator
    def set_freedrive(self, enabled: bool) -> None:
        with self._lock:
            self._check_link()
            if enabled and self._motion is not None:
                raise DriverError("cannot enter freedrive while the robot is moving.")
            if enabled and self._fault is not None:
                raise RobotFault(f"cannot enter freedrive during a {self._fault.replace('_', ' ')}.")
            self._freedrive = bool(enabled)

    @property
    def freedrive(self) -> bool:
        return self._freedrive

    def drag_to(self, T_base_tcp: np.ndarray) -> np.ndarray:
        """The operator's hand moves the arm (freedrive only) to a TCP pose; returns the joints."""
        with self._lock:
            if not self._freedrive:
                raise DriverError("the arm can be moved by hand only in freedrive (set_freedrive(True)).")
            q = self.kin.ik(np.asarray(T_base_tcp, dtype=float), near=self._q)
            if q is None:
                raise DriverError("the arm cannot be dragged there: out of reach or joint limits.")
            self._q = q
            return q.copy()

    def teleport(self, joints) -> None:
        """Set the joints instantly (simulation set-up only; not a robot motion)."""
        q = np.asarray(joints, dtype=float).ravel()
        if q.shape != (6,) or not self.kin.within_limits(q):
            raise DriverError(f"joints {joints!r} are not six angles inside the joint limits.")
        with self._lock:
            self._update()
            if self._motion is not None:
                raise DriverError("cannot teleport while the robot is moving.")
            self._q = q.copy()

    # ------------------------------------------------------------------ faults
    def inject_fault(self, kind: str = "protective_stop", after_s: float = 0.0) -> None:
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind must be one of {FAULT_KINDS}, got {kind!r}")
        with self._lock:
            self._pending.append((self.clock.now() + float(after_s), kind))
            self._update()

    def inject_disconnect(self, after_s: float = 0.0) -> None:
        with self._lock:
            self._pending.append((self.clock.now() + float(after_s), "disconnect"))
            self._update()

    def freeze_move(self, n: int, after_s: float) -> None:
        """A test's hold (the emulator's ``after N COMMAND``): the arm's ``n``-th move stands still
        ``after_s`` (simulated) into it, the move not over, until :meth:`unfreeze`; exactly there
        however late any thread looks (applied as the arm's time passes it)."""
        with self._lock:
            self._freezes.append((int(n), float(after_s)))

    def unfreeze(self) -> None:
        """The frozen move goes on from where it stood (at the speed slider's rate)."""
        with self._lock:
            now = self._update()
            if self._frozen is not None and self._frozen is self._motion:
                self._motion.rescale(now, self._slider)
            self._frozen = None

    def _apply_freezes(self, now: float) -> None:
        sent, m = self.commanded_targets, self._motion
        for n, after_s in list(self._freezes):
            if len(sent) < n:
                continue
            t = sent[n - 1].controller_time_s + after_s
            if now < t:
                continue
            self._freezes.remove((n, after_s))
            if m is not None and m.t0 <= sent[n - 1].controller_time_s and t < m.end:
                m.rescale(t, FROZEN_RATE)  # the move's own time stops at t: the arm stands where it was then
                self._frozen = m

    def clear_fault(self) -> None:
        with self._lock:
            self._update()
            self._fault = None

"""Simulated cameras on an emulated UR arm: the rig shape, the emulator's arm and its mirror.

A rig may drive the emulated UR controller (``handeye sim-robot``) through the real UR driver
while its cameras are simulated::

    robot:
      driver: ur
      host: 127.0.0.2            # a loopback address: the emulator, never a real arm
      sim: {...}                 # the emulated arm: robot.sim of a simulated rig
                                 # (drivers.sim.robot_settings), e.g. model, seed, kinematic_error
    cameras:
      wrist: {mount: wrist, driver: sim, true_pose: ..., intrinsics: ...}

Two processes then hold the same simulated arm (same ``robot.sim`` settings, so the same seed,
the same calibrated table the controller reports through and the same true kinematics):

- the emulator (``handeye sim-robot --rig RIG``, ``ServerProcess(rig=...)``) runs the arm that
  moves: the factory's ``emulator_robot`` builds it from :func:`emulator_rig` and starts it
  where the rig's first wrist camera sees group 0's board, exactly as a simulated rig starts
  (deterministic from the seed); the session's factory computes the same start;
- the session process renders the simulated cameras through :class:`ArmMirror`: the true arm
  (what a camera sees) at the joints the UR driver last read (``actual_q``: the encoders), while
  the session records the pose the controller reports (its calibrated table plus reading noise),
  as on a real cell. The mirror never commands the arm.

Freedrive: a real arm in teach mode is moved by a hand, not over RTDE. The simulated operator's
hand (``SimOperator.hand_guide`` -> :meth:`ArmMirror.drag_to`) sends the emulator-only dashboard
command ``sim hand_guide x y z rx ry rz``, which the emulator carries out only while its arm is in
teach mode (a real controller answers that it does not understand it).

Motion blur: none. The mirror knows only the latest joints, not the path between them, so
:meth:`ArmMirror.is_moving` is always False and a frame shows the arm where the driver last read
it; the session captures a still arm only (it checks the robot's state before and after).
"""

from __future__ import annotations

import time

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.errors import DriverError, RobotFault
from hybrid_handeye.drivers.sim.clock import SimClock
from hybrid_handeye.drivers.sim.robot import SimRobot

# not a UR command: the emulator's simulated hand (its dashboard, drivers.sim.controller.dashboard,
# answers it); defined here, on the side that sends it, so that this module imports nothing of the
# emulator (which reaches drivers.factory, which builds this module's ArmMirror)
HAND_COMMAND = "sim hand_guide"

HAND_SETTLE_S = 2.0  # the dragged joints must show in the driver's readings within this


def emulator_rig(raw_rig: dict) -> dict:
    """The simulated rig both processes build the emulated arm from: the ``robot`` section's
    ``sim`` and ``tcp_offset`` as a real-time simulated arm (the emulator runs on the wall clock
    like a controller), and the simulated cameras only (they decide the start pose)."""
    robot_cfg = dict(raw_rig.get("robot") or {})
    sim = dict(robot_cfg.get("sim") or {})
    sim["realtime"] = True
    sim["clock"] = "wall"  # the emulator's clients poll it in real time
    robot = {"driver": "sim", "sim": sim}
    for key in ("tcp_offset", "model"):  # robot.model: the arm when robot.sim.model leaves it out
        if robot_cfg.get(key) is not None:
            robot[key] = robot_cfg[key]
    cams = {n: c for n, c in (raw_rig.get("cameras") or {}).items()
            if isinstance(c, dict) and c.get("driver", "sim") == "sim"}
    return {"board": raw_rig.get("board"), "robot": robot, "cameras": cams}


class ArmMirror:
    """What the session's simulated cameras see of an emulated UR arm (see the module docstring).

    ``shadow``: a :class:`SimRobot` with the emulator's settings (its kinematics; its joints only
    until the driver has read the arm); ``robot``: the UR driver (``state()``, ``host``,
    ``settings.dashboard_port``)."""

    def __init__(self, shadow: SimRobot, robot):
        self.shadow = shadow
        self.robot = robot
        self.kin = shadow.kin  # the controller's calibrated table (what the emulator reports through)
        self.nominal_kin = shadow.nominal_kin
        self.true_kin = shadow.true_kin
        self.clock = SimClock(1.0)  # the cameras' own clock, on the wall clock
        self._q: np.ndarray | None = None

    def joints_at(self, t: float | None = None) -> np.ndarray:
        """The arm's joints as the driver last read them (``t`` is ignored: see the module
        docstring); before the driver connects, the start joints both processes computed."""
        try:
            self._q = np.asarray(self.robot.state().joints, dtype=float).copy()
        except (DriverError, RobotFault):  # not connected yet, or the link is stale: the arm is
            pass                           # where it was last seen
        return (self.shadow.joints_at() if self._q is None else self._q).copy()

    def T_base_tcp_at(self, t: float | None = None) -> np.ndarray:
        return self.kin.fk(self.joints_at(t))

    def true_T_base_tcp_at(self, t: float | None = None) -> np.ndarray:
        """The true arm's TCP pose: the true kinematics at the read joints."""
        return self.true_kin.fk(self.joints_at(t))

    def is_moving(self) -> bool:
        return False  # no motion blur (module docstring)

    def teleport(self, joints) -> None:
        """The start pose, before the driver has read the arm (the factory's set-up only)."""
        if self._q is not None:
            raise DriverError("the emulated arm cannot be teleported once the driver has read it.")
        self.shadow.teleport(joints)

    def drag_to(self, T_base_tcp: np.ndarray) -> np.ndarray:
        """The operator's hand moves the emulated arm (teach mode only); returns its joints once
        the driver reads them."""
        from hybrid_handeye.drivers.ur_safety import dashboard_query
        from hybrid_handeye.drivers.ur_settings import DASHBOARD_PORT

        pose = " ".join(f"{v:.9f}" for v in tf.pose6_from_T(np.asarray(T_base_tcp, dtype=float)))
        cmd = f"{HAND_COMMAND} {pose}"
        port = self.robot.settings.dashboard_port or DASHBOARD_PORT
        try:
            reply = dashboard_query(self.robot.host, [cmd], int(port))[cmd]
        except OSError as exc:
            raise DriverError(f"the simulated hand cannot reach the emulated controller at {self.robot.host}:"
                              f"{port} ({exc}).") from None
        if not reply.startswith("hand_guide:"):
            raise DriverError(f"the controller at {self.robot.host} did not take the simulated hand ({reply!r}); "
                              "simulated cameras need the emulated controller (handeye sim-robot --rig RIG).")
        words = reply.split()
        if words[1] != "ok":
            raise DriverError(f"the arm cannot be dragged there: {reply[len('hand_guide:'):].strip()}")
        q = np.array([float(v) for v in words[2:8]])
        deadline = time.monotonic() + HAND_SETTLE_S
        while np.abs(self.joints_at() - q).max() > 1e-9 and time.monotonic() < deadline:
            time.sleep(0.005)
        return q

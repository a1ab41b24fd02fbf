"""The simulated robot's rig-file settings (the ``robot`` section of a ``driver: sim`` rig),
parsed once into :class:`SimRobotSettings` (the error defaults are
:data:`kinematics.UR5_TYPICAL_ERROR`)::

    robot:
      driver: sim
      tcp_offset: [0, 0, 0, 0, 0, 0]   # [x, y, z, rx, ry, rz] of the TCP in the flange frame
      joint_limits: [[lo, hi], ...]    # six pairs (rad), inside the UR5's +-2 pi (default)
      model: UR5e                      # the arm the solve takes (ur_arms.ARMS; default: what
                                       # the recording's model and controller version say)
      sim:
        model: UR5            # the simulated arm (ur_arms.ARMS); default robot.model, else UR5
        time_scale: 20        # simulated seconds per wall-clock second
        realtime: false       # true: time_scale 1
        clock: wall           # wall: simulated time runs time_scale x the host clock; virtual:
                              # it advances only by what the simulation waits for (moves,
                              # settle times), paced by time_scale: same seed, same recording
        start_joints: [...]   # six angles (rad); default DEFAULT_START_JOINTS (tool down, in
                              # front of the base), except that drivers.factory then picks a
                              # board-facing pose
        max_speed: 3.0        # m/s accepted by move_to (the UR5's tool limit)
        max_acceleration: 15  # m/s^2
        rot_speed: 1.0        # rad/s and rad/s^2 used for the rotational part of a linear move
        rot_acceleration: 2.0
        max_joint_speed: 3.14 # rad/s (the UR5's 180 deg/s): faster joint motion is refused
        seed: 0               # the simulated rig's random seed (drivers.factory)
        operator: {...}       # the simulated operator's settings (drivers.sim.operator)
        factory_calibration:  # the controller's own calibrated DH table: nominal + these deltas
          link_mm: 0.8        #   sigma of every DH length a_i, d_i (mm)
          twist_deg: 0.25     #   sigma of every DH twist alpha_i (deg)
          joint_zero_deg: 0.04  # sigma of every joint zero offset (deg)
          seed: null          #   the draw (once per robot); null: robot.sim.seed
        kinematic_error:      # the true arm's DH parameters depart from the calibrated table's
          link_mm: 0.2        #   sigma of every DH length a_i, d_i (mm)
          twist_deg: 0.01     #   sigma of every DH twist alpha_i (deg)
          joint_zero_deg: 0.02  # sigma of every joint zero offset (deg)
          seed: null          #   the draw (once per robot); null: robot.sim.seed
        reading_noise:        # fresh noise on every reported TCP pose
          translation_mm: 0.02  # sigma per axis (mm)
          rotation_deg: 0.001   # sigma per axis (deg)

``kinematic_error: null`` and ``reading_noise: null`` (or all zeros) give a perfect robot: the
reported pose is then the true one, bit for bit. ``factory_calibration: null`` (or all zeros)
makes the controller's table the nominal one: it then reports the nominal forward kinematics of
its joints (exactly, without reading noise).

The robot's error model. A UR controller reports ``actual_TCP_pose`` computed from its joint
encoders through its own kinematic model: the nominal DH table corrected by the arm's factory
calibration; the arm itself departs from that model by what the calibration missed. The
simulated controller does the same with three tables of its arm (:data:`ur_arms.ARMS`, the
UR5's unless ``robot.sim.model`` or ``robot.model`` names another):

- the nominal table, the published one the solve knows;
- the controller's calibrated table, nominal + ``factory_calibration`` (small deltas of every
  a, d, alpha and theta0, drawn once per arm): it reports the TCP pose and plans its moves
  through it, as a real controller does;
- the true arm, the calibrated table + ``kinematic_error`` (the calibration's residual, drawn
  once per arm): what moves, renders and is seen.

So reported minus true is the residual plus reading noise, pose-dependent, smooth and
repeatable, and the reported poses stand off the nominal table's forward kinematics at the
same joints by the factory calibration, which the solve must tolerate when it checks the arm's
table (calibrate/bundle/arm_models.py) and models the residual (calibrate/bundle/kinematic.py).

How the defaults were sized (published real calibrations, measured misses) is in
docs/ACQUISITION.md, "The simulated arm's error".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass

from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.sim.clock import CLOCKS
from hybrid_handeye.kinematics import UR5_TYPICAL_ERROR as _UR5
from hybrid_handeye.kinematics import UR_FACTORY_CALIBRATION as _FACTORY
from hybrid_handeye.kinematics import ArmErrorModel
from hybrid_handeye.settings import parse_section, setting
from hybrid_handeye.ur_arms import known_arm

DEFAULT_START_JOINTS = (0.0, -1.9, 1.9, -1.571, -1.571, 0.0)


def _dh_delta_settings(name: str, section: str, doc: str, sigmas: ArmErrorModel) -> type:
    """A settings class for a DH-delta section (``robot.sim.<section>``): the sigmas of every DH
    length, twist and joint zero, and the draw's seed; ``sigmas`` gives its defaults. Both
    sections have these fields; only their defaults differ."""
    fields = [
        ("link_mm", float, setting(round(sigmas.link_m * 1e3, 9), lo=0, hi=50)),
        ("twist_deg", float, setting(round(math.degrees(sigmas.twist_rad), 9), lo=0, hi=5)),
        ("joint_zero_deg", float, setting(round(math.degrees(sigmas.joint_zero_rad), 9), lo=0, hi=5)),
        ("seed", int | None, setting(None, lo=0)),  # None: robot.sim.seed
    ]
    cls = make_dataclass(name, fields, frozen=True, namespace={"__doc__": f"``robot.sim.{section}``: {doc}"})
    cls.__module__ = __name__
    return cls


KinematicErrorSettings = _dh_delta_settings(
    "KinematicErrorSettings", "kinematic_error",
    "the true arm's departure from the controller's calibrated DH table (the factory calibration's residual).",
    _UR5)
FactoryCalibrationSettings = _dh_delta_settings(
    "FactoryCalibrationSettings", "factory_calibration",
    "the controller's calibrated table's departure from the nominal one.", _FACTORY)


@dataclass(frozen=True)
class ReadingNoiseSettings:
    """``robot.sim.reading_noise``: noise on every reported TCP pose (sigma per axis)."""

    translation_mm: float = setting(round(_UR5.translation_m * 1e3, 9), lo=0, hi=50)
    rotation_deg: float = setting(round(math.degrees(_UR5.rotation_rad), 9), lo=0, hi=5)


@dataclass(frozen=True)
class SimMotionSettings:
    """``robot.sim``: the simulated controller's clock, start pose and motion limits."""

    model: str | None = setting(None, convert=known_arm)  # None: robot.model, else UR5 (SimRobotSettings.arm)
    time_scale: float = setting(20.0, lo=0, lo_open=True)
    realtime: bool = setting(False)
    clock: str = setting("wall", choices=CLOCKS)  # drivers.sim.clock.SimClock
    start_joints: tuple[float, ...] | None = setting(None, length=6)  # None: see the module docstring
    max_speed: float = setting(3.0, lo=0, lo_open=True)
    max_acceleration: float = setting(15.0, lo=0, lo_open=True)
    rot_speed: float = setting(1.0, lo=0, lo_open=True)
    rot_acceleration: float = setting(2.0, lo=0, lo_open=True)
    max_joint_speed: float = setting(math.pi, lo=0, lo_open=True)
    seed: int = setting(0, lo=0)
    operator: dict | None = setting(None)  # parsed by drivers.sim.operator
    factory_calibration: FactoryCalibrationSettings | None = field(default_factory=FactoryCalibrationSettings)
    kinematic_error: KinematicErrorSettings | None = field(default_factory=KinematicErrorSettings)
    reading_noise: ReadingNoiseSettings | None = field(default_factory=ReadingNoiseSettings)

    @property
    def arm_error(self) -> ArmErrorModel:
        """The error model in SI units (zero where a section is null)."""
        n = self.reading_noise or ReadingNoiseSettings(0.0, 0.0)
        return ArmErrorModel(**_dh_sigmas(self.kinematic_error), translation_m=n.translation_mm * 1e-3,
                        rotation_rad=math.radians(n.rotation_deg))

    @property
    def kinematic_seed(self) -> int:
        return _draw_seed(self.kinematic_error, self.seed)

    @property
    def factory_error(self) -> ArmErrorModel:
        """The factory calibration's deltas in SI units (zero when null): the controller's table
        is ``factory_error.perturb(nominal)`` (drivers.sim.robot)."""
        return ArmErrorModel(**_dh_sigmas(self.factory_calibration))

    @property
    def factory_seed(self) -> int:
        return _draw_seed(self.factory_calibration, self.seed)


def _dh_sigmas(section) -> dict[str, float]:
    """A DH-delta section's sigmas as :class:`ArmErrorModel` fields in SI units (zero when null)."""
    if section is None:
        return {"link_m": 0.0, "twist_rad": 0.0, "joint_zero_rad": 0.0}
    return {"link_m": section.link_mm * 1e-3, "twist_rad": math.radians(section.twist_deg),
            "joint_zero_rad": math.radians(section.joint_zero_deg)}


def _draw_seed(section, seed: int) -> int:
    """The seed of a DH-delta section's draw: its own, else ``robot.sim.seed``."""
    return seed if section is None or section.seed is None else section.seed


@dataclass(frozen=True)
class SimRobotSettings:
    """The ``robot`` section of a simulated rig."""

    driver: str = setting("sim", choices=("sim",))
    tcp_offset: tuple[float, ...] | None = setting(None, length=6)
    joint_limits: tuple[tuple[float, float], ...] | None = setting(None, length=6)
    sim: SimMotionSettings = field(default_factory=SimMotionSettings)
    # the arm's stated kinematic accuracy {link_mm, twist_deg, joint_zero_deg}: read by the solve
    # (calibrate/bundle/kinematic.py), not by the driver
    kinematic_accuracy: dict | None = setting(None)
    model: str | None = setting(None, convert=known_arm)  # the arm the solve takes (not the driver)

    @property
    def arm(self) -> str:
        """The simulated arm's name: ``robot.sim.model``, else ``robot.model``, else UR5."""
        return self.sim.model or self.model or "UR5"

    @property
    def time_scale(self) -> float:
        """Simulated seconds per wall-clock second (1 with ``realtime``)."""
        return 1.0 if self.sim.realtime else self.sim.time_scale

    @classmethod
    def parse(cls, section) -> SimRobotSettings:
        """``section`` (None, a mapping, or already a :class:`SimRobotSettings`), raising
        :class:`DriverError` naming the key."""
        if isinstance(section, cls):
            return section
        return parse_section(cls, section, "rig file", error=DriverError, prefix="robot.")

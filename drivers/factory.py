"""Builds the drivers a rig file names: ``build_rig_drivers(raw_rig) -> RigDrivers``.

``raw_rig`` is the parsed rig YAML as a plain dict (``recordings.rig.Rig.raw``); this module
reads its ``robot``, ``cameras`` and ``board`` sections and nothing else.

Drivers (``driver:`` key; ``sim`` when left out):

- ``robot.driver``: ``sim`` -> :class:`drivers.sim.robot.SimRobot` in a :class:`SimWorld`;
  ``ur`` -> ``drivers.ur.URRobot(robot_cfg)``.
- ``cameras.<name>.driver``: ``sim`` -> :class:`drivers.sim.camera.SimCamera` in the same world
  (needs the simulated robot, or an emulated UR: below); ``oak`` ->
  ``drivers.oak.OakCamera(name, cfg)``; ``opencv`` -> ``drivers.opencv_camera.OpenCVCamera(name, cfg)``.
  Hardware drivers are imported only when a rig names them (or, to name the driver a stray key
  belongs to, when a camera section has one). A camera section holds only its driver's keys
  (the class's ``KEYS``): :func:`check_camera_keys` refuses any other one.

Simulated rig settings and their defaults (``robot``: parsed by
:class:`drivers.sim.robot_settings.SimRobotSettings`, whose docstring explains the robot's error
model) (everything is optional beyond the contract's
``board``, ``robot: {driver: sim}`` and each camera's ``mount``, ``driver``, ``true_pose`` and
``intrinsics``):

    robot:
      driver: sim
      tcp_offset: [0, 0, 0, 0, 0, 0]
      joint_limits: six [lo, hi] pairs       # default: the UR5's +-2 pi
      sim:
        time_scale: 20                       # simulated s per wall s; realtime: true for 1
        realtime: false
        clock: wall                          # virtual: reproducible runs (drivers.sim.clock)
        start_joints: [...]                  # default: a pose whose wrist camera looks
                                             # straight at the first board placement
        seed: 0                              # world, operator and robot randomness
        factory_calibration: {link_mm: 0.8, twist_deg: 0.25, joint_zero_deg: 0.04}  # the controller's
                                             # table off the nominal; null: nominal
        kinematic_error: {link_mm: 0.2, twist_deg: 0.01, joint_zero_deg: 0.02}   # null: perfect
        reading_noise: {translation_mm: 0.02, rotation_deg: 0.001}              # null: none
        max_speed: 3.0                       # m/s, max_acceleration: 15 m/s^2
        rot_speed: 1.0                       # rad/s, rot_acceleration: 2.0 rad/s^2
        operator:                            # the simulated operator (drivers.sim.operator)
          min_rotation_deg: 15               # board orientations differ by this much if possible
          max_tilt_deg: 35
          max_joint_change_rad: 2.0          # wrist views stay this close to the start joints
          candidates: 400
    cameras:
      <name>:
        device_id: sim-<name>
        sim: {blur_sigma_px: 0.8, noise_sigma: 2.0, vignetting: 0.25, light_gradient: 0.15,
              background_grey: 105, exposure_s: 0.008, motion_blur: true,
              motion_blur_samples: 5, color: false, seed: <from the name>}
    board:
      sim: {margin_m: <half a square>}       # white margin printed around the squares

Simulated cameras on a UR arm: only when ``robot.host`` is a loopback address, i.e. the emulated
controller (``handeye sim-robot --rig RIG``); the cameras then see the emulated arm through
:class:`drivers.sim.emulated.ArmMirror` (the true kinematics of ``robot.sim`` at the joints the
UR driver reads), and :func:`emulator_robot` builds the emulator's arm from the same rig. Any
other host keeps simulated cameras refused.

The factory places the board for group 0 (``operator.place_board(0)``, idempotent) so that the
world is complete when it returns; without ``start_joints`` the arm starts where the first wrist
camera sees that placement straight on.
"""

from __future__ import annotations

import contextlib
import difflib
import importlib
import ipaddress
from dataclasses import dataclass

from hybrid_handeye.drivers.base import Camera, Robot
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.settings import gather, raise_all

ROBOT_DRIVERS = {"sim": None, "ur": ("hybrid_handeye.drivers.ur", "URRobot")}
CAMERA_DRIVERS = {
    "sim": None,
    "oak": ("hybrid_handeye.drivers.oak", "OakCamera"),
    "opencv": ("hybrid_handeye.drivers.opencv_camera", "OpenCVCamera"),
}


@dataclass
class RigDrivers:
    """The rig's drivers, not yet connected. ``world`` and ``operator`` are set for a simulated
    rig (``SimWorld`` / ``SimOperator``), else ``None``. As a context manager it connects the
    robot and every camera and closes them again (in reverse order), even after an error."""

    robot: Robot
    cameras: dict[str, Camera]
    world: object | None = None
    operator: object | None = None

    def __post_init__(self):
        self._stack: contextlib.ExitStack | None = None

    def __enter__(self) -> RigDrivers:
        stack = contextlib.ExitStack()
        try:
            stack.enter_context(self.robot)
            for cam in self.cameras.values():
                stack.enter_context(cam)
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def __exit__(self, *exc) -> None:
        if self._stack is not None:
            self._stack.close()
            self._stack = None

    @property
    def simulated(self) -> bool:
        return self.world is not None


def _load(spec: tuple[str, str], what: str, value: str):
    module_name, cls_name = spec
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            raise DriverError(f"{what}: driver '{value}' is not available in this installation "
                              f"(module {module_name} is missing); install the full hybrid-handeye package "
                              "or pick another driver.") from None
        raise DriverError(f"{what}: driver '{value}' needs the Python package '{exc.name}', which is not "
                          f"installed; install it (pip install {exc.name}) and retry.") from None
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise DriverError(f"{what}: driver '{value}' is not available ({module_name}.{cls_name} is "
                          "missing).") from None


def _driver_name(cfg: dict, what: str, allowed: dict) -> str:
    value = cfg.get("driver", "sim")
    if not isinstance(value, str) or value not in allowed:
        raise DriverError(f"rig file: {what} has driver: {value!r}; use one of {', '.join(allowed)}.")
    return value


def _camera_drivers(raw_rig) -> tuple[dict, dict[str, str]]:
    """The rig's ``cameras`` section and each camera's driver name (checked)."""
    if not isinstance(raw_rig, dict):
        raise DriverError("rig file: expected a mapping with 'board', 'robot' and 'cameras' sections.")
    cams_cfg = raw_rig.get("cameras") or {}
    if not isinstance(cams_cfg, dict) or not cams_cfg:
        raise DriverError("rig file: 'cameras' must map camera names to their settings (at least one camera).")
    cam_drivers = {}
    for name, cfg in cams_cfg.items():
        if not isinstance(cfg, dict):
            raise DriverError(f"rig file: camera '{name}' must be a mapping with mount, driver, ...")
        cam_drivers[str(name)] = _driver_name(cfg, f"camera '{name}'", CAMERA_DRIVERS)
    return cams_cfg, cam_drivers


def camera_class(driver: str, name: str = ""):
    """The :class:`Camera` class of a camera driver name (a hardware driver's module is imported
    here, on demand); ``name`` names the camera in the error when the module is missing."""
    if driver == "sim":
        from hybrid_handeye.drivers.sim.camera import SimCamera

        return SimCamera
    return _load(CAMERA_DRIVERS[driver], f"camera '{name}'", driver)


def check_rig_drivers(raw_rig: dict, where: str = "rig file") -> None:
    """Every problem a driver would find in the rig's ``robot`` and ``cameras`` sections, named
    in one :class:`DriverError` (:func:`settings.gather`) before anything is built: each driver
    name, each camera's unknown keys (:func:`check_camera_keys`), a simulated camera's mount, true
    pose, intrinsics and ``sim`` settings, a hardware camera's settings (its class's
    ``check_config``), and the robot's settings (``robot.sim`` of a simulated or
    emulated arm, a UR's ``robot`` section). ``where`` opens the messages (the file)."""
    if not isinstance(raw_rig, dict):
        raise DriverError(f"{where}: expected a mapping with 'board', 'robot' and 'cameras' sections.")
    cams_cfg = raw_rig.get("cameras") or {}
    if not isinstance(cams_cfg, dict):
        cams_cfg = {}  # the rig parser names it
    parsers = {"robot": lambda: _check_robot(raw_rig, where)}
    parsers.update({f"camera {name}": (lambda n=str(name), c=cfg: _check_camera(n, c, where))
                    for name, cfg in cams_cfg.items()})
    gather(parsers, where, DriverError, (DriverError,))


def _check_camera(name: str, cfg, where: str) -> None:
    if not isinstance(cfg, dict):
        raise DriverError(f"{where}: camera '{name}' must be a mapping with mount, driver, ...")
    driver = _driver_name(cfg, f"camera '{name}'", CAMERA_DRIVERS)
    checks = {"keys": lambda: _check_camera_keys(name, cfg, driver)}
    if driver == "sim":
        checks["settings"] = lambda: camera_class("sim").parse_config(name, cfg)
    else:  # the section's settings only: nothing is built or opened
        checks["settings"] = lambda: camera_class(driver, name).check_config(name, cfg)
    gather(checks, where, DriverError, (DriverError,))


def _check_robot(raw_rig: dict, where: str) -> None:
    from hybrid_handeye.drivers.sim.robot_settings import SimRobotSettings

    robot_cfg = raw_rig.get("robot") or {}
    if not isinstance(robot_cfg, dict):
        raise DriverError(f"{where}: 'robot' must be a mapping such as {{driver: sim}}, got {robot_cfg!r}.")
    driver = _driver_name(robot_cfg, "robot", ROBOT_DRIVERS)
    if driver == "sim":
        SimRobotSettings.parse(robot_cfg)
        return
    from hybrid_handeye.drivers.ur_settings import URSettings

    cams = raw_rig.get("cameras") if isinstance(raw_rig.get("cameras"), dict) else {}
    sims = [str(n) for n, c in cams.items() if isinstance(c, dict) and c.get("driver", "sim") == "sim"]

    def arm():  # the emulated arm behind simulated cameras, or no simulated camera at all
        if _emulated_ur(robot_cfg, bool(sims)):
            from hybrid_handeye.drivers.sim.emulated import emulator_rig

            SimRobotSettings.parse(emulator_rig(raw_rig)["robot"])
        elif sims:
            raise DriverError(_sim_cameras_refused(sims[0], driver))

    gather({"robot": lambda: URSettings.parse(robot_cfg), "arm": arm}, where, DriverError, (DriverError,))


def _sim_cameras_refused(camera: str, robot_driver: str) -> str:
    return (f"rig file: camera '{camera}' has driver: sim (the default), but the robot has "
            f"driver: {robot_driver}; simulated cameras work with the simulated robot, or with a UR "
            "arm emulated on this machine (robot.host a loopback address such as 127.0.0.1, "
            "handeye sim-robot --rig RIG). Set "
            f"cameras.{camera}.driver to oak or opencv, or robot.driver to sim.")


def check_camera_keys(raw_rig: dict, where: str = "rig file") -> None:
    """Refuse a key that no layer reads in a ``cameras.<name>`` section: each driver's class lists
    its whole key set (``KEYS``: the common mount, driver, intrinsics and its own), and any other
    key would be a setting that silently does not happen (``exposur_us``). The
    :class:`DriverError` names ``cameras.<name>.<key>``, a close match, the driver that takes the
    key when another one does, and the keys this camera's driver takes.

    Called where a rig is parsed for a session (before anything connects or moves), by
    :func:`build_rig_drivers` and by :func:`emulator_robot`; never on the rig a recording keeps
    (an earlier version's recording stays readable), through :func:`check_rig_drivers`. Every
    unknown key of every camera is named in one error. ``where`` opens the message (the file)."""
    cams_cfg, cam_drivers = _camera_drivers(raw_rig)
    gather({str(name): (lambda n=str(name), c=cfg: _check_camera_keys(n, c, cam_drivers[n]))
            for name, cfg in cams_cfg.items()}, where, DriverError, (DriverError,))


def _check_camera_keys(name: str, cfg: dict, driver: str) -> None:
    own = camera_class(driver, name).KEYS
    unknown = sorted(str(k) for k in cfg if str(k) not in own)
    raise_all([DriverError(_unknown_camera_key(name, driver, "driver" in cfg, k, own)) for k in unknown],
              "rig file", DriverError)


def _unknown_camera_key(name: str, driver: str, stated: bool, key: str, own: tuple[str, ...]) -> str:
    where = f"cameras.{name}"
    has = f"driver: {driver}" + ("" if stated else " (the default)")
    close = difflib.get_close_matches(key, own, n=1)
    meant = f" (did you mean {close[0]}?)" if close else ""
    takes = f"A camera with driver: {driver} takes {', '.join(own)}."
    others = {}
    for other in CAMERA_DRIVERS:
        if other != driver:
            with contextlib.suppress(DriverError):  # a driver this installation lacks takes nothing
                others[other] = camera_class(other, name).KEYS
    takers = [d for d, ks in others.items() if key in ks]
    if takers:
        drivers = " and ".join(takers) + (" drivers" if len(takers) > 1 else " driver")
        return (f"{where}.{key} is a key of the {drivers}, but camera '{name}' has {has}, which does not "
                f"read it (the setting would not happen). Remove {where}.{key}{meant}, or set {where}.driver to "
                f"{' or '.join(takers)} if that is the camera's driver. {takes}")
    hint = meant
    if not close:
        near = [(d, m[0]) for d, ks in others.items() for m in [difflib.get_close_matches(key, ks, n=1)] if m]
        if near:
            hint = f" (did you mean {near[0][1]}? that is a key of the {near[0][0]} driver; this camera has {has})"
    return (f"unknown key {where}.{key}{hint}; nothing reads it, so the setting would not happen. "
            f"Fix or remove it. {takes}")


def build_rig_drivers(raw_rig: dict) -> RigDrivers:
    """The robot and camera drivers of a rig (see the module docstring). Raises DriverError for
    an unknown driver name or camera key (:func:`check_camera_keys`, before anything is built), a
    simulated camera on a real robot, or bad simulation settings."""
    check_rig_drivers(raw_rig)  # every problem of the robot and camera sections at once
    cams_cfg, cam_drivers = _camera_drivers(raw_rig)
    robot_cfg = raw_rig.get("robot") or {}
    if not isinstance(robot_cfg, dict):
        raise DriverError(f"rig file: 'robot' must be a mapping such as {{driver: sim}}, got {robot_cfg!r}.")
    robot_driver = _driver_name(robot_cfg, "robot", ROBOT_DRIVERS)
    sims = [n for n, d in cam_drivers.items() if d == "sim"]
    emulated = robot_driver == "ur" and _emulated_ur(robot_cfg, bool(sims))
    if robot_driver != "sim" and sims and not emulated:
        raise DriverError(_sim_cameras_refused(sims[0], robot_driver))

    world = operator = None
    if robot_driver == "sim" or emulated:
        from hybrid_handeye.drivers.sim.robot import SimRobot
        from hybrid_handeye.drivers.sim.robot_settings import SimRobotSettings
        from hybrid_handeye.drivers.sim.world import SimWorld

        if emulated:  # the cameras see the emulated arm through its mirror (drivers.sim.emulated)
            from hybrid_handeye.drivers.sim.emulated import ArmMirror, emulator_rig

            settings = SimRobotSettings.parse(emulator_rig(raw_rig)["robot"])
            robot = _load(ROBOT_DRIVERS["ur"], "robot", "ur")(robot_cfg)
            arm = ArmMirror(SimRobot(settings), robot)
        else:
            settings = SimRobotSettings.parse(robot_cfg)  # the one parser of robot and robot.sim
            robot = arm = SimRobot(settings)
        world = SimWorld(arm, raw_rig.get("board"), seed=settings.sim.seed)
    else:
        robot = _load(ROBOT_DRIVERS[robot_driver], "robot", robot_driver)(robot_cfg)

    cameras: dict[str, Camera] = {}
    for name, cfg in cams_cfg.items():
        name = str(name)
        driver = cam_drivers[name]
        if driver == "sim":
            cameras[name] = camera_class("sim")(name, cfg, world)
        else:
            cameras[name] = camera_class(driver, name)(name, cfg)

    for cls in dict.fromkeys(type(c) for c in cameras.values()):
        cls.share_hardware([c for c in cameras.values() if type(c) is cls])
    if world is not None:
        operator = _start_simulation(world, settings.sim)
    return RigDrivers(robot=robot, cameras=cameras, world=world, operator=operator)


def is_loopback(host) -> bool:
    """Whether ``host`` is a loopback address (where only an emulator can be)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(str(host)).is_loopback
    except ValueError:
        return False


def _emulated_ur(robot_cfg: dict, sim_cameras: bool) -> bool:
    """Whether a ``driver: ur`` robot is the emulated controller behind simulated cameras; raises
    for ``robot.sim`` (the emulated arm) on an address that is not this machine's."""
    loopback = is_loopback(robot_cfg.get("host"))
    if robot_cfg.get("sim") is not None and not loopback:
        raise DriverError(f"rig file: robot.sim describes an emulated arm, but robot.host {robot_cfg.get('host')!r} "
                          "is not a loopback address; a real controller is not simulated. Remove robot.sim, or "
                          "point robot.host at the emulator (127.0.0.1, handeye sim-robot --rig RIG).")
    return loopback and sim_cameras


def emulator_robot(raw_rig: dict, where: str = "rig file"):
    """The arm the emulated controller of ``raw_rig`` runs (``handeye sim-robot --rig``): a
    real-time :class:`SimRobot` with the rig's ``robot.sim`` settings, started exactly where a
    session's simulated cameras expect it (:mod:`drivers.sim.emulated`)."""
    from hybrid_handeye.drivers.sim.emulated import emulator_rig

    if not isinstance(raw_rig, dict):
        raise DriverError("rig file: expected a mapping with 'board', 'robot' and 'cameras' sections.")
    check_rig_drivers(raw_rig, where)  # every camera of the rig, before the simulated ones are picked out
    sim_rig = emulator_rig(raw_rig)
    if not sim_rig["cameras"]:  # no simulated camera decides a start pose: the rig's start_joints or the default
        from hybrid_handeye.drivers.sim.robot import SimRobot

        return SimRobot(sim_rig["robot"])
    return build_rig_drivers(sim_rig).robot


def _start_simulation(world, sim):
    """Place the board for group 0 and, unless start joints are given, start the arm where the
    first wrist camera sees it (``sim``: the parsed ``robot.sim`` settings)."""
    from hybrid_handeye.drivers.sim.operator import SimOperator, SimOperatorSettings

    operator = SimOperator(world, SimOperatorSettings.from_section(sim.operator, sim.seed + 1))
    operator.place_board(0)
    wrist = world.camera_names("wrist")
    if wrist and sim.start_joints is None:
        robot = world.robot
        T_tcp = world.suggest_tcp_for_board(wrist[0], near_joints=world.home_joints)
        q = robot.kin.ik(T_tcp, near=world.home_joints)
        robot.teleport(q)
        world.home_joints = q.copy()
    return operator

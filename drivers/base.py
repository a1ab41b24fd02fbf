"""The two small interfaces every driver implements: :class:`Robot` and :class:`Camera`.

Poses are 4x4 ``T_base_tcp`` matrices in metres (``p_base = T_base_tcp @ p_tcp``). Host times
are ``time.time_ns()`` (nanoseconds since the Unix epoch); controller times are whatever the
controller's clock reports, kept next to the host time.

Drivers are context managers: ``with make_robot(cfg) as robot: ...`` connects on entry and
closes on exit, even after an error.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import intrinsics
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.intrinsics import CameraIntrinsics
from hybrid_handeye.settings import keys, parse_section


@dataclass(frozen=True)
class RobotState:
    """One reading of the robot."""

    T_base_tcp: np.ndarray  # 4x4, metres
    joints: np.ndarray  # (6,) radians
    controller_time_s: float  # the controller's clock (seconds since controller start)
    host_time_ns: int  # time.time_ns() when the reading was taken
    moving: bool = False
    fault: str | None = None  # None when fine, else e.g. "protective_stop", "emergency_stop"


@dataclass(frozen=True)
class RobotInfo:
    model: str  # e.g. "UR5"
    controller_version: str  # e.g. "5.11.1"
    serial: str = ""
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # [x, y, z, rx, ry, rz]
    extra: dict = field(default_factory=dict)


def intrinsics_from_config(d, where: str) -> CameraIntrinsics:
    """A rig file's ``intrinsics`` mapping (size, K, dist) as the ground floor's
    :class:`CameraIntrinsics` (one intrinsics type for every layer); an empty ``dist`` means no
    distortion."""
    if isinstance(d, dict) and isinstance(d.get("dist"), list | tuple) and not d["dist"]:
        d = {k: v for k, v in d.items() if k != "dist"}
    return intrinsics.parse_intrinsics(d, where, DriverError)


# The keys of every ``cameras.<name>`` section, whatever its driver: the rig file's parser
# (recordings/rig.py) reads mount, driver and intrinsics, the factory the driver, the calibrate
# side all three back from a recording's rig.
COMMON_CAMERA_KEYS = ("mount", "driver", "intrinsics")


def camera_keys(settings_cls=None, *own: str) -> tuple[str, ...]:
    """A camera driver's complete key set (its class's ``KEYS``): the common keys, the keys the
    driver reads itself (``own``) and those of its settings class. The factory refuses any other
    key before it builds anything (:func:`drivers.factory.check_camera_keys`)."""
    declared = tuple(keys(settings_cls)) if settings_cls is not None else ()
    return tuple(dict.fromkeys(COMMON_CAMERA_KEYS + own + declared))


def camera_settings(cls, cfg: dict, name: str):
    """The keys of a ``cameras.<name>`` section that the driver's settings class ``cls`` declares,
    parsed with the validator kit (a null value is the default); the section's other keys (mount,
    driver, intrinsics, ...) are read elsewhere, and a key nobody reads is refused by the factory
    (:func:`drivers.factory.check_camera_keys`). Raises :class:`DriverError` naming the field."""
    own = {k: v for k, v in cfg.items() if k in keys(cls) and v is not None}
    return parse_section(cls, own, "rig file", error=DriverError, prefix=f"cameras.{name}.")


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # HxW (grey) or HxWx3 (BGR), uint8
    host_time_ns: int  # host-synced capture time
    device_time_ns: int | None = None
    exposure_us: float | None = None
    lens_position: int | None = None


class Device(abc.ABC):
    """What every driver is: connected on entry, closed on exit (even after an error)."""

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...


class Robot(Device):
    """A robot arm reporting T_base_tcp and accepting bounded Cartesian moves."""

    @abc.abstractmethod
    def info(self) -> RobotInfo: ...

    @abc.abstractmethod
    def state(self) -> RobotState:
        """The latest state; raises :class:`drivers.errors.RobotFault` when the data is stale
        or the connection is lost."""

    @abc.abstractmethod
    def move_to(self, T_base_tcp: np.ndarray, speed: float, acceleration: float) -> None:
        """Linear move of the TCP to ``T_base_tcp`` (blocking). ``speed`` m/s, ``acceleration``
        m/s^2. Raises :class:`drivers.errors.RobotFault` on a stop mid-move."""

    @abc.abstractmethod
    def stop(self) -> None: ...

    @abc.abstractmethod
    def set_freedrive(self, enabled: bool) -> None: ...

    def is_steady(self) -> bool:
        return not self.state().moving

    def wait_clock(self):
        """A clock (``now()``, ``sleep(s)``, seconds) when waits on this arm must count the driver's
        own time (a simulated arm on a virtual clock: a wait is then a number of its steps, not of
        the host's scheduling); None: the host's ``time.monotonic`` and ``time.sleep``."""
        return None

    def fault(self) -> str | None:
        return self.state().fault

    def reconnect(self) -> None:
        self.close()
        self.connect()

    def clear_fault(self) -> None:
        """Acknowledge a protective stop where the driver can (the simulated one can)."""
        raise NotImplementedError(f"{type(self).__name__} cannot clear a fault; use the teach pendant")


class Camera(Device):
    """A camera delivering timestamped frames with known intrinsics. ``KEYS`` (class attribute):
    every key its ``cameras.<name>`` section may hold (:func:`camera_keys`)."""

    KEYS: tuple[str, ...]
    name: str

    @abc.abstractmethod
    def grab(self, timeout_s: float = 2.0) -> Frame:
        """The next frame; raises :class:`drivers.errors.DriverError` on a timeout."""

    @abc.abstractmethod
    def intrinsics(self) -> CameraIntrinsics: ...

    @abc.abstractmethod
    def device_id(self) -> str: ...

    def lock_focus_and_exposure(self) -> dict:
        """Freeze focus (and exposure where configured); returns the settings it locked."""
        return {}

    @classmethod
    def check_config(cls, name: str, cfg: dict) -> None:
        """Raise :class:`DriverError` for a ``cameras.<name>`` section this driver would refuse,
        without building or opening anything: :func:`drivers.factory.check_rig_drivers` runs it
        for every camera of a rig so that all of the file's problems are named in one run. A
        driver whose constructor checks its section does it through this classmethod."""

    @classmethod
    def share_hardware(cls, cameras: list) -> None:
        """Called once with all of a rig's cameras of this class, before any connects: a driver
        whose cameras share a device (sockets of one OAK) groups them here."""

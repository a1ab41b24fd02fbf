"""A simulated camera: renders the world's board through its true pose, intrinsics and lens.

Settings (the rig file's ``cameras.<name>`` section; simulation knobs under ``sim``):

    cameras:
      wrist:
        mount: wrist            # wrist: pose = T_base_tcp(now) @ true_pose; fixed: pose = true_pose
        driver: sim
        true_pose: 4x4          # T_tcp_<name> (wrist) or T_base_<name> (fixed), metres
        intrinsics: {size: [w, h], K: 3x3, dist: [...]}
        sim:
          blur_sigma_px: 0.8    # Gaussian optical blur
          noise_sigma: 2.0      # sensor noise, grey levels
          vignetting: 0.25      # light fall-off towards the corners (0 = none)
          light_gradient: 0.15  # linear light gradient across the image
          background_grey: 105
          exposure_s: 0.008     # simulated seconds; motion blur when the robot moves meanwhile
          motion_blur: true
          motion_blur_samples: 5
          color: false          # true: 3-channel BGR frames
          seed: 0
        device_id: sim-<name>   # what the recording names the device (default sim-<name>)

These keys (``SimCamera.KEYS``) are the whole section: any other is refused before anything
connects (:func:`drivers.factory.check_camera_keys`).

The board is lit by the world's overhead light (``SimWorld.board_illumination``: brighter when
it faces the light). ``grab()`` renders the exposure ending at the simulated instant of the call
(``Frame.device_time_ns`` is that simulated time in ns; ``host_time_ns`` is ``time.time_ns()``
at the same instant).
``inject_failure()`` makes ``grab()`` raise :class:`DriverError` until ``connect()``.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from hybrid_handeye import intrinsics
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.base import Camera, Frame, camera_keys
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.settings import gather, parse_section, setting

if TYPE_CHECKING:
    from hybrid_handeye.drivers.sim.world import SimWorld

MOUNTS = ("wrist", "fixed")
NON_NEGATIVE = dict(lo=0)


@dataclass(frozen=True)
class SimCameraSettings:
    """The ``cameras.<name>.sim`` section (see the module docstring)."""

    blur_sigma_px: float = setting(0.8, **NON_NEGATIVE)
    noise_sigma: float = setting(2.0, **NON_NEGATIVE)
    vignetting: float = setting(0.25, **NON_NEGATIVE)
    light_gradient: float = setting(0.15, **NON_NEGATIVE)
    background_grey: float = setting(105.0, **NON_NEGATIVE)
    exposure_s: float = setting(0.008, **NON_NEGATIVE)
    motion_blur: bool = True
    motion_blur_samples: int = setting(5, lo=0)  # at least 2 are rendered
    color: bool = False
    seed: int | None = setting(None, lo=0)  # None: from the camera's name


def parse_intrinsics(d, where: str) -> intrinsics.CameraIntrinsics:
    """The camera's ``intrinsics`` mapping, by the ground floor's parser (a DriverError when wrong)."""
    if d is None:
        raise DriverError(f"{where}: simulated cameras need 'intrinsics' with size, K and dist.")
    return intrinsics.parse_intrinsics(d, where, DriverError)


def parse_pose(p, where: str) -> np.ndarray:
    try:
        return tf.parse_rigid(p)
    except ValueError as exc:
        raise DriverError(f"{where}: true_pose {exc} (a 4x4 rigid transform in metres).") from None


class SimCamera(Camera):
    """A camera of the simulated rig; attach it to a :class:`SimWorld` (done by the constructor)."""

    KEYS = camera_keys(None, "true_pose", "device_id", "sim")

    def __init__(self, name: str, cfg: dict, world: SimWorld):
        cfg = dict(cfg or {})
        self.name = str(name)
        self.mount, self.true_pose, self._intrinsics, self.sim = self.parse_config(self.name, cfg)
        self.seed = zlib.crc32(self.name.encode()) % 10000 if self.sim.seed is None else self.sim.seed
        self.exposure_s = self.sim.exposure_s
        self._device_id = str(cfg.get("device_id", f"sim-{self.name}"))
        self.world = world
        self._renderer = None
        self._connected = False
        self._failed = False
        world.attach(self)

    @staticmethod
    def parse_config(name: str, cfg: dict) -> tuple[str, np.ndarray, intrinsics.CameraIntrinsics, SimCameraSettings]:
        """The ``cameras.<name>`` section's mount, true pose, intrinsics and ``sim`` settings;
        raises one :class:`DriverError` naming every problem of them (checked before a rig's
        drivers are built, :func:`drivers.factory.check_rig_drivers`)."""
        where = f"camera '{name}'"

        def mount():
            if cfg.get("mount") not in MOUNTS:
                raise DriverError(f"{where}: mount is {cfg.get('mount')!r}; use 'wrist' or 'fixed'.")
            return cfg["mount"]

        def true_pose():
            if cfg.get("true_pose") is None:
                raise DriverError(f"{where}: simulated cameras need 'true_pose' (T_tcp_{name} for a wrist camera, "
                                  f"T_base_{name} for a fixed one).")
            return parse_pose(cfg["true_pose"], where)

        parsed = gather({"mount": mount, "true_pose": true_pose,
                         "intrinsics": lambda: parse_intrinsics(cfg.get("intrinsics"), where),
                         "sim": lambda: parse_section(SimCameraSettings, cfg.get("sim"), "rig file", error=DriverError,
                                                      prefix=f"cameras.{name}.sim.")},
                        "rig file", DriverError, (DriverError,))
        return parsed["mount"], parsed["true_pose"], parsed["intrinsics"], parsed["sim"]

    # ------------------------------------------------------------------ interface
    def connect(self) -> None:
        self.renderer()  # builds the ray grid once
        self._connected = True
        self._failed = False

    def close(self) -> None:
        self._connected = False

    def intrinsics(self) -> intrinsics.CameraIntrinsics:
        return self._intrinsics

    def device_id(self) -> str:
        return self._device_id

    def lock_focus_and_exposure(self) -> dict:
        return {"focus": "fixed (simulated lens)", "exposure_us": self.exposure_s * 1e6}

    def inject_failure(self) -> None:
        """The camera stops delivering frames (unplugged) until connect() is called again."""
        self._failed = True

    def renderer(self):
        if self._renderer is None:
            from hybrid_handeye.drivers.sim.render import BoardRenderer

            i = self._intrinsics
            s = self.sim
            self._renderer = BoardRenderer(i.width, i.height, i.K, i.dist, self.world.texture(),
                                           blur_sigma_px=s.blur_sigma_px, noise_sigma=s.noise_sigma,
                                           vignetting=s.vignetting, light_gradient=s.light_gradient,
                                           background_grey=s.background_grey, seed=self.seed)
        return self._renderer

    def grab(self, timeout_s: float = 2.0) -> Frame:
        if not self._connected:
            raise DriverError(f"camera '{self.name}' ({self._device_id}) is not connected; call connect() first.")
        if self._failed:
            raise DriverError(f"camera '{self.name}' ({self._device_id}) delivered no frame within {timeout_s} s "
                              "(simulated failure); check the cable and reconnect.")
        host_ns = time.time_ns()
        t = self.world.clock.now()
        r = self.renderer()
        light = self.world.board_illumination()
        if self.sim.motion_blur and self.mount == "wrist" and self.world.robot.is_moving():
            times = t - self.exposure_s * np.linspace(1.0, 0.0, max(2, self.sim.motion_blur_samples))
            img = r.render_motion([self.world.T_camera_board(self.name, ti) for ti in times], light)
        else:
            img = r.render(self.world.T_camera_board(self.name, t), light)
        if self.sim.color:
            import cv2

            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return Frame(image=img, host_time_ns=host_ns, device_time_ns=int(round(t * 1e9)),
                     exposure_us=self.exposure_s * 1e6)

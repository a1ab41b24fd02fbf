"""A generic camera through OpenCV's ``cv2.VideoCapture`` (UVC webcams, V4L2/DirectShow/MSMF
devices, GStreamer/FFmpeg URLs, or a video file): :class:`OpenCVCamera`.

Such cameras carry no calibration, so the intrinsics come from the rig file and are required.
Autofocus and auto exposure are switched off where the backend supports it (OpenCV returns
False for a property the backend ignores; :meth:`OpenCVCamera.lock_focus_and_exposure`
reports what took effect).

Rig file keys (``cameras.<name>`` section)::

    cameras:
      fixed:
        mount: fixed
        driver: opencv
        device: 0                 # camera index, or a path/URL (/dev/video2, rtsp://..., a.mp4)
        backend: any              # any | v4l2 | dshow | msmf | avfoundation | gstreamer | ffmpeg
        resolution: [1920, 1080]  # default: intrinsics.size
        fps: 30                   # optional
        fourcc: MJPG              # optional pixel format (4 characters)
        autofocus: false          # default false; true leaves the camera's autofocus on
        focus: 0                  # manual focus value in the backend's units (optional)
        auto_exposure: false      # default false (manual exposure where supported)
        exposure: -6              # manual exposure in the backend's units (optional)
        timeout_s: 2.0            # default grab timeout
        intrinsics:               # required (contract format)
          size: [1920, 1080]
          K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
          dist: [k1, k2, p1, p2, k3]

These keys (``OpenCVCamera.KEYS``) are the whole section: any other is refused before anything
connects (:func:`drivers.factory.check_camera_keys`).

A live camera is read continuously by a background thread so :meth:`OpenCVCamera.grab`
returns a frame read after the call (the driver's own buffers would otherwise hand back
frames from before the robot stopped) and can time out even when ``read()`` hangs. A video
file is read frame by frame, in order. Frame times are ``time.time_ns()`` when ``read()``
returned (OpenCV exposes no portable capture timestamp).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from hybrid_handeye.drivers.base import Camera, Frame, camera_keys, camera_settings, intrinsics_from_config
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.intrinsics import CameraIntrinsics
from hybrid_handeye.settings import setting

BACKENDS = {
    "any": "CAP_ANY",
    "v4l2": "CAP_V4L2",
    "dshow": "CAP_DSHOW",
    "msmf": "CAP_MSMF",
    "avfoundation": "CAP_AVFOUNDATION",
    "gstreamer": "CAP_GSTREAMER",
    "ffmpeg": "CAP_FFMPEG",
}
# CAP_PROP_AUTO_EXPOSURE values meaning "manual" / "auto", per backend.
_AUTO_EXPOSURE_VALUES = {"V4L2": (1.0, 3.0), "DSHOW": (0.25, 0.75), "MSMF": (0.25, 0.75)}
MAX_READ_FAILURES = 25


def _device(value) -> int | str:
    """A camera index (a number, or digits in a string) or a path/URL."""
    if isinstance(value, bool) or not isinstance(value, int | str) or value == "":
        raise ValueError(f"{value!r} is not a camera: give an index such as 0 or a path/URL such as /dev/video2")
    if isinstance(value, str) and value.strip().lstrip("-").isdigit():
        return int(value)
    return value


def _backend(value: str) -> str:
    if value.lower() not in BACKENDS:
        raise ValueError(f"{value!r} is not one of {', '.join(BACKENDS)}")
    return value.lower()


def _fourcc(value: str) -> str:
    if len(value) != 4:
        raise ValueError(f"must be 4 characters such as MJPG, got {value!r}")
    return value


@dataclass(frozen=True)
class OpenCVSettings:
    """The OpenCV driver's typed settings in its ``cameras.<name>`` section (see the module docstring)."""

    device: Any = setting(0, convert=_device)
    backend: str = setting("any", convert=_backend)
    resolution: tuple[int, int] | None = setting(None, lo=1)  # None: intrinsics.size
    fps: float | None = setting(None, lo=0, lo_open=True)
    fourcc: str | None = setting(None, convert=_fourcc)
    autofocus: bool = False
    focus: float | None = None
    auto_exposure: bool = False
    exposure: float | None = None
    timeout_s: float = setting(2.0, lo=0, lo_open=True)


def _intrinsics(cfg: dict, where: str) -> CameraIntrinsics:
    d = cfg.get("intrinsics")
    if not d:
        raise DriverError(f"{where}.intrinsics is missing: an OpenCV camera carries no factory "
                          "calibration, so the rig file must give size, K and dist for it "
                          "(calibrate the camera with a ChArUco board first, e.g. OpenCV's "
                          "calibrateCameraCharuco, and paste the result).")
    return intrinsics_from_config(d, f"rig file: {where}")


class OpenCVCamera(Camera):
    """A ``cv2.VideoCapture`` camera (see the module docstring for ``cfg`` keys)."""

    KEYS = camera_keys(OpenCVSettings)

    def __init__(self, name: str, cfg: dict):
        self.name = name
        cfg = dict(cfg or {})
        self.where = f"cameras.{name}"
        self._intr, st, self.resolution = self._parse(name, cfg)
        self.config = st
        self.device = device = st.device
        self.backend, self.fourcc = st.backend, st.fourcc
        self.fps, self.autofocus, self.focus = st.fps, st.autofocus, st.focus
        self.auto_exposure, self.exposure, self.timeout_s = st.auto_exposure, st.exposure, st.timeout_s
        self.is_file = isinstance(device, str) and os.path.isfile(device)
        self._cap = None
        self._cv2 = None
        self._lock = threading.Condition()
        self._latest: tuple[np.ndarray, int, int] | None = None  # image, host ns, sequence
        self._seq = 0
        self._error: str | None = None
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._settings: dict = {}

    @classmethod
    def check_config(cls, name: str, cfg: dict) -> None:
        cls._parse(name, dict(cfg or {}))

    @staticmethod
    def _parse(name: str, cfg: dict) -> tuple[CameraIntrinsics, OpenCVSettings, tuple[int, int]]:
        """The section's intrinsics, settings and resolution (the intrinsics' size unless given)."""
        where = f"cameras.{name}"
        intr = _intrinsics(cfg, where)
        st = camera_settings(OpenCVSettings, cfg, name)
        resolution = st.resolution or (intr.width, intr.height)
        if resolution != (intr.width, intr.height):
            raise DriverError(f"{where}.resolution {list(resolution)} differs from "
                              f"{where}.intrinsics.size {[intr.width, intr.height]}; "
                              "intrinsics hold only at the resolution they were calibrated at.")
        return intr, st, resolution

    # -- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> None:
        if self._cap is not None:
            return
        import cv2

        self._cv2 = cv2
        if isinstance(self.device, str) and not self.is_file and "://" not in self.device \
                and not self.device.startswith("/dev/") and os.sep in self.device:
            raise DriverError(f"{self.where}.device {self.device!r}: no such file.")
        api = getattr(cv2, BACKENDS[self.backend])
        cap = cv2.VideoCapture(self.device, api)
        if not cap.isOpened():
            cap.release()
            raise DriverError(f"could not open camera {self.device!r} ({self.where}.device, backend "
                              f"{self.backend}). Check that it is plugged in, that no other program "
                              "uses it, the device permissions (e.g. the 'video' group for "
                              "/dev/video*), and the index ('v4l2-ctl --list-devices' on Linux).")
        self._cap = cap
        try:
            self._configure(cv2, cap)
        except BaseException:
            self.close()
            raise
        if not self.is_file:
            self._stop.clear()
            self._reader = threading.Thread(target=self._read_loop, name=f"opencv-{self.name}", daemon=True)
            self._reader.start()

    def _configure(self, cv2, cap) -> None:
        s = {}
        if not self.is_file:
            if self.fourcc:
                s["fourcc"] = cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*str(self.fourcc)))
            s["width"] = cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.resolution[0])
            s["height"] = cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.resolution[1])
            if self.fps:
                s["fps"] = cap.set(cv2.CAP_PROP_FPS, float(self.fps))
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._settings = s
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if (w, h) != (0, 0) and (w, h) != self.resolution:
            raise DriverError(f"camera {self.device!r} ({self.where}) delivers {w}x{h}, not the "
                              f"{self.resolution[0]}x{self.resolution[1]} of its intrinsics. Pick "
                              "a resolution the camera supports (and calibrate at it), or set fourcc "
                              "MJPG for high resolutions over USB 2.")
        if not self.is_file:
            self.lock_focus_and_exposure()

    def close(self) -> None:
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
        if self._reader is None or not self._reader.is_alive():
            if self._cap is not None:
                self._cap.release()
        # else: read() is hung inside the backend; releasing under it would crash, leave it.
        self._reader = None
        self._cap = None
        with self._lock:
            self._latest = None

    # -- settings ----------------------------------------------------------------------------
    def lock_focus_and_exposure(self) -> dict:
        """Autofocus off (and manual focus), auto exposure off (and manual exposure) as
        configured; returns, per property, whether the backend accepted it."""
        if self._cap is None:
            raise DriverError(f"camera {self.name} is not connected; call connect() first.")
        cv2, cap = self._cv2, self._cap
        out = {}
        if self.is_file:
            return out
        if not self.autofocus:
            out["autofocus_off"] = bool(cap.set(cv2.CAP_PROP_AUTOFOCUS, 0))
        if self.focus is not None:
            out["focus"] = bool(cap.set(cv2.CAP_PROP_FOCUS, float(self.focus)))
        if not self.auto_exposure:
            backend = cap.getBackendName() if hasattr(cap, "getBackendName") else ""
            manual, _ = _AUTO_EXPOSURE_VALUES.get(str(backend).upper(), (0.25, 0.75))
            out["auto_exposure_off"] = bool(cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, manual))
        if self.exposure is not None:
            out["exposure"] = bool(cap.set(cv2.CAP_PROP_EXPOSURE, float(self.exposure)))
        return out

    # -- frames ------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        failures = 0
        cap = self._cap
        while not self._stop.is_set():
            ok, img = cap.read()
            t = time.time_ns()
            if not ok or img is None:
                failures += 1
                if failures >= MAX_READ_FAILURES:
                    with self._lock:
                        self._error = f"read() failed {failures} times in a row"
                        self._lock.notify_all()
                    return
                time.sleep(0.01)
                continue
            failures = 0
            with self._lock:
                self._seq += 1
                self._latest = (img, t, self._seq)
                self._lock.notify_all()

    def grab(self, timeout_s: float | None = None) -> Frame:
        """The next frame read after this call (live) or the next frame of the file."""
        if self._cap is None:
            raise DriverError(f"camera {self.name} is not connected; call connect() first.")
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        if self.is_file:
            return self._grab_file()
        t_call = time.time_ns()
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                if self._latest is not None and self._latest[1] > t_call:
                    img, t, _ = self._latest
                    return self._frame(img, t)
                if self._error is not None:
                    raise DriverError(f"camera {self.device!r} ({self.where}) stopped delivering frames "
                                      f"({self._error}); check its cable and that no other program "
                                      "took it over.")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DriverError(f"no frame from camera {self.device!r} ({self.where}) within "
                                      f"{timeout_s:g} s. Check the cable and USB bandwidth (lower the "
                                      "resolution or fps, or set fourcc MJPG).")
                self._lock.wait(left)

    def _grab_file(self) -> Frame:
        ok, img = self._cap.read()
        if not ok or img is None:
            raise DriverError(f"video file {self.device} ({self.where}) has no more frames.")
        pos_ms = self._cap.get(self._cv2.CAP_PROP_POS_MSEC)
        return self._frame(img, time.time_ns(), device_time_ns=int(pos_ms * 1e6))

    def _frame(self, img: np.ndarray, t_ns: int, device_time_ns: int | None = None) -> Frame:
        if img.shape[1] != self.resolution[0] or img.shape[0] != self.resolution[1]:
            raise DriverError(f"camera {self.device!r} ({self.where}) delivered a {img.shape[1]}x"
                              f"{img.shape[0]} frame; its intrinsics are for {self.resolution[0]}x"
                              f"{self.resolution[1]}.")
        return Frame(image=np.ascontiguousarray(img), host_time_ns=int(t_ns), device_time_ns=device_time_ns)

    def intrinsics(self) -> CameraIntrinsics:
        return self._intr

    def device_id(self) -> str:
        return str(self.device)

"""Luxonis OAK cameras on depthai v3: :class:`OakCamera`, plus device listing for
``handeye devices``.

One colour (or mono) camera of an OAK device, chosen by device id and board socket. The
factory calibration is read from the device at the chosen resolution (``getCameraIntrinsics``
scales and centre-crops to it, like the camera node's ``CROP`` resize mode) with its 14
distortion coefficients (OpenCV's rational + thin-prism + tilt order). The calibration holds
at the lens position it was made at, so autofocus is switched off and the lens is held at the
calibration's lens position (or ``lens_position``) from the first frame on.

Rig file keys (``cameras.<name>`` section)::

    cameras:
      wrist:
        mount: wrist
        driver: oak
        device_id: 14442C10D13EABCE00  # DeviceId (mxid), or a USB port name ("1.3", quoted) or IP;
                                       # optional when exactly one device is attached
                                       # (mxid: the same, under depthai's older name)
        socket: CAM_A                  # CAM_A..CAM_H, or rgb / color / center (CAM_A),
                                       # left (CAM_B), right (CAM_C)
        resolution: [1920, 1080]       # width, height of the delivered frames
        fps: 10
        lens_position: 130             # 0..255; default: the factory calibration's
        exposure_us: 8000              # manual exposure (with iso); omit for auto exposure
        iso: 400
        auto_exposure_lock: true       # lock_focus_and_exposure() freezes auto exposure
        white_balance_k: 5000          # manual white balance (colour sensors); optional
        timeout_s: 2.0                 # default grab timeout
        queue_size: 4
        intrinsics: {...}              # optional: overrides the factory calibration
                                       # (contract format: size, K, dist)

These keys (``OakCamera.KEYS``) are the whole section: any other is refused before anything
connects (:func:`drivers.factory.check_camera_keys`).

Failing fast: depthai searches ~10 s before ``Device()``/``Pipeline()`` give up when no device
is there, so :meth:`OakCamera.connect` first lists the devices
(``Device.getAllAvailableDevices()``, ~0.5 s) and raises :class:`drivers.errors.DriverError`
naming what it found; only a listed device is opened, and the pipeline is bound to it.

Timestamps: ``ImgFrame.getTimestamp()`` is host-synced on depthai's steady clock
(``dai.Clock``); frames carry it converted to ``time.time_ns()`` (Unix epoch) at mid-exposure,
and the device clock (``device_time_ns``) at mid-exposure too. A closed frame queue (depthai
raises ``MessageQueue.QueueException``) is a named :class:`DriverError`; a calibration without
a lens position (depthai answers 0) needs ``lens_position`` in the rig file.

Frames' own intrinsics: ``getCameraIntrinsics`` scales the EEPROM calibration and ignores the
sensor mode the Camera node picks (a cropped read-out window: an OAK-D's 4056 x 3040 IMX378 asked
for 1920 x 1080 reads a binned 3840 x 2160 window, fx 1540 where the scaled calibration says
1458), while each v3 frame carries its real geometry (``ImgFrame.getTransformation()``:
``getIntrinsicMatrix()``, ``getSize()``). So ``connect()`` reads the first frame's
transformation: where it differs from the scaled calibration by more than
:data:`INTRINSICS_TOLERANCE_PX`, its camera matrix (with the factory distortion, which a crop and
a scale leave unchanged) is what the driver reports (``intrinsics_source`` says which). The
intrinsics then hold for the session: a later frame whose transformation differs is a
:class:`FrameIntrinsicsMismatch`. Rig-file intrinsics (the user's own calibration) and frames
without a valid transformation are taken as they are.

Several cameras of one device (two sockets) share its one connection and pipeline
(:mod:`drivers.oak_device`; the factory groups them by ``device_id``).
"""

from __future__ import annotations

import datetime
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from hybrid_handeye.drivers.base import Camera, Frame, camera_keys, camera_settings, intrinsics_from_config
from hybrid_handeye.drivers.errors import DriverError, FrameIntrinsicsMismatch
from hybrid_handeye.drivers.oak_device import (  # noqa: F401 - the device listing, used through oak too
    OakDevice,
    device_record,
    enum_name,
    find_device,
    import_depthai,
    list_devices,
    share_devices,
)
from hybrid_handeye.intrinsics import CameraIntrinsics
from hybrid_handeye.settings import setting

SOCKET_ALIASES = {
    "rgb": "CAM_A",
    "color": "CAM_A",
    "colour": "CAM_A",
    "center": "CAM_A",
    "centre": "CAM_A",
    "left": "CAM_B",
    "right": "CAM_C",
}
SOCKET_NAMES = tuple(f"CAM_{c}" for c in "ABCDEFGH")
DEFAULT_RESOLUTION = (1920, 1080)
# fx, fy, cx, cy of the reported intrinsics against the frame's own, in pixels: 0.5 px of focal
# length moves a point at the edge of a 1920 px wide view (f ~1400 px) by 0.34 px; a cropping
# sensor mode is off by tens of pixels, float32 rounding by about 1e-4 px
INTRINSICS_TOLERANCE_PX = 0.5
# the first frame after the pipeline starts (its own transformation settles the intrinsics): a
# device's first frames come within about a second; auto exposure may take a few more
FIRST_FRAME_TIMEOUT_S = 5.0


def socket_name(value) -> str:
    """Normalise a socket setting to ``CAM_X``; unknown names raise :class:`DriverError`."""
    text = str(value).strip()
    key = text.lower()
    if key in SOCKET_ALIASES:
        return SOCKET_ALIASES[key]
    if text.upper() in SOCKET_NAMES:
        return text.upper()
    valid = ", ".join(SOCKET_NAMES + tuple(SOCKET_ALIASES))
    raise DriverError(f"unknown OAK camera socket {value!r}; use one of: {valid}.")


def frame_intrinsics_problem(transformation, intr: CameraIntrinsics, tol_px: float = INTRINSICS_TOLERANCE_PX) -> str:
    """How a frame's own ``ImgTransformation`` contradicts ``intr`` ("" when it agrees within
    ``tol_px`` or carries nothing valid)."""
    if transformation is None or not transformation.isValid():
        return ""
    w, h = (int(v) for v in transformation.getSize())
    K = np.asarray(transformation.getIntrinsicMatrix(), dtype=float)
    mine = np.asarray(intr.K, dtype=float)
    if (w, h) != (intr.width, intr.height):
        return f"the frames are {w}x{h}, the intrinsics {intr.width}x{intr.height}"
    off = float(np.abs(K[[0, 1, 0, 1], [0, 1, 2, 2]] - mine[[0, 1, 0, 1], [0, 1, 2, 2]]).max())
    if off <= tol_px:
        return ""
    src = "x".join(str(int(v)) for v in transformation.getSourceSize())
    fmt = "fx {0[0][0]:.2f}, fy {0[1][1]:.2f}, cx {0[0][2]:.2f}, cy {0[1][2]:.2f}".format
    return (f"the frames' own intrinsics ({fmt(K)}; {w}x{h} derived from {src}) differ from the "
            f"factory calibration scaled to {w}x{h} ({fmt(mine)}) by up to {off:.2f} px (tolerance "
            f"{tol_px:g} px)")


def frame_intrinsics(transformation, factory: CameraIntrinsics) -> CameraIntrinsics:
    """The camera matrix a frame's own ``ImgTransformation`` carries, with the factory calibration's
    distortion (distortion acts on normalised coordinates, which a crop and a scale of the sensor
    window leave unchanged)."""
    w, h = (int(v) for v in transformation.getSize())
    if (w, h) != (factory.width, factory.height):
        raise DriverError(f"the OAK camera delivers {w}x{h} frames, not the configured "
                          f"{factory.width}x{factory.height}.")
    K = np.asarray(transformation.getIntrinsicMatrix(), dtype=float)
    return CameraIntrinsics(size=(w, h), K=K, dist=np.asarray(factory.dist, dtype=float))


def factory_intrinsics(calib, socket, size: tuple[int, int], dai=None) -> CameraIntrinsics:
    """Factory calibration of ``socket`` scaled/cropped to ``size`` (width, height)."""
    w, h = int(size[0]), int(size[1])
    has = getattr(calib, "hasCameraCalibration", None)
    if has is not None and not has(socket):
        raise DriverError(f"the OAK device has no factory calibration for {socket.name}; give "
                          "the camera's intrinsics in the rig file.")
    if hasattr(calib, "getDistortionModel"):
        model = calib.getDistortionModel(socket)
        if enum_name(model) != "Perspective":
            raise DriverError(f"the OAK camera on {socket.name} is calibrated with the "
                              f"{enum_name(model)} model; only the perspective (OpenCV rational) "
                              "model is supported. Give pinhole intrinsics in the rig file.")
    try:
        K = np.asarray(calib.getCameraIntrinsics(socket, w, h), dtype=float)
        dist = np.asarray(calib.getDistortionCoefficients(socket), dtype=float).ravel()
    except RuntimeError as exc:
        raise DriverError(f"could not read the factory calibration of {socket.name} ({exc}); "
                          "give intrinsics in the rig file.") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DriverError(f"the OAK device's calibration for {socket.name} is not a valid camera "
                          f"matrix ({K.tolist()}); give intrinsics in the rig file.")
    if dist.size not in (4, 5, 8, 12, 14):
        raise DriverError(f"the OAK device's calibration for {socket.name} has {dist.size} "
                          "distortion coefficients; expected 14.")
    return CameraIntrinsics(size=(w, h), K=K, dist=dist)


def _device_id(value) -> str | None:
    """A device id as text: YAML reads an all-digit mxid as a number, a USB port name such as 1.3 as
    a float (whose digits may be lost: 1.10 reads as 1.1), which must be quoted."""
    if value is None or value == "":
        return None
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise ValueError(f"{value!r} is not a device id; write it in quotes (a USB port name such as "
                         "'1.3' or an IP address), as 'handeye devices' prints it")
    return str(value)


def _socket(value) -> str:
    try:
        return socket_name(value)
    except DriverError as exc:
        raise ValueError(str(exc).rstrip(".")) from None


@dataclass(frozen=True)
class OakSettings:
    """The OAK driver's settings in its ``cameras.<name>`` section (see the module docstring)."""

    device_id: Any = setting(None, convert=_device_id)
    mxid: Any = setting(None, convert=_device_id)  # depthai's older name for device_id
    socket: str = setting("CAM_A", convert=_socket)
    resolution: tuple[int, int] = setting(DEFAULT_RESOLUTION, lo=1)
    fps: float = setting(10.0, lo=0, hi=120, lo_open=True)
    lens_position: int | None = setting(None, lo=0, hi=255)  # None: the factory calibration's
    exposure_us: int | None = setting(None, lo=1, hi=1_000_000)  # None: auto exposure
    iso: int = setting(400, lo=100, hi=1600)
    auto_exposure_lock: bool = True
    white_balance_k: int | None = setting(None, lo=1000, hi=12000)
    timeout_s: float = setting(2.0, lo=0, lo_open=True)
    queue_size: int = setting(4, lo=1)


class OakCamera(Camera):
    """One camera socket of an OAK device (see the module docstring for ``cfg`` keys). Cameras on
    sockets of one device share it (:mod:`drivers.oak_device`)."""

    KEYS = camera_keys(OakSettings)

    def __init__(self, name: str, cfg: dict):
        self.name = name
        cfg = dict(cfg or {})
        self.where = f"cameras.{name}"
        s, self.override = self._parse(name, cfg)
        self.config = s
        self.requested_id = s.device_id if s.device_id is not None else s.mxid
        self.socket_name, self.resolution = s.socket, s.resolution
        self.fps, self.lens_position_cfg, self.exposure_us, self.iso = s.fps, s.lens_position, s.exposure_us, s.iso
        self.auto_exposure_lock, self.white_balance_k = s.auto_exposure_lock, s.white_balance_k
        self.timeout_s, self.queue_size = s.timeout_s, s.queue_size
        self.device = OakDevice(self.requested_id)  # its own, unless the factory groups it with others
        self.device.add(self)
        self._queue = None
        self._control = None
        self._intrinsics: CameraIntrinsics | None = None
        self.intrinsics_source = ""  # where the reported intrinsics come from (set on connect)
        self.lens_position: int | None = None
        self.has_autofocus = False

    @classmethod
    def check_config(cls, name: str, cfg: dict) -> None:
        cls._parse(name, dict(cfg or {}))

    @staticmethod
    def _parse(name: str, cfg: dict) -> tuple[OakSettings, CameraIntrinsics | None]:
        """The section's settings and its intrinsics override (None: the device's own)."""
        where = f"cameras.{name}"
        s = camera_settings(OakSettings, cfg, name)
        if s.device_id is not None and s.mxid is not None and s.device_id != s.mxid:
            raise DriverError(f"rig file: {where}.device_id {s.device_id!r} and {where}.mxid {s.mxid!r} name two "
                              "devices; keep device_id only.")
        override = intrinsics_from_config(cfg["intrinsics"], f"rig file: {where}") if cfg.get("intrinsics") \
            else None
        if override is not None and (override.width, override.height) != s.resolution:
            raise DriverError(f"{where}.intrinsics.size {[override.width, override.height]} "
                              f"differs from {where}.resolution {list(s.resolution)}.")
        return s, override

    @classmethod
    def share_hardware(cls, cameras) -> None:
        share_devices(cameras)

    @property
    def _dai(self):
        return self.device.dai

    @property
    def _pipeline(self):
        return self.device.pipeline

    @property
    def _info(self):
        return self.device.info

    # -- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> None:
        if self.device.has(self):
            return
        self.device.attach(self)
        try:
            self._settle_intrinsics()
        except BaseException:
            self.close()
            raise

    def prepare_output(self, dai, device, calib, pipeline, rec: dict) -> None:
        """This camera's output in its device's ``pipeline`` (called by :class:`OakDevice` before
        it starts the pipeline)."""
        socket = getattr(dai.CameraBoardSocket, self.socket_name)
        connected = [s.name for s in device.getConnectedCameras()]
        if self.socket_name not in connected:
            raise DriverError(f"OAK device {rec['id']} has no camera on {self.socket_name} "
                              f"({self.where}.socket); its cameras are on: {', '.join(connected) or 'none'}.")
        features = {f.socket.name: f for f in device.getConnectedCameraFeatures()}
        self.has_autofocus = bool(getattr(features.get(self.socket_name), "hasAutofocus", False))
        if self.override is not None:
            self._intrinsics, self.intrinsics_source = self.override, "the rig file"
        else:
            self._intrinsics = factory_intrinsics(calib, socket, self.resolution, dai)
            self.intrinsics_source = "the factory calibration"
        self.lens_position = self._lens_position(calib, socket) if self.has_autofocus else None
        cam = pipeline.create(dai.node.Camera).build(socket)
        # No on-device undistortion: frames must match the factory distortion model.
        out = cam.requestOutput(self.resolution, dai.ImgFrame.Type.BGR888i, dai.ImgResizeMode.CROP, self.fps,
                                enableUndistortion=False)
        self._apply_controls(cam.initialControl, lock=False)
        self._queue = out.createOutputQueue(maxSize=self.queue_size, blocking=False)
        self._control = cam.inputControl.createInputQueue()

    def _lens_position(self, calib, socket) -> int:
        if self.lens_position_cfg is not None:
            return int(self.lens_position_cfg)
        try:
            lens = int(calib.getLensPosition(socket))
        except RuntimeError:
            lens = 0
        if lens <= 0:  # depthai answers 0 when the calibration holds no lens position
            raise DriverError(
                f"{self.where}.lens_position is needed: {self.socket_name} has autofocus but "
                "no factory lens position, and intrinsics hold only at the lens position "
                "they were calibrated at. Set lens_position (0..255) in the rig file."
            )
        return lens

    def forget_output(self) -> None:
        """The device closed: this camera's queues are gone."""
        self._queue = self._control = None

    def _settle_intrinsics(self) -> None:
        """Factory intrinsics follow the sensor window the frames come from: the first frame's own
        transformation is read once, and where it contradicts the scaled calibration (a cropping
        sensor mode) its camera matrix is the one reported for the whole session."""
        if self.override is not None:
            return
        msg = self._next_message(max(self.timeout_s, FIRST_FRAME_TIMEOUT_S), None)
        transformation = msg.getTransformation() if hasattr(msg, "getTransformation") else None
        if frame_intrinsics_problem(transformation, self._intrinsics):
            self._intrinsics = frame_intrinsics(transformation, self._intrinsics)
            src = "x".join(str(int(v)) for v in transformation.getSourceSize())
            self.intrinsics_source = (f"the factory calibration through the frames' own sensor window (a cropping "
                                      f"sensor mode of the {src} sensor)")

    def _apply_controls(self, ctrl, lock: bool) -> dict:
        """Focus (and exposure/white balance as configured) on a ``CameraControl``."""
        locked = {}
        if self.lens_position is not None:
            ctrl.setAutoFocusMode(self._dai.CameraControl.AutoFocusMode.OFF)
            ctrl.setManualFocus(int(self.lens_position))
            locked["lens_position"] = int(self.lens_position)
        if self.exposure_us is not None:
            ctrl.setManualExposure(int(self.exposure_us), int(self.iso))
            locked.update(exposure_us=int(self.exposure_us), iso=int(self.iso))
        elif lock and self.auto_exposure_lock:
            ctrl.setAutoExposureLock(True)
            locked["auto_exposure_lock"] = True
        if self.white_balance_k is not None:
            ctrl.setManualWhiteBalance(int(self.white_balance_k))
            locked["white_balance_k"] = int(self.white_balance_k)
        elif lock:
            ctrl.setAutoWhiteBalanceLock(True)
            locked["auto_white_balance_lock"] = True
        return locked

    def close(self) -> None:
        """Detach from the device (the last camera of a device closes it)."""
        if self.device.has(self):
            self.device.detach(self)

    # -- use ---------------------------------------------------------------------------------
    def lock_focus_and_exposure(self) -> dict:
        self._require_open()
        ctrl = self._dai.CameraControl()
        locked = self._apply_controls(ctrl, lock=True)
        self._control.send(ctrl)
        return locked

    def grab(self, timeout_s: float | None = None) -> Frame:
        """The next frame whose exposure started after this call."""
        self._require_open()
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        dai = self._dai
        t_call = dai.Clock.now() if hasattr(dai, "Clock") else datetime.timedelta(seconds=time.monotonic())
        return self._frame(self._next_message(timeout_s, t_call))

    def _next_message(self, timeout_s: float, started_after):
        """The next queued frame whose exposure started after ``started_after`` (None: any)."""
        deadline = time.monotonic() + timeout_s
        closed = getattr(getattr(self._dai, "MessageQueue", None), "QueueException", RuntimeError)
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = self._queue.get(datetime.timedelta(seconds=left))
            except (RuntimeError, closed) as exc:  # depthai v3: a closed queue raises QueueException
                raise DriverError(f"the OAK camera {self.where} ({self.device_id()}) stopped "
                                  f"delivering frames: its queue was closed ({exc}), e.g. the device "
                                  "disconnected or rebooted. Check the USB cable and power, then "
                                  "reconnect the camera.") from None
            if msg is None:
                break
            if started_after is not None and self._ts(msg, "START") < started_after:
                continue  # queued before the call (e.g. during the last robot move)
            return msg
        raise DriverError(f"no frame from the OAK camera {self.where} ({self.device_id()}, "
                          f"{self.socket_name}) within {timeout_s:g} s. Check the USB cable (USB3) "
                          "and power, or lower the resolution/fps.")

    def _ts(self, msg, where: str) -> datetime.timedelta:
        offset = getattr(getattr(self._dai, "CameraExposureOffset", None), where, None)
        return msg.getTimestamp(offset) if offset is not None else msg.getTimestamp()

    def _ts_device(self, msg) -> datetime.timedelta:
        """The device clock at mid-exposure, like ``host_time_ns`` (the default is the end)."""
        offset = getattr(getattr(self._dai, "CameraExposureOffset", None), "MIDDLE", None)
        return msg.getTimestampDevice(offset) if offset is not None else msg.getTimestampDevice()

    def _frame(self, msg) -> Frame:
        dai = self._dai
        mid = self._ts(msg, "MIDDLE")
        now = dai.Clock.now() if hasattr(dai, "Clock") else datetime.timedelta(seconds=time.monotonic())
        host_ns = time.time_ns() - _ns(now - mid)
        img = np.ascontiguousarray(msg.getCvFrame())
        if img.shape[:2] != (self.resolution[1], self.resolution[0]):
            raise DriverError(f"the OAK camera {self.where} delivered {img.shape[1]}x{img.shape[0]} "
                              f"frames, not the configured {self.resolution[0]}x{self.resolution[1]}.")
        self._check_frame_intrinsics(msg)
        exposure = msg.getExposureTime() if hasattr(msg, "getExposureTime") else None
        lens = msg.getLensPosition() if hasattr(msg, "getLensPosition") else None
        return Frame(
            image=img,
            host_time_ns=int(host_ns),
            device_time_ns=_ns(self._ts_device(msg)) if hasattr(msg, "getTimestampDevice") else None,
            exposure_us=exposure.total_seconds() * 1e6 if exposure is not None else None,
            lens_position=int(lens) if lens is not None else None,
        )

    def _check_frame_intrinsics(self, msg) -> None:
        """Every frame's own transformation must match the intrinsics reported since connect()."""
        if self.override is None and hasattr(msg, "getTransformation"):
            problem = frame_intrinsics_problem(msg.getTransformation(), self._intrinsics)
            if problem:
                problem = problem.replace("the factory calibration scaled to", "the intrinsics reported at connect for")
                raise FrameIntrinsicsMismatch(
                    f"the OAK camera {self.where} ({self.socket_name}): {problem}. The camera changed its "
                    "sensor window during the session, so its images no longer fit the intrinsics it was "
                    "connected with. Fix: keep other programs from reconfiguring the device, and record "
                    "again (handeye acquire --resume keeps the samples taken so far).")

    def intrinsics(self) -> CameraIntrinsics:
        if self._intrinsics is None:
            raise DriverError(f"camera {self.name} is not connected; call connect() first.")
        return self._intrinsics

    def device_id(self) -> str:
        if self._info is not None:
            return str(self._info.getDeviceId())
        return self.requested_id or "?"

    def _require_open(self) -> None:
        if self._queue is None or not self.device.has(self):
            raise DriverError(f"camera {self.name} is not connected; call connect() first.")


def _ns(td: datetime.timedelta) -> int:
    return (td.days * 86400 + td.seconds) * 1_000_000_000 + td.microseconds * 1000


def describe_device(info, resolution: tuple[int, int] = DEFAULT_RESOLUTION, dai=None) -> dict:
    """Open one listed device and report its cameras and factory intrinsics per socket
    (at ``resolution``, or the sensor's own size if it is smaller)."""
    dai = dai or import_depthai()
    rec = device_record(info)
    try:
        device = dai.Device(info)
    except RuntimeError as exc:
        rec["error"] = f"could not open ({exc}); is another program using it?"
        return rec
    try:
        rec["product"] = str(device.getProductName() or "") if hasattr(device, "getProductName") else ""
        calib = device.readCalibration()
        cams = []
        for f in device.getConnectedCameraFeatures():
            entry = {"socket": f.socket.name, "sensor": str(f.sensorName), "max_size": [int(f.width), int(f.height)],
                     "autofocus": bool(f.hasAutofocus)}
            size = (min(resolution[0], int(f.width)), min(resolution[1], int(f.height)))
            if (size[0], size[1]) != tuple(resolution):
                size = (int(f.width), int(f.height))
            try:
                intr = factory_intrinsics(calib, f.socket, size, dai)
                entry["intrinsics"] = intr.to_dict()
                if f.hasAutofocus:
                    entry["lens_position"] = int(calib.getLensPosition(f.socket))
            except DriverError as exc:
                entry["intrinsics_error"] = str(exc)
            cams.append(entry)
        rec["cameras"] = cams
    finally:
        device.close()
    return rec

"""A fake ``depthai`` (v3) module at the library boundary, mimicking exactly the calls
``drivers.oak`` makes, so the suite never reaches a real ``Device()``/``Pipeline()`` (which
search ~10 s for hardware). Install it with ``monkeypatch.setitem(sys.modules, "depthai",
make_fake_depthai([...]))``.

Calling ``Device()`` without a listed ``DeviceInfo`` or ``Pipeline()`` without a device
raises ``AssertionError`` here: the real ones would start a 10 s search.
"""

from __future__ import annotations

import datetime
import enum
import time
import types
from dataclasses import dataclass, field

import numpy as np


class CameraBoardSocket(enum.Enum):
    AUTO = -1
    CAM_A = 0
    CAM_B = 1
    CAM_C = 2
    CAM_D = 3
    CAM_E = 4
    CAM_F = 5
    CAM_G = 6
    CAM_H = 7


class XLinkDeviceState(enum.Enum):
    X_LINK_ANY_STATE = 0
    X_LINK_BOOTED = 1
    X_LINK_UNBOOTED = 2
    X_LINK_BOOTLOADER = 3


class XLinkProtocol(enum.Enum):
    X_LINK_USB_VSC = 0
    X_LINK_TCP_IP = 3


class XLinkPlatform(enum.Enum):
    X_LINK_MYRIAD_X = 2
    X_LINK_RVC4 = 4


class CameraModel(enum.Enum):
    Perspective = 0
    Fisheye = 1


class CameraExposureOffset(enum.Enum):
    START = 0
    MIDDLE = 1
    END = 2


class ImgResizeMode(enum.Enum):
    CROP = 0
    STRETCH = 1
    LETTERBOX = 2


class _ImgFrameType(enum.Enum):
    BGR888i = 9
    NV12 = 22


def _f32(v) -> float:
    return float(np.float32(v))  # depthai keeps its matrices in float32


class ImgTransformation:
    """A frame's own geometry as depthai 3.12 returns it: ``getIntrinsicMatrix()`` a 3x3 list of
    float lists, ``getSize()``/``getSourceSize()`` (width, height) int tuples, and a default
    one (a frame nothing has set) invalid: size (0, 0), identity matrix."""

    def __init__(self, width: int = 0, height: int = 0, K=None, source_size=None, dist=(),
                 model: CameraModel = CameraModel.Perspective):
        self._size = (int(width), int(height))
        self._source = tuple(int(v) for v in source_size) if source_size is not None else self._size
        self._K = [[_f32(v) for v in row] for row in (K if K is not None else np.eye(3))]
        self._dist = [_f32(v) for v in dist]
        self._model = model

    def isValid(self) -> bool:
        return self._size != (0, 0) and self._source != (0, 0)

    def getSize(self) -> tuple[int, int]:
        return self._size

    def getSourceSize(self) -> tuple[int, int]:
        return self._source

    def getIntrinsicMatrix(self) -> list[list[float]]:
        return [list(row) for row in self._K]

    def getDistortionCoefficients(self) -> list[float]:
        return list(self._dist)

    def getDistortionModel(self) -> CameraModel:
        return self._model


class ImgFrame:
    Type = _ImgFrameType

    def __init__(self, image, start: datetime.timedelta, exposure_us: float, lens: int, device_offset_s: float,
                 transformation: ImgTransformation | None = None):
        self._transformation = transformation or ImgTransformation()
        self._image = image
        self._start = start
        self._exposure = datetime.timedelta(microseconds=exposure_us)
        self._lens = lens
        self._device_offset = datetime.timedelta(seconds=device_offset_s)

    def getCvFrame(self):
        return self._image

    def getTimestamp(self, offset: CameraExposureOffset = CameraExposureOffset.END):
        if offset == CameraExposureOffset.START:
            return self._start
        if offset == CameraExposureOffset.MIDDLE:
            return self._start + self._exposure / 2
        return self._start + self._exposure

    def getTimestampDevice(self, offset: CameraExposureOffset = CameraExposureOffset.END):
        return self.getTimestamp(offset) - self._device_offset

    def getExposureTime(self):
        return self._exposure

    def getLensPosition(self):
        return self._lens

    def getTransformation(self) -> ImgTransformation:
        return self._transformation


class MessageQueue:
    class QueueException(Exception):
        """depthai's error for a closed queue: an ``Exception``, not a ``RuntimeError``."""


class _AutoFocusMode(enum.Enum):
    OFF = 0
    AUTO = 1
    CONTINUOUS_VIDEO = 3


class CameraControl:
    AutoFocusMode = _AutoFocusMode

    def __init__(self):
        self.ops: list[tuple] = []

    def setAutoFocusMode(self, mode):
        self.ops.append(("setAutoFocusMode", mode))
        return self

    def setManualFocus(self, lens_position: int):
        if not isinstance(lens_position, int) or not 0 <= lens_position <= 255:
            raise TypeError("lensPosition must be an int 0..255")
        self.ops.append(("setManualFocus", lens_position))
        return self

    def setManualExposure(self, exposure_us: int, iso: int):
        self.ops.append(("setManualExposure", exposure_us, iso))
        return self

    def setAutoExposureLock(self, lock: bool):
        self.ops.append(("setAutoExposureLock", lock))
        return self

    def setAutoWhiteBalanceLock(self, lock: bool):
        self.ops.append(("setAutoWhiteBalanceLock", lock))
        return self

    def setManualWhiteBalance(self, kelvin: int):
        self.ops.append(("setManualWhiteBalance", kelvin))
        return self


class Clock:
    @staticmethod
    def now() -> datetime.timedelta:
        return datetime.timedelta(seconds=time.monotonic())


@dataclass
class FakeSensor:
    socket: str = "CAM_A"
    sensor: str = "IMX378"
    width: int = 4056
    height: int = 3040
    autofocus: bool = True
    calib_size: tuple[int, int] = (4056, 3040)
    K: tuple = ((3000.0, 0.0, 2030.0), (0.0, 3001.0, 1518.0), (0.0, 0.0, 1.0))
    dist: tuple = tuple([0.1, -0.2, 0.001, -0.002, 0.05] + [0.01 * i for i in range(1, 10)])
    lens_position: int = 131
    model: str = "Perspective"
    calibrated: bool = True
    # the sensor mode's read-out window, centred on the sensor (None: all of it): the camera node
    # scales it to cover the requested size and centre-crops, as getCameraIntrinsics assumes of
    # the whole sensor, so only a cropping mode makes the frames' intrinsics differ from it
    mode_size: tuple[int, int] | None = None


@dataclass
class FakeDevice:
    device_id: str = "14442C10D13EABCE00"
    name: str = "1.1.3"
    state: str = "X_LINK_UNBOOTED"
    product: str = "OAK-D-PRO-AF"
    sensors: list[FakeSensor] = field(default_factory=lambda: [
        FakeSensor(),
        FakeSensor("CAM_B", "OV9282", 1280, 800, False, (1280, 800),
                   ((800.0, 0, 640.0), (0, 800.0, 400.0), (0, 0, 1)), lens_position=0),
        FakeSensor("CAM_C", "OV9282", 1280, 800, False, (1280, 800),
                   ((801.0, 0, 641.0), (0, 801.0, 401.0), (0, 0, 1)), lens_position=0),
    ])
    open_error: str | None = None  # Device(info) raises RuntimeError(this)
    start_error: str | None = None  # pipeline.start() raises RuntimeError(this)
    frames: bool = True  # False: the output queue never delivers (timeout)
    stale_frames: int = 0  # frames already queued (captured before grab was called)


class Log:
    def __init__(self):
        self.calls: list[tuple] = []
        self.sent_controls: list[CameraControl] = []
        self.initial_controls: list[CameraControl] = []
        self.opened: list[str] = []
        self.closed: list[str] = []


def make_fake_depthai(devices: list[FakeDevice] | None = None, log: Log | None = None) -> types.ModuleType:
    devices = list(devices if devices is not None else [FakeDevice()])
    open_now: set[str] = set()  # device ids with an open Device()
    log = log or Log()

    class DeviceInfo:
        def __init__(self, spec: FakeDevice | None = None):
            self._spec = spec
            self.name = spec.name if spec else ""
            self.state = XLinkDeviceState[spec.state] if spec else XLinkDeviceState.X_LINK_ANY_STATE
            self.protocol = XLinkProtocol.X_LINK_USB_VSC
            self.platform = XLinkPlatform.X_LINK_MYRIAD_X

        def getDeviceId(self):
            return self._spec.device_id if self._spec else ""

    class CalibrationHandler:
        def __init__(self, spec: FakeDevice):
            self._sensors = {s.socket: s for s in spec.sensors}

        def _s(self, socket):
            s = self._sensors.get(socket.name)
            if s is None or not s.calibrated:
                raise RuntimeError(f"There is no Intrinsic matrix available for the requested cameraID {socket}")
            return s

        def hasCameraCalibration(self, socket):
            s = self._sensors.get(socket.name)
            return bool(s and s.calibrated)

        def getDistortionModel(self, socket):
            return CameraModel[self._s(socket).model]

        def getCameraIntrinsics(self, socket, resizeWidth=-1, resizeHeight=-1, *args, keepAspectRatio=True):
            log.calls.append(("getCameraIntrinsics", socket.name, resizeWidth, resizeHeight))
            s = self._s(socket)
            K = np.array(s.K, dtype=float)
            W, H = s.calib_size
            w, h = (W, H) if resizeWidth == -1 else (resizeWidth, resizeHeight)
            scale = max(w / W, h / H)  # scale to cover, then centre-crop (keepAspectRatio)
            K[:2] *= scale
            K[0, 2] -= (W * scale - w) / 2
            K[1, 2] -= (H * scale - h) / 2
            return K.tolist()

        def getDistortionCoefficients(self, socket):
            return list(self._s(socket).dist)

        def getLensPosition(self, socket):
            return self._s(socket).lens_position

    class CameraFeatures:
        def __init__(self, s: FakeSensor):
            self.socket = CameraBoardSocket[s.socket]
            self.sensorName = s.sensor
            self.width, self.height = s.width, s.height
            self.hasAutofocus = s.autofocus

    class Device:
        def __init__(self, *args):
            if not args or not isinstance(args[0], DeviceInfo) or args[0]._spec is None:
                raise AssertionError("Device() without a listed DeviceInfo: the real one searches 10 s")
            self._spec = args[0]._spec
            if self._spec not in devices:
                raise AssertionError("Device(info) for a device that is not attached")
            if self._spec.open_error:
                raise RuntimeError(self._spec.open_error)
            if self._spec.device_id in open_now:  # depthai: one connection (and one pipeline) per device
                raise RuntimeError("Failed to connect to device, error message: X_LINK_DEVICE_ALREADY_IN_USE")
            open_now.add(self._spec.device_id)
            log.opened.append(self._spec.device_id)
            self._closed = False

        @staticmethod
        def getAllAvailableDevices():
            log.calls.append(("getAllAvailableDevices",))
            return [DeviceInfo(d) for d in devices]

        def getConnectedCameras(self):
            return [CameraBoardSocket[s.socket] for s in self._spec.sensors]

        def getConnectedCameraFeatures(self):
            return [CameraFeatures(s) for s in self._spec.sensors]

        def readCalibration(self):
            return CalibrationHandler(self._spec)

        def getProductName(self):
            return self._spec.product

        def getDeviceId(self):
            return self._spec.device_id

        def close(self):
            if not self._closed:
                log.closed.append(self._spec.device_id)
                open_now.discard(self._spec.device_id)
            self._closed = True

        def isClosed(self):
            return self._closed

    class OutputQueue:
        def __init__(self, node, max_size):
            self.node = node
            self.max_size = max_size
            self.pending = []

        def get(self, timeout: datetime.timedelta | None = None):
            spec = self.node.pipeline.device._spec
            if not self.node.pipeline.running:
                raise MessageQueue.QueueException("Queue is closed")  # not a RuntimeError (depthai 3.12)
            if self.pending:
                return self.pending.pop(0)
            if not spec.frames:
                return None
            return self.node.make_frame(Clock.now() + datetime.timedelta(milliseconds=1))

    class InputQueue:
        def send(self, ctrl):
            log.sent_controls.append(ctrl)

    class _Input:
        def createInputQueue(self, maxSize=16, blocking=False):
            return InputQueue()

    class Output:
        def __init__(self, node):
            self.node = node

        def createOutputQueue(self, maxSize=16, blocking=False):
            q = OutputQueue(self.node, maxSize)
            self.node.queue = q
            return q

    class CameraNode:
        def __init__(self, pipeline):
            self.pipeline = pipeline
            self.initialControl = CameraControl()
            log.initial_controls.append(self.initialControl)
            self.inputControl = _Input()
            self.socket = None
            self.size = None
            self.fps = None
            self.queue = None
            self.seq = 0

        def build(self, boardSocket=CameraBoardSocket.AUTO, sensorResolution=None, sensorFps=None):
            if boardSocket.name not in [s.socket for s in self.pipeline.device._spec.sensors]:
                raise RuntimeError(f"Camera on socket {boardSocket} not found")
            self.socket = boardSocket
            log.calls.append(("build", boardSocket.name))
            return self

        def requestOutput(self, size, type=None, resizeMode=ImgResizeMode.CROP, fps=None, enableUndistortion=None,
                          alphaScaling=None):
            if not isinstance(type, _ImgFrameType) or not isinstance(resizeMode, ImgResizeMode):
                raise TypeError("requestOutput(size, ImgFrame.Type, ImgResizeMode, fps)")
            self.size, self.fps = tuple(size), fps
            log.calls.append(("requestOutput", tuple(size), type.name, resizeMode.name, fps, enableUndistortion))
            return Output(self)

        def make_frame(self, start):
            w, h = self.size
            self.seq += 1
            img = np.full((h, w, 3), self.seq % 256, dtype=np.uint8)
            lens = None
            for op in self.initialControl.ops:
                if op[0] == "setManualFocus":
                    lens = op[1]
            return ImgFrame(img, start, exposure_us=8000.0, lens=lens if lens is not None else 100,
                            device_offset_s=1000.0, transformation=self.transformation())

        def transformation(self) -> ImgTransformation:
            s = next(s for s in self.pipeline.device._spec.sensors if s.socket == self.socket.name)
            (W, H), (w, h) = s.calib_size, self.size
            mw, mh = s.mode_size or (W, H)
            K = np.array(s.K, dtype=float)
            K[0, 2] -= (W - mw) / 2  # the mode's window, centred on the sensor
            K[1, 2] -= (H - mh) / 2
            scale = max(w / mw, h / mh)  # scaled to cover the output, then centre-cropped
            K[:2] *= scale
            K[0, 2] -= (mw * scale - w) / 2
            K[1, 2] -= (mh * scale - h) / 2
            return ImgTransformation(w, h, K, source_size=(W, H), dist=s.dist, model=CameraModel[s.model])

    class node:  # noqa: N801 - mirrors depthai.node
        Camera = CameraNode

    class Pipeline:
        def __init__(self, *args):
            if not args or not isinstance(args[0], Device):
                raise AssertionError("Pipeline() without a device: the real one searches 10 s")
            self.device = args[0]
            self.nodes = []
            self.running = False

        def create(self, node_type):
            n = node_type(self)
            self.nodes.append(n)
            return n

        def start(self):
            if self.device._spec.start_error:
                raise RuntimeError(self.device._spec.start_error)
            self.running = True
            for n in self.nodes:
                if n.queue is not None and self.device._spec.stale_frames:
                    old = Clock.now() - datetime.timedelta(seconds=1)
                    n.queue.pending = [n.make_frame(old) for _ in range(self.device._spec.stale_frames)]
            log.calls.append(("start",))

        def stop(self):
            self.running = False
            log.calls.append(("stop",))

        def isRunning(self):
            return self.running

    mod = types.ModuleType("depthai")
    mod.__version__ = "3.12.0-fake"
    mod.CameraBoardSocket = CameraBoardSocket
    mod.CameraControl = CameraControl
    mod.CameraExposureOffset = CameraExposureOffset
    mod.CameraModel = CameraModel
    mod.Clock = Clock
    mod.Device = Device
    mod.DeviceInfo = DeviceInfo
    mod.ImgFrame = ImgFrame
    mod.ImgTransformation = ImgTransformation
    mod.MessageQueue = MessageQueue
    mod.ImgResizeMode = ImgResizeMode
    mod.Pipeline = Pipeline
    mod.XLinkDeviceState = XLinkDeviceState
    mod.node = node
    mod.fake_log = log
    mod.fake_devices = devices
    return mod

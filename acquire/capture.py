"""One sample: wait until the arm is still, read T_base_tcp, grab every camera at once, detect the
board, judge each view.

Rig file section ``capture:`` (all optional)::

    capture:
      min_corners: 10            # fewer board corners rejects a view (default: 40% of the board, >= 6)
      max_reprojection_px: 1.0   # PnP reprojection RMS above this rejects a view
      min_sharpness: 5.0         # variance of the Laplacian below this rejects a view (motion blur)
      min_sharpness_ratio: 0.6   # ... or below this fraction of the same camera's view at the
                                 # group's home pose (0 turns the relative test off)
      settle_s: 0.5              # the arm must be still this long before a capture (sim: 0.02;
                                 # simulated seconds on robot.sim.clock: virtual)
      steady_timeout_s: 20
      still_tolerance_mm: 0.2    # "still": TCP moves less than this (and still_tolerance_deg)
      still_tolerance_deg: 0.05
      grab_timeout_s: 2.0
      grab_retries: 3            # a camera timeout is retried this often
      pose_retries: 1            # a pose whose views fail is captured again this often
      image_format: png          # png | jpeg (how images are stored in the recording)
      jpeg_quality: 95
      detector: {}               # OpenCV detector settings (calibrate.detect)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import NotSteady, SessionError
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.recordings.model import CameraView, Sample
from hybrid_handeye.settings import parse_section, setting

POSITIVE = dict(lo=0, lo_open=True)  # at 0 no view or pose could ever pass
NON_NEGATIVE = dict(lo=0)


@dataclass(frozen=True)
class CaptureSettings:
    min_corners: int = setting(lo=0, help="default: 40% of the board's corners, at least 6")
    max_reprojection_px: float = setting(1.0, **POSITIVE)
    min_sharpness: float = setting(5.0, **NON_NEGATIVE)
    min_sharpness_ratio: float = setting(0.6, **NON_NEGATIVE)
    settle_s: float = setting(0.5, **NON_NEGATIVE)  # the simulated robot: 0.02 s
    steady_timeout_s: float = setting(20.0, **POSITIVE)
    still_tolerance_mm: float = setting(0.2, **POSITIVE)
    still_tolerance_deg: float = setting(0.05, **POSITIVE)
    grab_timeout_s: float = setting(2.0, **POSITIVE)
    grab_retries: int = setting(3, lo=0)
    pose_retries: int = setting(1, lo=0)
    image_format: str = setting("png", choices=("png", "jpeg"))
    jpeg_quality: int = setting(95, lo=1, hi=100)
    detector: dict = setting({})  # OpenCV detector settings (calibrate.detect)

    @classmethod
    def from_section(cls, section: dict | None, board_corners: int | None, simulated: bool,
                     where: str = "rig file") -> CaptureSettings:
        """The rig file's ``capture:`` mapping (a null value means the default) for a board with
        ``board_corners`` inner corners (None: a board section that is itself wrong, the keys
        checked alone); raises :class:`SessionError` naming the key."""
        if isinstance(section, dict):
            section = {k: v for k, v in section.items() if v is not None}
        corners = 6 if board_corners is None else board_corners
        base = cls(min_corners=max(6, math.ceil(0.4 * corners)), settle_s=0.02 if simulated else 0.5)
        s = parse_section(cls, section, where, error=SessionError, prefix="capture.", base=base)
        if s.min_corners < 4:
            raise SessionError(f"{where}: capture.min_corners must be at least 4 (PnP needs 4 corners).")
        if board_corners is not None and s.min_corners > board_corners:
            raise SessionError(f"{where}: capture.min_corners is {s.min_corners} but the board has only "
                               f"{board_corners} inner corners, so no view could pass; lower it (default: 40% of "
                               "the board) or check the board section.")
        return s


@dataclass
class CameraModel:
    """What judging a camera's views needs: intrinsics and the board."""

    name: str
    K: np.ndarray
    dist: np.ndarray


def camera_models(rig, cameras: dict) -> tuple[dict[str, CameraModel], dict[str, dict]]:
    """Per camera of ``rig`` (``recordings.rig.Rig``): its :class:`CameraModel` and its intrinsics
    as recorded (``{size, K, dist}``), from the rig file where it gives them, else from the driver."""
    models, intrinsics = {}, {}
    for name, cam in cameras.items():
        spec = rig.cameras[name].intrinsics
        if spec is not None:
            K, dist, size = spec.K, spec.dist, list(spec.size)
        else:
            intr = cam.intrinsics()
            K, dist = np.asarray(intr.K, float), np.asarray(intr.dist, float).ravel()
            size = list(intr.size)
        models[name] = CameraModel(name, np.asarray(K, float), np.asarray(dist, float))
        intrinsics[name] = {"size": [int(size[0]), int(size[1])], "K": np.asarray(K, float).tolist(),
                            "dist": np.asarray(dist, float).ravel().tolist()}
    return models, intrinsics


class ViewJudge:
    """Detects the board in a frame and accepts or rejects the view (reason recorded)."""

    def __init__(self, board_spec, settings: CaptureSettings):
        from hybrid_handeye.calibrate.detect import BoardDetector

        self.spec = board_spec
        self.settings = settings
        self.detector = BoardDetector(board_spec, settings.detector)
        self.on_detected = None  # called (camera, host_time_ns, image, ViewResult) after each detection

    def __call__(self, cam: CameraModel, frame, reference: float | None = None) -> tuple[CameraView, float]:
        """``(view, sharpness)`` for one frame; the view keeps the image array (the recording
        writer encodes it as ``capture.image_format``). ``reference``: the same camera's sharpness
        at the group's home pose, for the relative blur test."""
        from hybrid_handeye.calibrate.detect import estimate_pose, sharpness

        s = self.settings
        image = np.asarray(frame.image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise SessionError(f"camera '{cam.name}' delivered an image of shape {image.shape} and type "
                               f"{image.dtype}; expected an 8-bit grey or BGR image.")
        view = CameraView(camera=cam.name, host_time_ns=int(frame.host_time_ns), image=image,
                          image_format=s.image_format)
        found = self.detector.detect(image)
        if self.on_detected is not None:
            self.on_detected(cam.name, view.host_time_ns, image, found)
        det = view.detection = found.detection
        sharp = sharpness(image)
        if det is None or det.count == 0:
            view.accepted, view.reject_reason = False, "not_seen"
            return view, sharp
        pose = estimate_pose(det, self.spec, cam.K, cam.dist)
        if pose is not None:
            view.T_cam_board, view.reprojection_rms_px = pose[0], float(pose[1])
        if det.count < s.min_corners or pose is None:
            view.accepted, view.reject_reason = False, "too_few_corners"
        elif view.reprojection_rms_px > s.max_reprojection_px:
            view.accepted, view.reject_reason = False, "high_reprojection"
        elif sharp < s.min_sharpness or (reference is not None and sharp < s.min_sharpness_ratio * reference):
            view.accepted, view.reject_reason = False, "blur"
        return view, sharp


def wait_until_steady(robot, settings: CaptureSettings, sleep: Callable[[float], None] = time.sleep,
                      clock: Callable[[], float] = time.monotonic):
    """The robot's state once it has been still (no ``moving`` flag, TCP within the tolerances)
    for ``settle_s``. Raises :class:`drivers.errors.RobotFault` from the driver on a fault, and
    :class:`NotSteady` (a SessionError) when the arm does not come to rest within ``steady_timeout_s``."""
    t0 = clock()
    ref = robot.state()
    still_since = clock()
    poll = max(0.005, min(0.05, settings.settle_s / 4))
    while True:
        st = robot.state()
        if st.fault:
            from hybrid_handeye.drivers.errors import RobotFault

            raise RobotFault(f"robot reports {st.fault}")
        if st.moving or not same_pose(st.T_base_tcp, ref.T_base_tcp, settings):
            ref, still_since = st, clock()
        elif clock() - still_since >= settings.settle_s:
            return st
        if clock() - t0 > settings.steady_timeout_s:
            raise NotSteady(f"the arm did not come to rest within capture.steady_timeout_s = "
                               f"{settings.steady_timeout_s} s; check that nothing is moving it, or raise the limit.")
        sleep(poll)


def same_pose(T1: np.ndarray, T2: np.ndarray, settings: CaptureSettings) -> bool:
    dp = float(np.linalg.norm(T1[:3, 3] - T2[:3, 3])) * 1e3
    da = float(np.degrees(tf.rotation_angle(T1[:3, :3] @ T2[:3, :3].T)))
    return dp <= settings.still_tolerance_mm and da <= settings.still_tolerance_deg


def grab_all(cameras: dict, settings: CaptureSettings, on_retry: Callable[[str, str], None] | None = None) -> dict:
    """One frame from every camera, all requested at the same moment (one thread per camera).
    A camera timeout (:class:`DriverError`) is retried ``grab_retries`` times, then raised."""

    def grab(item):
        name, cam = item
        last = None
        for attempt in range(settings.grab_retries + 1):
            try:
                return name, cam.grab(settings.grab_timeout_s)
            except DriverError as exc:
                last = exc
                if attempt >= settings.grab_retries:
                    break
                if on_retry is not None:
                    on_retry(name, str(exc))
                if attempt >= 1:  # a second timeout: reopen the camera (focus and exposure locked again)
                    try:
                        cam.close()
                        cam.connect()
                        cam.lock_focus_and_exposure()
                    except DriverError as exc2:
                        last = exc2
        raise DriverError(f"camera '{name}' gave no frame after {settings.grab_retries + 1} tries: {last}")

    items = list(cameras.items())
    if len(items) == 1:
        return dict([grab(items[0])])
    with ThreadPoolExecutor(max_workers=len(items)) as pool:
        return dict(pool.map(grab, items))


@dataclass
class Capture:
    sample: Sample
    sharpness: dict[str, float]

    @property
    def complete(self) -> bool:
        return all(v.accepted for v in self.sample.views.values())

    @property
    def any_accepted(self) -> bool:
        return any(v.accepted for v in self.sample.views.values())

    def reasons(self) -> dict[str, str]:
        return {n: v.reject_reason or "rejected" for n, v in self.sample.views.items() if not v.accepted}

    def corners(self) -> dict[str, int]:
        return {n: (v.detection.count if v.detection is not None else 0) for n, v in self.sample.views.items()}


def capture_sample(robot, cameras: dict, models: dict[str, CameraModel], judge: ViewJudge,
                   settings: CaptureSettings, group: int, index: int,
                   on_retry: Callable[[str, str], None] | None = None, sleep=time.sleep,
                   reference: dict[str, float] | None = None, clock: Callable[[], float] = time.monotonic) -> Capture:
    """Wait until steady, read the robot, grab and judge every camera; the arm must not have moved
    between the robot reading and the frames (checked by a second reading). ``sleep`` and
    ``clock`` time the steady wait (the robot's own, :meth:`drivers.base.Robot.wait_clock`, for a
    simulated arm on a virtual clock)."""
    for _ in range(3):
        st = wait_until_steady(robot, settings, sleep=sleep, clock=clock)
        frames = grab_all(cameras, settings, on_retry)
        after = robot.state()
        if not after.moving and same_pose(after.T_base_tcp, st.T_base_tcp, settings):
            break
        if on_retry is not None:
            on_retry("robot", "the arm moved while the cameras were grabbing")
    else:
        raise SessionError("the arm kept moving while the cameras grabbed frames; stop whatever moves it "
                           "(freedrive, another program) and resume.")
    sample = Sample(group=group, index=index, T_base_tcp=np.asarray(st.T_base_tcp, dtype=float).copy(),
                    joints=np.asarray(st.joints, dtype=float).copy(), controller_time_s=float(st.controller_time_s),
                    host_time_ns=int(st.host_time_ns))
    def judged(item):
        name, frame = item
        return name, judge(models[name], frame, (reference or {}).get(name))

    items = list(frames.items())
    if len(items) == 1:
        results = [judged(items[0])]
    else:  # the cameras' views side by side (OpenCV's detectors release the GIL), in the cameras' order
        with ThreadPoolExecutor(max_workers=len(items)) as pool:
            results = list(pool.map(judged, items))
    sharp = {}
    for name, (view, s) in results:
        sample.views[name] = view
        sharp[name] = s
    return Capture(sample, sharp)


def board_pose(camera, model: CameraModel, judge: ViewJudge, settings: CaptureSettings) -> np.ndarray | None:
    """One frame of ``camera``: the board pose it sees (T_cam_board), or None when its view is rejected."""
    frames = grab_all({model.name: camera}, settings)
    view, _ = judge(model, frames[model.name])
    return view.T_cam_board if view.accepted else None

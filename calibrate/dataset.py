"""Image-level calibration input: board corner observations per camera view, from an MCAP
recording or a capture folder (docs/CONTRACT.md), plus the rig's cameras and board.

A :class:`View` is one camera's detection in one sample: camera name, group (board pose
index), sample index, T_base_tcp, corner ids and pixel coordinates. Views where the board was
not seen are not listed (``Dataset.not_seen`` counts them per camera).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from hybrid_handeye.calibrate.bag_options import BagOptions
from hybrid_handeye.calibrate.errors import CalibrationInputError, NoSamplesError
from hybrid_handeye.recordings.rig import (
    BoardSpec,
    CameraIntrinsics,
    CameraSpec,
    Rig,
    parse_intrinsics,
    parse_rig,
)

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
CHUNK = 64  # images decoded and detected at a time when streaming a recording


@dataclass(frozen=True)
class LoadOptions:
    """How views are read: the board detector's settings (``{name: value}``, see calibrate.detect),
    the detection workers (None: all cores), the recording's stored detections instead of
    re-detecting, the views the acquisition rejected, the fewest corners a view needs, and whether
    detections are cached beside the input."""

    detector_params: Mapping[str, object] = field(default_factory=dict)
    workers: int | None = None
    use_recorded_detections: bool = False
    use_rejected_views: bool = False
    min_corners: int = 4  # PnP needs four corners
    use_validation_samples: bool = False  # a session's validation moves (never solved with unless asked)
    bag: BagOptions = field(default_factory=BagOptions)  # how a ROS 2 bag is read (calibrate.bag_dataset)
    detection_cache: bool = True  # keep detections beside the input (recordings.detection_cache)


@dataclass
class View:
    camera: str
    group: int
    sample: int
    T_base_tcp: np.ndarray  # 4x4, metres
    corner_ids: np.ndarray  # (N,) int, board corner ids (calibrate.board numbering)
    corners_px: np.ndarray  # (N, 2) float, pixels
    image_ref: str | None = None  # the image file (capture folder) or None
    detector: str = ""  # the OpenCV detector that found the board (Detection.detector); "" when recorded

    @property
    def count(self) -> int:
        return int(len(self.corner_ids))


@dataclass
class Dataset:
    board: BoardSpec
    cameras: dict[str, CameraSpec]  # every camera has intrinsics
    views: list[View]
    samples: dict[int, tuple[int, np.ndarray]]  # sample -> (group, T_base_tcp)
    source: str = ""
    not_seen: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    image_loader: Callable | None = field(default=None, repr=False)  # (view) -> image array or None
    primary_detector: str = ""  # the configured detector's name (views with another one needed a fallback)
    joints: dict[int, np.ndarray] = field(default_factory=dict)  # sample -> (6,) rad (recordings; folders with q1..q6)
    robot: dict = field(default_factory=dict)  # the recorded robot (model, tcp_offset) and "rig": its rig section

    def intrinsics(self, camera: str) -> CameraIntrinsics:
        return self.cameras[camera].intrinsics

    def camera_names(self) -> list[str]:
        return list(self.cameras)

    def views_of(self, camera: str) -> list[View]:
        return [v for v in self.views if v.camera == camera]

    def groups(self) -> list[int]:
        return sorted({g for g, _ in self.samples.values()})

    def load_image(self, view: View) -> np.ndarray | None:
        """The view's image (for reports), or None when it is not available."""
        return self.image_loader(view) if self.image_loader is not None else None


# ---------------------------------------------------------------------------------------------- entry
def load_dataset(path: str | Path, options: LoadOptions | None = None, progress=None) -> Dataset:
    """Observations from ``path``: an ``.mcap`` recording or a capture folder (``progress``: a
    calibrate.progress.Progress shown the board detection per view, or None)."""
    from hybrid_handeye.recordings.rosbag import bag_file

    path = Path(path)
    if not path.exists():
        raise CalibrationInputError(f"input {path} does not exist. Give an .mcap recording made by "
                                    "'handeye acquire' or a capture folder (rig.yaml, samples.csv, images/).")
    if bag_file(path) is not None:  # a ROS 2 bag (docs/ROS2.md)
        from hybrid_handeye.calibrate.bag_dataset import load_bag

        return load_bag(path, options, progress)
    if path.is_dir():
        from hybrid_handeye.calibrate.capture_folder import load_capture_folder

        return load_capture_folder(path, options, progress)
    if path.suffix.lower() == ".mcap":
        return load_recording(path, options, progress)
    raise CalibrationInputError(f"input {path} is neither an .mcap recording nor a capture folder "
                                "(a directory with rig.yaml, samples.csv and images/<camera>/).")


def _check_intrinsics(rig_where: str, cameras: dict[str, CameraSpec]) -> None:
    for name, cam in cameras.items():
        if cam.intrinsics is None:
            raise CalibrationInputError(
                f"{rig_where}: camera '{name}' has no intrinsics. Add cameras.{name}.intrinsics "
                "(size [w, h], K 3x3, dist) to the rig file; image-level calibration needs them.")


def intrinsics_warnings(cameras: dict[str, CameraSpec], where: str) -> list[str]:
    """Warnings on intrinsics that look like a simulator's report rather than the images' own: a
    principal point exactly where Gazebo's camera plugin puts it (CameraIntrinsics.gazebo_centre)
    turns the solved camera by the angle of one pixel in each axis. One warning per image size."""
    by_size: dict[tuple, list[str]] = {}
    for name, cam in cameras.items():
        if cam.intrinsics is not None and cam.intrinsics.gazebo_centre() is not None:
            by_size.setdefault(cam.intrinsics.size, []).append(name)
    out = []
    for names in by_size.values():
        intr = cameras[names[0]].intrinsics
        (cx, cy), (gx, gy) = intr.K[:2, 2], intr.gazebo_centre()
        turn = max(np.degrees(np.hypot(1 / c.intrinsics.K[0, 0], 1 / c.intrinsics.K[1, 1]))
                   for c in (cameras[n] for n in names))
        which = ", ".join(f"'{n}'" for n in names)
        out.append(f"{where}: camera{'s' * (len(names) > 1)} {which}: the principal point ({cx:g}, {cy:g}) is exactly "
                   "((width+1)/2, (height+1)/2), what Gazebo's camera plugin reports; the images Gazebo renders are "
                   f"centred one pixel up and to the left, at ({gx:g}, {gy:g}) in OpenCV's convention, and with the "
                   f"given point a camera comes out turned by about {turn:.3f} deg. If these images come from Gazebo, "
                   f"set cx, cy of the intrinsics' K to {gx:g}, {gy:g} in the rig file (for a ROS 2 bag, the rig "
                   "file's intrinsics replace its camera info).")
    return out


def _no_board(where: str, rig_where, board: BoardSpec, images: list, min_corners: int) -> None:
    """Raise the error for input in which the board was never found, with the likely cause."""
    from hybrid_handeye.calibrate.detect import detect_board, diagnose_board

    found = [d.count for d in (detect_board(im, board) for im in images[:4] if im is not None) if d is not None]
    total = board.inner_corners[0] * board.inner_corners[1]
    if found and max(found) >= 4:
        why = (f"--min-corners {min_corners} is more than the board's {total} corners" if min_corners > total else
               f"the board is found, but with fewer corners (e.g. {max(found)} of {total})")
        raise CalibrationInputError(f"no view of {where} has {min_corners} board corners: {why}. Lower "
                                    "--min-corners, or capture views that show more of the board.")
    hint = diagnose_board(images[:4], board)
    raise CalibrationInputError(
        f"the board was not found (with >= {min_corners} corners) in any of {where}. "
        + (f"Likely cause: {hint}" if hint else
           f"Check the board in {rig_where} (type, squares, dictionary, legacy_pattern) against the printed board, "
           "and that the images show it."))


# ---------------------------------------------------------------------------------------------- mcap
def load_recording(path: str | Path, options: LoadOptions | None = None, progress=None) -> Dataset:
    from hybrid_handeye.recordings.reader import open_recording

    opts = options or LoadOptions()
    path = Path(path)
    with open_recording(path) as r:
        held = set() if opts.use_validation_samples else validation_samples(r.events())
        samples = (s for s in r.iter_samples(load_images=not opts.use_recorded_detections) if s.index not in held)
        try:
            ds = dataset_from_session(r.meta, samples,
                                      str(path), opts, image_loader=_mcap_image_loader(r), progress=progress)
        except NoSamplesError:
            if r.complete and not r.damaged:
                raise
            how = ("is damaged inside (disk, copy or transfer)" if r.damaged else
                   "is cut off: it ends before its writer finished it (crash, kill, power loss or a partial copy)")
            raise CalibrationInputError(
                f"recording {path} {how}, and no complete sample comes before the damage, so there is nothing to "
                f"solve. `handeye recover {path} OUT.mcap` writes a finished copy of whatever was committed (and "
                "says what it kept); use another copy of the file if you have one, or record the session "
                "again.") from None
        # a recording cut off mid-way reads as its committed prefix; the reader says so
        ds.warnings = [f"{path}: {w}" for w in r.warnings] + ds.warnings
    return ds


def validation_samples(events) -> set[int]:
    """The sample numbers a session's validation moves took (``note`` events with
    ``validation_samples``, acquire/validation_moves.py): views the solve must not use."""
    out: set[int] = set()
    for e in events:
        if e.kind == "note" and isinstance(e.data, dict):
            out.update(int(i) for i in e.data.get("validation_samples") or [])
    return out


def _mcap_image_loader(rec) -> Callable:
    """Loads one view's image on demand (the report draws a few worst views) from the opened
    recording ``rec``: its cached pass indexes the views without their images, then each image
    is read through the reader's chunk index instead of a pass over the whole recording."""
    index: dict[tuple[int, str], object] = {}

    def load(view: View):
        from dataclasses import replace as _replace

        if not index:
            for s in rec.samples(load_images=False):
                for cam, cv in s.views.items():
                    index[(s.index, cam)] = cv
        cv = index.get((view.sample, view.camera))
        data = rec.load_image(cv) if cv is not None else None
        return None if data is None else _replace(cv, image=data).decode_image()

    return load


def session_cameras(meta) -> tuple[Rig, dict[str, CameraSpec]]:
    """The rig of a recording, with each camera's intrinsics as recorded (device-read values
    override the rig file's)."""
    rig = parse_rig(meta.rig_yaml)
    cams = {}
    for name, spec in rig.cameras.items():
        rec = (meta.cameras or {}).get(name) or {}
        intr = spec.intrinsics
        if rec.get("intrinsics"):
            intr = parse_intrinsics(rec["intrinsics"], f"recording camera '{name}'")
        cams[name] = replace(spec, intrinsics=intr)
    for name, rec in (meta.cameras or {}).items():
        if name not in cams and rec.get("intrinsics") and rec.get("mount") in ("wrist", "fixed"):
            cams[name] = CameraSpec(name=name, mount=rec["mount"], driver=str(rec.get("driver", "")),
                                    intrinsics=parse_intrinsics(rec["intrinsics"], f"recording camera '{name}'"))
    return rig, cams


def dataset_from_session(meta, samples, source: str = "", options: LoadOptions | None = None,
                         image_loader: Callable | None = None, progress=None) -> Dataset:
    """Build a dataset from a session's metadata and an iterable of :class:`recordings.model.Sample`.

    By default the board is re-detected in every stored image (``detector_params``); views
    without a stored image, or every view with ``use_recorded_detections``, use the detection
    the recording holds. Views the acquisition rejected as blurred or with a high PnP
    reprojection error are left out unless ``use_rejected_views``.
    """
    opts = options or LoadOptions()
    cache = _cache(source, opts) if source and Path(source).is_file() else None
    rig, cams = session_cameras(meta)
    _check_intrinsics(f"recording {source}", cams)
    got = _SessionViews(rig, cams, source, opts, cache, progress)
    for smp in samples:
        got.take(smp)
    got.flush()
    warnings: list[str] = []
    if cache is not None:
        cache.save()
        warnings += cache.notes
    views = _consistent(got.views, cams, rig.board, warnings)
    warnings += intrinsics_warnings(cams, f"recording {source}")
    warnings += refused_warnings([w for w, _ in got.refused], [r for _, r in got.refused])
    if not got.table:
        raise NoSamplesError(f"recording {source} holds no samples; record a session with "
                             "'handeye acquire' first.")
    if not views and got.examples:
        got.no_board()
    primary = got.detection_warnings(warnings)
    warnings += got.left_out_warnings()
    not_seen = {c: len(got.table) - sum(1 for v in views if v.camera == c) for c in cams}
    return Dataset(board=rig.board, cameras=cams, views=views, samples=got.table, source=source, not_seen=not_seen,
                   warnings=warnings, image_loader=image_loader, primary_detector=primary, joints=got.joints,
                   robot={**dict(getattr(meta, "robot", None) or {}), "rig": dict(rig.robot)})


class _SessionViews:
    """A recording's samples read into views: each stored image queued and re-detected CHUNK at a
    time (or the recorded detection taken), with what was left out and why."""

    def __init__(self, rig: Rig, cams: dict[str, CameraSpec], source: str, opts: LoadOptions, cache, progress):
        self.rig, self.cams, self.source, self.opts, self.cache = rig, cams, source, opts, cache
        self.tick = _ticker(progress, None)
        self.views: list[View] = []
        self.table: dict[int, tuple[int, np.ndarray]] = {}
        self.joints: dict[int, np.ndarray] = {}
        self.pending: list[tuple[str, int, int, np.ndarray, bytes]] = []
        self.fallback = self.rejected = 0
        self.examples: dict[str, bytes] = {}  # one stored image per camera, to say why the board was never found
        self.undecodable: list[str] = []
        self.detected: list = []  # every re-detection, for detection_warnings
        self.refused: list[tuple[tuple[str, int], object]] = []

    def take(self, smp) -> None:
        opts = self.opts
        A = np.asarray(smp.T_base_tcp, dtype=float)
        s, g = int(smp.index), int(smp.group)
        self.table[s] = (g, A)
        self.joints[s] = np.asarray(smp.joints, dtype=float)
        for cam, cv in smp.views.items():
            if cam not in self.cams:
                continue
            if not opts.use_rejected_views and not cv.accepted and cv.reject_reason in ("blur", "high_reprojection"):
                self.rejected += 1
                continue
            if not opts.use_recorded_detections and cv.image is not None:
                self.examples.setdefault(cam, cv.image)
                self.pending.append((cam, g, s, A, cv.image))
                if len(self.pending) >= CHUNK:
                    self.flush()
                continue
            if not opts.use_recorded_detections:
                self.fallback += 1
            _add(self.views, cam, g, s, A, cv.detection, opts.min_corners)

    def size_check(self, cam: str, s: int, size) -> None:
        w, h = self.cams[cam].intrinsics.size
        if tuple(size) != (w, h):
            raise CalibrationInputError(
                f"recording {self.source}: the images of camera '{cam}' are {size[0]}x{size[1]} pixels (sample "
                f"{s}) but its intrinsics are for {w}x{h}; the intrinsics do not belong to these images. Record "
                f"with the camera's calibrated resolution, or fix cameras.{cam}.intrinsics in the rig file.")

    def decode(self, item):
        import cv2

        cam, s, data = item
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            self.size_check(cam, s, (img.shape[1], img.shape[0]))
        return img

    def flush(self) -> None:
        from hybrid_handeye.calibrate.detect_run import detect_all
        from hybrid_handeye.recordings.detection_cache import image_key

        if not self.pending:
            return
        results = detect_all([(p[0], p[2], p[4]) for p in self.pending], self.rig.board,
                             dict(self.opts.detector_params), workers=self.opts.workers, loader=self.decode,
                             on_done=self.tick, cache=self.cache, key=lambda item: image_key(item[2]))
        for (cam, g, s, A, _), r in zip(self.pending, results):
            if r.unreadable:
                self.undecodable.append(f"{cam}/sample {s}")
                continue
            self.size_check(cam, s, r.image_size)  # views the cache held were not decoded
            self.detected.append(r.detection)
            self.refused.append(((cam, s), r))
            _add(self.views, cam, g, s, A, r.detection, self.opts.min_corners)
        self.pending.clear()

    def no_board(self) -> None:
        import cv2

        source = self.source
        _no_board(f"the images of recording {source}", f"the recording's rig (rig_yaml of {source})", self.rig.board,
                  [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_GRAYSCALE) for b in self.examples.values()],
                  self.opts.min_corners)

    def detection_warnings(self, warnings: list[str]) -> str:
        """The re-detections' warnings added to ``warnings``; returns the primary detector's name."""
        from hybrid_handeye.calibrate.detect import BoardDetector, detection_warnings

        if not self.detected:
            return ""
        detector = BoardDetector(self.rig.board, dict(self.opts.detector_params))
        warnings += detection_warnings(self.detected, detector, f"recording {self.source}")
        return detector.primary

    def left_out_warnings(self) -> list[str]:
        out, bad = [], self.undecodable
        if bad:
            out.append(f"{len(bad)} stored image(s) of {self.source} cannot be decoded (damaged) and were left out: "
                       + ", ".join(bad[:10]) + (" ..." if len(bad) > 10 else ""))
        if self.rejected:
            out.append(f"{self.rejected} views the acquisition rejected (blur, high reprojection error) were left "
                       "out; use --use-rejected-views to include them.")
        if self.fallback:
            out.append(f"{self.fallback} views had no stored image; their recorded detections were used.")
        return out


def _consistent(views: list[View], cameras, board: BoardSpec, warnings: list[str]) -> list[View]:
    """The views that fit the arm's motion (calibrate.view_consistency); the others are said in ``warnings``."""
    from hybrid_handeye.calibrate.view_consistency import check_views, consistency_warnings

    c = check_views(views, dict(cameras), board)
    warnings += consistency_warnings(c)
    return c.views


def _cache(input_path, opts: LoadOptions):
    from hybrid_handeye.recordings.detection_cache import DetectionCache

    return DetectionCache(input_path) if opts.detection_cache else None


def refused_warnings(where: list[tuple[str, int]], results: list) -> list[str]:
    """Per camera, the views dropped because the grid a detector found was not the board."""
    by: dict[str, list[tuple[int, str]]] = {}
    for (cam, s), r in zip(where, results):
        if r.detection is None and r.refused:
            by.setdefault(cam, []).append((s, r.refused))
    return [f"camera '{cam}': {len(items)} view(s) dropped because the grid found is not the board (samples "
            f"{', '.join(str(s) for s, _ in items[:10])}{' ...' if len(items) > 10 else ''}; e.g. sample "
            f"{items[0][0]}: {items[0][1]})." for cam, items in by.items()]


def _ticker(progress, total: int | None) -> Callable[[], None] | None:
    """``on_done`` for detect_views: counts the views detected on ``progress``."""
    if progress is None:
        return None
    done = [0]

    def tick() -> None:
        done[0] += 1
        progress.count("detecting the board", done[0], total, "views")

    return tick


def _add(views, cam, g, s, A, det, min_corners) -> None:
    if det is None or det.count < min_corners:
        return
    views.append(View(cam, g, s, A, np.asarray(det.corner_ids, dtype=int).reshape(-1),
                      np.asarray(det.corners_px, dtype=float).reshape(-1, 2), detector=det.detector))

"""A capture folder as calibration input (docs/CONTRACT.md): ``rig.yaml``, ``samples.csv`` and
``images/<camera>/<sample>.<ext>``, read into the :class:`calibrate.dataset.Dataset` a recording
gives: which images belong to which sample, the ones missing or damaged (named, all of them, before
any is detected), and every view's detection (cached beside the folder)."""

from __future__ import annotations

import re
from pathlib import Path

from hybrid_handeye.calibrate.dataset import (
    IMAGE_EXTS,
    Dataset,
    LoadOptions,
    View,
    _cache,
    _check_intrinsics,
    _consistent,
    _no_board,
    _ticker,
    intrinsics_warnings,
    refused_warnings,
)
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.samples_csv import read_samples_csv
from hybrid_handeye.recordings.rig import load_rig


def load_capture_folder(folder: str | Path, options: LoadOptions | None = None, progress=None) -> Dataset:
    """A capture folder's views (``options.use_recorded_detections`` and ``use_rejected_views``
    do not apply: a folder holds only images)."""
    import cv2
    from hybrid_handeye.calibrate.detect import BoardDetector, detection_warnings
    from hybrid_handeye.calibrate.detect_run import detect_all
    from hybrid_handeye.recordings.detection_cache import image_key

    folder = Path(folder)
    rig_path = folder / "rig.yaml"
    if not rig_path.exists():
        raise CalibrationInputError(f"capture folder {folder} has no rig.yaml. Put the rig file (board, "
                                    "cameras with mount and intrinsics) in the folder as rig.yaml.")
    rig = load_rig(rig_path)
    _check_intrinsics(f"rig file {rig_path}", rig.cameras)
    table = read_samples_csv(folder / "samples.csv")
    samples = table.samples
    img_root = folder / "images"
    if not img_root.is_dir():
        raise CalibrationInputError(f"capture folder {folder} has no images/ directory. Put one image per "
                                    "camera per sample in images/<camera>/<sample>.png.")
    jobs = _image_jobs(img_root, rig, rig_path, samples)
    if not jobs:
        raise CalibrationInputError(f"{img_root} holds no images (.png, .jpg, .bmp) in camera folders "
                                    f"named after the rig's cameras ({', '.join(rig.cameras)}).")
    imaged = {j[1] for j in jobs}
    warnings = _folder_warnings(folder, rig, rig_path, samples, jobs, imaged)
    _refuse_damaged([(f, why) for f in (j[2] for j in jobs) if (why := image_damage(f))], img_root)

    def loader(path: Path):
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationInputError(f"image {path} cannot be read; replace it with a valid PNG, JPEG or BMP.")
        _size_check(rig, path, (img.shape[1], img.shape[0]))
        return img

    opts = options or LoadOptions()
    min_corners = opts.min_corners
    cache = _cache(folder, opts)
    results = detect_all([j[2] for j in jobs], rig.board, dict(opts.detector_params), workers=opts.workers,
                         loader=loader, on_done=_ticker(progress, len(jobs)), cache=cache,
                         key=lambda p: image_key(p.read_bytes()))
    for (_, _, f), r in zip(jobs, results):
        _size_check(rig, f, r.image_size)  # views the cache held were not loaded
    dets = [r.detection for r in results]
    if cache is not None:
        cache.save()
        warnings += cache.notes
    detector = BoardDetector(rig.board, dict(opts.detector_params))
    warnings += detection_warnings(dets, detector, str(img_root))
    warnings += refused_warnings([(cam, s) for cam, s, _ in jobs], results)
    views = []
    for (cam, s, f), det in zip(jobs, dets):
        g, A = samples[s]
        if det is None or det.count < min_corners:
            continue
        views.append(View(cam, g, s, A, det.corner_ids, det.corners_px, image_ref=str(f), detector=det.detector))
    views = _consistent(views, rig.cameras, rig.board, warnings)
    warnings += intrinsics_warnings(rig.cameras, f"rig file {rig_path}")
    if not views:
        firsts = {}
        for cam, _, f in jobs:
            firsts.setdefault(cam, f)
        _no_board(f"the images of {img_root}", rig_path, rig.board, [loader(f) for f in firsts.values()],
                  min_corners)
    not_seen = {c: len(samples) - sum(1 for v in views if v.camera == c) for c in rig.cameras}

    def image_loader(view: View):
        return cv2.imread(view.image_ref, cv2.IMREAD_COLOR) if view.image_ref else None

    # the arm as the folder's rig file states it (model, tcp offset, kinematic accuracy), for the
    # kinematic model when samples.csv carries the joints
    robot = {"model": rig.robot.get("model") or "", "tcp_offset": rig.robot.get("tcp_offset"), "rig": dict(rig.robot)}
    return Dataset(board=rig.board, cameras=dict(rig.cameras), views=views, samples=samples, source=str(folder),
                   not_seen=not_seen, warnings=warnings, image_loader=image_loader, primary_detector=detector.primary,
                   joints={s: q for s, q in table.joints.items() if s in imaged}, robot=robot)


def _folder_warnings(folder: Path, rig, rig_path: Path, samples, jobs, imaged: set[int]) -> list[str]:
    """A camera of the rig without images, samples without any image, and missing images."""
    img_root = folder / "images"
    warnings = []
    for cam in rig.cameras:
        if not any(j[0] == cam for j in jobs):
            warnings.append(f"camera '{cam}' of {rig_path} has no images in {img_root / cam}; it is not calibrated "
                            "(name the folder after the camera, or remove the camera from the rig file).")
    orphans = sorted(set(samples) - imaged)
    if orphans:
        warnings.append(f"{len(orphans)} sample(s) of {folder / 'samples.csv'} have no image in any camera (sample "
                        f"{_some(orphans)}); they are not used.")
    return warnings + _missing_images(jobs, imaged, img_root)


def _size_check(rig, path: Path, size) -> None:
    cam = path.parent.name
    w, h = rig.cameras[cam].intrinsics.size
    if tuple(size) != (w, h):
        raise CalibrationInputError(
            f"image {path} is {size[0]}x{size[1]} pixels but camera '{cam}' has intrinsics for "
            f"{w}x{h}; use images at the calibrated resolution or fix cameras.{cam}.intrinsics.size.")


def _image_jobs(img_root: Path, rig, rig_path: Path, samples) -> list[tuple[str, int, Path]]:
    """``(camera, sample, image file)`` of every image in the folder's camera folders, checked
    against the rig's cameras and samples.csv."""
    jobs: list[tuple[str, int, Path]] = []
    for sub in sorted(img_root.iterdir()):
        if not sub.is_dir() or sub.name.startswith("."):  # hidden: .thumbs, .DS_Store, editor folders
            continue
        if sub.name not in rig.cameras:
            raise CalibrationInputError(
                f"{sub} is not a camera of {rig_path} (cameras: {', '.join(rig.cameras)}). Rename the "
                "folder to the camera's name in the rig file, or add the camera to the rig file.")
        seen: dict[int, Path] = {}
        for f in sorted(sub.iterdir()):
            # hidden files (macOS copies leave ._0001.png resource forks next to the images) are not images
            if f.suffix.lower() not in IMAGE_EXTS or not f.is_file() or f.name.startswith("."):
                continue
            if not re.fullmatch(r"\d+", f.stem):
                raise CalibrationInputError(
                    f"image {f} is not named after a sample number. Name images <sample>.png "
                    "(e.g. 7.png or 0007.png) with the sample numbers of samples.csv.")
            s = int(f.stem)
            if s in seen:
                raise CalibrationInputError(f"images {seen[s]} and {f} both claim sample {s}; keep one.")
            if s not in samples:
                raise CalibrationInputError(f"image {f} is for sample {s}, which samples.csv does not list; "
                                            "add the sample's row to samples.csv or remove the image.")
            seen[s] = f
            jobs.append((sub.name, s, f))
    return jobs


def _some(numbers: list[int], limit: int = 10) -> str:
    return ", ".join(str(n) for n in numbers[:limit]) + (" ..." if len(numbers) > limit else "")


def _missing_images(jobs: list[tuple[str, int, Path]], imaged: set[int], img_root: Path) -> list[str]:
    """A warning per camera that lacks the image of samples another camera has."""
    out = []
    for cam in sorted({j[0] for j in jobs}):
        missing = sorted(imaged - {s for c, s, _ in jobs if c == cam})
        if missing:
            out.append(f"{img_root / cam} has no image for {len(missing)} sample(s) the other cameras have (sample "
                       f"{_some(missing)}); those views are missing (deleted or never copied?).")
    return out


def image_damage(path: Path) -> str | None:
    """Why the PNG or JPEG file ``path`` is damaged (empty, or cut off before its end marker:
    OpenCV decodes a truncated JPEG without an error, the rest of it grey), or None."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            f.seek(max(0, size - 64))
            tail = f.read()
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if size == 0:
        return "is empty (0 bytes)"
    if head.startswith(b"\x89PNG\r\n\x1a\n") and b"IEND" not in tail:
        return f"is cut off ({size} bytes, no PNG end chunk)"
    if head.startswith(b"\xff\xd8\xff") and b"\xff\xd9" not in tail:
        return f"is cut off ({size} bytes, no JPEG end marker)"
    return None


def _refuse_damaged(damaged: list[tuple[Path, str]], img_root: Path) -> None:
    if damaged:
        named = "; ".join(f"{f.relative_to(img_root) if f.is_relative_to(img_root) else f} {why}"
                          for f, why in damaged[:10])
        more = f" and {len(damaged) - 10} more" if len(damaged) > 10 else ""
        raise CalibrationInputError(
            f"{len(damaged)} image(s) in {img_root} are damaged: {named}{more}. Copy them again from the camera's "
            "originals, or delete them (their views are then left out, with a warning).")

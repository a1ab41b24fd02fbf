"""The crash-safe recording writer (format: recordings/README.md).

Durability: every :meth:`RecordingWriter.write_sample` ends with ``Writer.flush()``, which closes
the MCAP chunk and hands it to the operating system, so a ``kill -9`` of the process loses at
most the sample in progress; the file is ``fsync``-ed at each group end and at close, so a power
cut loses at most the current group. A sample's views are written before the sample record that
commits them: the reader ignores views whose sample record never arrived.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hybrid_handeye.recordings import messages, schemas
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.recordings.model import CameraView, Event, Sample, SessionMeta, StaticTransform

IMAGE_FORMATS = messages.IMAGE_FORMATS
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
# The lossless images: deflate's run-length strategy after libpng's Average filter. A camera
# frame's sensor noise defeats deflate's long string matching, so zlib's levels pay for matches
# that are not there: on a 1280x720 render this is about 4x faster than level 3 and 10 % smaller
# (benchmarks/bench_png_level.py, docs/BENCHMARKS.md). An int png_compression is a plain zlib level.
PNG_COMPRESSION: int | None = None
CHUNK_SIZE = 8 * 1024 * 1024  # a sample normally fits in one chunk; flush() closes it anyway


def sniff_image_format(data: bytes) -> str | None:
    if data.startswith(PNG_MAGIC):
        return "png"
    if data.startswith(JPEG_MAGIC):
        return "jpeg"
    return None


def png_params(png_compression: int | None = PNG_COMPRESSION) -> list[int]:
    """OpenCV's PNG options: None the recordings' encoding (see :data:`PNG_COMPRESSION`), an int
    that zlib level with libpng's default filters."""
    import cv2

    if png_compression is not None:
        return [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # OpenCV 4.11+
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_AVG]
    return params


def encode_image(image: np.ndarray, image_format: str = "png", jpeg_quality: int = 95,
                 png_compression: int | None = PNG_COMPRESSION) -> bytes:
    """An HxW or HxWx3 (BGR) uint8/uint16 image as PNG (lossless) or JPEG bytes."""
    import cv2

    if image_format == "png":
        ok, buf = cv2.imencode(".png", image, png_params(png_compression))
    elif image_format == "jpeg":
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    else:
        raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.dtype} image of shape {image.shape} as {image_format}")
    return buf.tobytes()


def session_to_dict(meta: SessionMeta) -> dict:
    return dataclasses.asdict(meta)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path.parent if str(path.parent) else ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def ended_by(exc_type, exc) -> str:
    """The fault event's message when a session ends on an exception (one that says nothing, such
    as Ctrl-C's KeyboardInterrupt, is named for what happened)."""
    if issubclass(exc_type, KeyboardInterrupt):
        return "session interrupted (Ctrl-C or the operator stopped it); the samples before it are kept"
    if issubclass(exc_type, SystemExit):
        return "session ended: the program was asked to exit; the samples before it are kept"
    text = str(exc).strip()
    return f"session ended by {exc_type.__name__}: {text}"[:500] if text else \
        f"session ended by {exc_type.__name__} (no message); the samples before it are kept"


class RecordingWriter:
    """Writes one session to an MCAP file.

    ``image_format`` applies to images handed over as arrays (``CameraView.image`` an ndarray);
    encoded PNG/JPEG bytes are stored as they are. An existing file is never replaced unless
    ``overwrite=True``; to continue a recording use :meth:`resume`.
    """

    def __init__(self, path, meta: SessionMeta, image_format: str = "png", jpeg_quality: int = 95, *,
                 overwrite: bool = False, png_compression: int | None = PNG_COMPRESSION):
        self._setup(image_format, jpeg_quality, png_compression)
        self.path = Path(path)
        if self.path.is_dir():
            raise RecordingError(f"{self.path} is a directory; give a file name such as {self.path / 'session.mcap'}.")
        if self.path.exists() and not overwrite:
            raise RecordingError(f"recording {self.path} already exists and is never overwritten. Choose another "
                                 "output path, delete the old file, or continue it with --resume.")
        self._start(self.path, meta, "wb" if overwrite else "xb")

    # --- set-up ----------------------------------------------------------------------------------

    def _setup(self, image_format: str, jpeg_quality: int, png_compression: int | None) -> None:
        image_format = "jpeg" if image_format == "jpg" else image_format
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be 1..100, got {jpeg_quality}")
        self.image_format = image_format
        self.jpeg_quality = int(jpeg_quality)
        self.png_compression = None if png_compression is None else int(png_compression)
        self._closed = True
        self._file = None
        self.samples_written = 0
        self.last_sample_index: int | None = None
        self.current_group: int | None = None
        self.last_group: int | None = None

    def _start(self, file_path: Path, meta: SessionMeta, mode: str) -> None:
        from mcap.writer import CompressionType, Writer

        if not isinstance(meta, SessionMeta):
            raise TypeError("meta must be a recordings.model.SessionMeta")
        if not meta.cameras:
            raise ValueError("SessionMeta.cameras is empty: a session needs at least one camera")
        self.meta = dataclasses.replace(meta, format_version=schemas.FORMAT_VERSION)
        session_json = schemas.dumps(session_to_dict(self.meta)).decode("utf-8")
        if not file_path.parent.is_dir():
            raise RecordingError(f"cannot create recording {file_path}: the folder {file_path.parent} does not "
                                 "exist. Create it, or give an output path in an existing folder.")
        try:
            self._file = open(file_path, mode)  # noqa: SIM115 - closed in close()
        except FileExistsError:
            raise RecordingError(f"recording {file_path} already exists and is never overwritten. Choose another "
                                 "output path or delete the old file.") from None
        except OSError as exc:
            raise RecordingError(f"cannot create recording {file_path}: {exc.strerror}. Check that the folder "
                                 "is writable, or give another output path.") from None
        self._closed = False
        self._mcap = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._mcap.start(profile=schemas.PROFILE, library=schemas.library_string(self.meta.software_version))
        self._mcap.add_metadata(schemas.SESSION_METADATA, {
            "format_version": str(schemas.FORMAT_VERSION),
            "session": session_json,
        })
        sid = {name: self._mcap.register_schema(name, "jsonschema", schemas.schema_bytes(name))
               for name in schemas.SCHEMAS}

        def channel(topic, schema, **md):
            return self._mcap.register_channel(topic, "json", sid[schema], metadata={k: str(v) for k, v in md.items()})

        self._ch_sample = channel(schemas.TOPIC_SAMPLE, "handeye.Sample")
        self._ch_event = channel(schemas.TOPIC_EVENT, "handeye.Event")
        self._ch_tf = channel(schemas.TOPIC_TF, "foxglove.FrameTransform")
        self._ch_tf_static = channel(schemas.TOPIC_TF_STATIC, "foxglove.FrameTransform")
        self._ch_cam = {}
        for cam in self.meta.cameras:
            self._ch_cam[cam] = {
                "image": channel(schemas.camera_topic(cam, "image"), "foxglove.CompressedImage",
                                 camera=cam, kind="image"),
                "view": channel(schemas.camera_topic(cam, "view"), "handeye.CameraView", camera=cam, kind="view"),
                "corners": channel(schemas.camera_topic(cam, "corners"), "foxglove.ImageAnnotations",
                                   camera=cam, kind="corners"),
                "calibration": channel(schemas.camera_topic(cam, "calibration"), "foxglove.CameraCalibration",
                                       camera=cam, kind="calibration"),
            }
        t0 = int(self.meta.start_time_ns)
        for cam, info in self.meta.cameras.items():
            intr = (info or {}).get("intrinsics")
            if intr:
                self._add(self._ch_cam[cam]["calibration"], t0, messages.encode_camera_calibration(cam, t0, intr))
        self._mcap.flush()
        self._fsync()
        _fsync_dir(file_path)

    # --- context manager ---------------------------------------------------------------------------

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self._closed:
            try:
                self.write_event(Event("fault", time.time_ns(), group=self.current_group,
                                       message=ended_by(exc_type, exc),
                                       data={"exception": exc_type.__name__}))
            except Exception:
                pass
        self.close()

    # --- public API --------------------------------------------------------------------------------

    @property
    def next_sample_index(self) -> int:
        return 0 if self.last_sample_index is None else self.last_sample_index + 1

    @property
    def closed(self) -> bool:
        return self._closed

    def begin_group(self, group: int, host_time_ns: int | None = None, message: str = "") -> None:
        self.write_event(Event("group_start", host_time_ns or time.time_ns(), group=int(group), message=message))

    def end_group(self, group: int | None = None, host_time_ns: int | None = None, message: str = "") -> None:
        g = self.current_group if group is None else int(group)
        if g is None:
            raise ValueError("end_group: no group is open")
        self.write_event(Event("group_end", host_time_ns or time.time_ns(), group=g, message=message))

    def write_event(self, event: Event) -> None:
        self._check_open()
        if not isinstance(event.kind, str) or not event.kind or not all(c.islower() or c == "_" for c in event.kind):
            raise ValueError(f"event kind must be lower-case letters and '_', got {event.kind!r}")
        if event.kind in ("group_start", "group_end") and event.group is None:
            raise ValueError(f"a {event.kind} event needs its group")
        if event.kind == "group_start":
            if self.current_group is not None and self.current_group != event.group:
                self.end_group(self.current_group, host_time_ns=event.host_time_ns, message="next group began")
            self.current_group = int(event.group)
            self.last_group = self.current_group
        self._add(self._ch_event, int(event.host_time_ns), messages.encode_event(event))
        self._mcap.flush()
        if event.kind == "group_end":
            if self.current_group == event.group:
                self.current_group = None
            self._fsync()

    def write_sample(self, sample: Sample) -> dict[str, tuple[bytes, str]]:
        """Writes the sample's views (image, detection, board pose), its T_base_tcp on /tf and the
        sample record, then flushes: once this returns, the sample survives a kill of the process.
        Returns the image bytes written, ``{camera: (bytes, "png" | "jpeg")}``."""
        self._check_open()
        index, group = int(sample.index), int(sample.group)
        if index < 0 or group < 0:
            raise ValueError(f"sample index and group must be >= 0, got index {index}, group {group}")
        if self.last_sample_index is not None and index <= self.last_sample_index:
            raise ValueError(f"sample indices must increase: got {index} after {self.last_sample_index}")
        if self.current_group is None or self.current_group != group:
            self.begin_group(group, host_time_ns=int(sample.host_time_ns))
        record = messages.encode_sample(sample, list(sample.views))
        # encode everything before adding any message, so a bad view leaves nothing half-written
        prepared = self._prepare_views(sample)
        for v in prepared:
            ch = self._ch_cam[v.camera]
            if v.image is not None:
                self._add(ch["image"], v.time_ns, messages.encode_image(v.camera, v.time_ns, v.image, v.image_format))
            self._add(ch["view"], v.time_ns, v.view)
            self._add(ch["corners"], v.time_ns, v.corners)
            T_cam_board = sample.views[v.camera].T_cam_board
            if T_cam_board is not None:  # the board as this camera saw it
                self._add(self._ch_tf, v.time_ns,
                          messages.encode_transform(v.camera, f"{v.camera}_board", T_cam_board, v.time_ns))
        ts = int(sample.host_time_ns)
        self._add(self._ch_tf, ts, messages.encode_transform("base", "tcp", sample.T_base_tcp, ts))
        self._add(self._ch_sample, ts, record)
        self._mcap.flush()
        self.samples_written += 1
        self.last_sample_index = index
        return {v.camera: (v.image, v.image_format) for v in prepared if v.image is not None}

    def write_static_transforms(self, transforms, host_time_ns: int | None = None) -> None:
        """Adds transforms on /tf_static: ``{child: (parent, T_parent_child)}``, e.g.
        ``{"wrist": ("tcp", X), "fixed": ("base", Y)}``, or a list of StaticTransform. They are
        stamped with the session start (default) so Foxglove shows them over the whole session."""
        self._check_open()
        if isinstance(transforms, dict):
            items = [StaticTransform(parent, child, np.asarray(T, dtype=float),
                                     host_time_ns or int(self.meta.start_time_ns))
                     for child, (parent, T) in transforms.items()]
        else:
            items = list(transforms)
        for st in items:
            T = np.asarray(st.T_parent_child, dtype=float)
            schemas.pose_to_dict(T)  # validates shape and finiteness
            self._add(self._ch_tf_static, int(st.host_time_ns),
                      messages.encode_transform(st.parent, st.child, T, int(st.host_time_ns)))
        self._mcap.flush()

    def close(self) -> None:
        """Writes the MCAP summary and footer, fsyncs and closes. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
            _fsync_dir(self.path)

    @classmethod
    def resume(cls, path, image_format: str = "png", jpeg_quality: int = 95, *,
               png_compression: int | None = PNG_COMPRESSION) -> RecordingWriter:
        """Continues the recording at ``path`` (finished or not): its readable samples and events are
        copied into a new file next to it, which then replaces it, and writing goes on there. The
        original stays untouched until the copy is complete and on disk. A 'resume' event marks the
        seam. ``next_sample_index`` and ``last_group`` say where the session stood."""
        from hybrid_handeye.recordings.reader import open_recording

        path = Path(path)
        rec = open_recording(path)
        tmp = path.with_name(path.name + ".resume-tmp")
        w = cls.__new__(cls)
        w._setup(image_format, jpeg_quality, png_compression)
        w.path = tmp
        w._start(tmp, rec.meta, "wb")
        try:
            n, _, _ = _copy_items(rec, w, skip_static=())
        except BaseException:
            w._abandon()
            raise
        w._fsync()
        os.replace(tmp, path)
        w.path = path
        _fsync_dir(path)
        w.write_event(Event("resume", time.time_ns(), group=w.last_group,
                            message=f"resumed after {n} samples" + ("" if rec.complete else " (file was unfinished)"),
                            data={"samples_kept": n, "was_complete": rec.complete, "warnings": rec.warnings}))
        w.resumed_warnings = list(rec.warnings)
        return w

    # --- internals ---------------------------------------------------------------------------------

    def _prepare_views(self, sample: Sample) -> list[messages.EncodedView]:
        """Every view of ``sample`` encoded, in its order; the images side by side (the encoders
        release the GIL), the first error raised."""
        items = list(sample.views.items())
        if sum(isinstance(v.image, np.ndarray) for _, v in items) < 2:
            return [self._prepare_view(cam, view, sample) for cam, view in items]
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(items)) as pool:
            return list(pool.map(lambda item: self._prepare_view(item[0], item[1], sample), items))

    def _prepare_view(self, cam: str, view: CameraView, sample: Sample) -> messages.EncodedView:
        if cam not in self._ch_cam:
            raise ValueError(f"sample {sample.index}: camera {cam!r} is not one of the session's cameras "
                             f"({', '.join(self._ch_cam)})")
        if view.camera != cam:
            raise ValueError(f"sample {sample.index}: views[{cam!r}] holds a view of camera {view.camera!r}")
        image, image_format = view.image, view.image_format
        if isinstance(image, np.ndarray):
            image_format = self.image_format
            image = encode_image(image, image_format, self.jpeg_quality, self.png_compression)
        elif image is not None:
            image = bytes(image)
            image_format = sniff_image_format(image)
            if image_format is None:
                raise ValueError(f"sample {sample.index} camera {cam}: image bytes are neither PNG nor JPEG")
        return messages.encode_view(view, sample, image, image_format, self.image_format)

    def _add(self, channel_id: int, log_time: int, msg: dict) -> None:
        self._mcap.add_message(channel_id, log_time=int(log_time), data=schemas.dumps(msg), publish_time=int(log_time))

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recording {self.path} is closed")

    def _fsync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def _abandon(self) -> None:
        self._closed = True
        try:
            self._file.close()
        finally:
            try:
                os.unlink(self.path)
            except OSError:
                pass


# --- copying (recover, resume, adding calibrated transforms) -----------------------------------------

@dataclass
class CopyReport:
    samples: int
    groups: int
    events: int
    source_complete: bool
    warnings: list[str] = field(default_factory=list)
    source_damaged: bool = False  # finished by its writer but corrupted inside


def _copy_items(rec, w: RecordingWriter, skip_static) -> tuple[int, int, int]:
    """Copies every readable record; returns (samples, groups, events)."""
    n, groups, events = 0, set(), 0
    for item in rec.iter_records(load_images=True):
        if isinstance(item, Sample):
            w.write_sample(item)
            n += 1
            groups.add(item.group)
        elif isinstance(item, Event):
            w.write_event(item)
            events += 1
        elif isinstance(item, StaticTransform) and item.child not in skip_static:
            w.write_static_transforms([item])
    return n, len(groups), events


def copy_recording(src, dst, static_transforms: dict | None = None, *, overwrite: bool = False) -> CopyReport:
    """Streams the readable part of ``src`` into a new, finished recording ``dst`` (one sample in
    memory at a time). Repairs an unfinished file (``handeye recover``) and, with
    ``static_transforms={"wrist": ("tcp", X), "fixed": ("base", Y)}``, adds calibrated transforms
    on /tf_static (replacing any the source had for the same child frames)."""
    from hybrid_handeye.recordings.reader import open_recording

    src, dst = Path(src), Path(dst)
    rec = open_recording(src)
    if dst.exists() and (dst.resolve() == src.resolve() or os.path.samefile(dst, src)):  # also a hard link
        raise RecordingError(f"the output {dst} is the input; give a different output path.")
    if dst.is_dir():
        raise RecordingError(f"{dst} is a directory; give a file name such as {dst / src.name}.")
    if dst.exists() and not overwrite:
        raise RecordingError(f"{dst} already exists and is never overwritten. Give another output path, delete "
                             "the old file, or add --force to replace it.")
    # A replaced output is swapped in only once the copy is complete and on disk.
    target = dst.with_name(f".{dst.name}.copy-tmp") if dst.exists() else dst
    w = RecordingWriter(target, rec.meta, overwrite=target != dst)
    try:
        if static_transforms:
            w.write_static_transforms(static_transforms)
        n, groups, events = _copy_items(rec, w, skip_static=set(static_transforms or ()))
        w.close()
    except BaseException as exc:
        w._abandon()
        if isinstance(exc, OSError) and not isinstance(exc, FileNotFoundError):
            raise RecordingError(f"cannot write {dst}: {exc.strerror or exc}. Free some space or give an output "
                                 "path on another disk; the input was not changed.") from None
        raise
    if target != dst:
        os.replace(target, dst)
        _fsync_dir(dst)
    return CopyReport(samples=n, groups=groups, events=events, source_complete=rec.complete,
                      warnings=list(rec.warnings), source_damaged=rec.damaged)

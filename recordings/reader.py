"""The tolerant recording reader (format: recordings/README.md).

One sequential pass over the file's records serves finished and unfinished recordings alike:
a finished file ends with the MCAP footer (``Recording.complete``); a file whose writer died
ends early or in a cut record, and the reader returns every sample committed before that point
and says so in ``Recording.warnings``. Images are streamed: only the sample being assembled is
held in memory.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

from hybrid_handeye.input_file import open_file
from hybrid_handeye.recordings import messages, schemas
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.recordings.model import CameraView, Event, Sample, SessionMeta, StaticTransform

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECOVER_ADVICE = " `handeye recover IN OUT` writes a finished copy."  # ends the "stopped early" warnings
RECORD_SIZE_LIMIT = 1 << 30  # no record of ours comes near this; a larger length means a corrupt file
FIX_FOREIGN = ("handeye reads recordings made by `handeye acquire`; for other data give `handeye calibrate` "
               "a pose table (.csv) or a capture folder.")


def _without_images(s: Sample) -> Sample:
    views = {c: dataclasses.replace(v, image=None) for c, v in s.views.items()}
    return dataclasses.replace(s, views=views)


_SESSION_TYPES = {"format_version": int, "software_version": str, "rig_yaml": str, "board": dict,
                  "cameras": dict, "robot": dict, "start_time_ns": int}


def _session_problem(session) -> str | None:
    """Why the session metadata cannot be a SessionMeta (a missing or mistyped field), or None."""
    if not isinstance(session, dict):
        return f"the session is a JSON {type(session).__name__}, not an object"
    for key, typ in _SESSION_TYPES.items():
        if key not in session:
            return f"no '{key}'"
        v = session[key]
        if not isinstance(v, typ) or isinstance(v, bool):
            return f"'{key}' is {type(v).__name__}, not {typ.__name__}"
    if "extra" in session and not isinstance(session["extra"], dict):
        return "'extra' is not an object"
    for name, cam in session["cameras"].items():
        if not isinstance(cam, dict):
            return f"camera '{name}' is {type(cam).__name__}, not an object"
    return None


def open_recording(path) -> Recording:
    """Opens a recording and reads its session metadata (cheap); raises RecordingError for a
    missing, non-MCAP, foreign, newer-format or too-short file."""
    return Recording(path)


class _Pass:
    def __init__(self):
        self.complete = False
        self.warnings: list[str] = []
        self.finished = False
        self.damaged = False  # corrupted inside a file whose writer finished it (not a crash)


class EventList(list):
    """A list of events that can also be called (``rec.events`` and ``rec.events()`` agree)."""

    def __call__(self) -> list[Event]:
        return list(self)


class Recording:
    """An opened recording. Holds no file open between passes; usable as a context manager."""

    def __init__(self, path):
        self.path = Path(path)
        self._summary = None  # (samples without images, events, statics) after a full pass
        self._last_pass: _Pass | None = None
        self._read_head()

    # --- opening ---------------------------------------------------------------------------------

    def _fail(self, problem: str, fix: str) -> RecordingError:
        return RecordingError(f"recording {self.path}: {problem} {fix}")

    def _read_head(self) -> None:
        from mcap.records import Chunk, Header, Metadata
        from mcap.stream_reader import StreamReader

        f = open_file(self.path, f"recording {self.path}", "Give the path of an .mcap file written by `handeye "
                      "acquire` (a capture folder goes to `handeye calibrate` directly).", RecordingError,
                      directory="is a directory, not an .mcap file")
        with f:
            magic = f.read(len(MCAP_MAGIC))
            if magic != MCAP_MAGIC:
                if len(magic) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(magic):
                    raise self._fail("is empty or cut off before its first record (the writer stopped at "
                                     "once).", "Nothing can be recovered from it; record the session again.")
                raise self._fail("is not an MCAP file (it does not start with the MCAP magic bytes).",
                                 "Give a .mcap recording made by `handeye acquire`.")
            f.seek(0)
            reader = StreamReader(f, emit_chunks=True, record_size_limit=RECORD_SIZE_LIMIT)
            records = reader.records
            try:
                header = next(records)
            except Exception:
                raise self._fail("is cut off inside its MCAP header (the writer stopped at once).",
                                 "Nothing can be recovered from it; record the session again.") from None
            if not isinstance(header, Header):
                raise self._fail("is a damaged MCAP file (its first record is not a header).",
                                 "Use another copy of the recording.")
            self.library = header.library
            lib_version = schemas.format_version_from_library(header.library)
            if header.profile != schemas.PROFILE:
                who = f"names the writing library {header.library!r}" if header.library else "names no writing library"
                raise self._fail(f"is not a hybrid-handeye recording: its MCAP profile is {header.profile!r} (a "
                                 f"recording's is {schemas.PROFILE!r}) and its header {who}.", FIX_FOREIGN)
            if lib_version is not None and lib_version > schemas.FORMAT_VERSION:
                raise self._newer(lib_version)
            meta_record = None
            try:
                for rec in records:
                    if isinstance(rec, Metadata) and rec.name == schemas.SESSION_METADATA:
                        meta_record = rec
                        break
                    if isinstance(rec, Chunk):
                        break
            except Exception:
                meta_record = None
            if meta_record is None:
                raise self._fail("has no readable session metadata record (it was cut off right after it "
                                 "was created, or it is not a hybrid-handeye recording).",
                                 "Nothing can be recovered from it; record the session again.")
        try:
            version = int(meta_record.metadata["format_version"])
            session = json.loads(meta_record.metadata["session"])
        except (KeyError, ValueError, TypeError):
            raise self._fail("has a damaged session metadata record.", "Use another copy of the recording.") \
                from None
        if version > schemas.FORMAT_VERSION:
            raise self._newer(version)
        if version < 1:
            raise self._fail(f"declares format version {version}, which does not exist.",
                             "Use another copy of the recording.")
        self.format_version = version
        problem = _session_problem(session)
        if problem:
            raise self._fail(f"has damaged session metadata ({problem}).", "Use another copy of the recording.")
        names = {f.name for f in dataclasses.fields(SessionMeta)}
        self.meta = SessionMeta(**{k: v for k, v in session.items() if k in names})

    def _newer(self, version: int) -> RecordingError:
        return self._fail(f"uses recording format version {version}, newer than this handeye reads "
                          f"(up to {schemas.FORMAT_VERSION}).",
                          "Upgrade hybrid-handeye (pip install -U hybrid-handeye) to read it.")

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        return None

    # --- properties ------------------------------------------------------------------------------

    @property
    def cameras(self) -> list[str]:
        return list(self.meta.cameras)

    @property
    def complete(self) -> bool:
        """True when the writer finished the file (MCAP footer present and intact)."""
        return self._pass_info().complete

    @property
    def damaged(self) -> bool:
        """True when the file was finished by its writer but is corrupted inside (disk, copy)."""
        return self._pass_info().damaged

    @property
    def warnings(self) -> list[str]:
        return list(self._pass_info().warnings)

    @property
    def events(self) -> EventList:
        """Every event in file order (group markers, skip, retry, fault, resume, note). A list;
        ``rec.events()`` returns the same list."""
        return EventList(self._scan()[1])

    @property
    def static_transforms(self) -> dict[str, StaticTransform]:
        """The last /tf_static transform per child frame (e.g. calibrated wrist and fixed)."""
        return {st.child: st for st in self._scan()[2]}

    def groups(self) -> dict[int, list[int]]:
        """group -> the sample indices in it, in recording order."""
        out: dict[int, list[int]] = {}
        for s in self._scan()[0]:
            out.setdefault(s.group, []).append(s.index)
        return out

    def iter_samples(self, load_images: bool = True) -> Iterator[Sample]:
        for item in self.iter_records(load_images=load_images):
            if isinstance(item, Sample):
                yield item

    def samples(self, load_images: bool = True) -> list[Sample]:
        if not load_images:
            return list(self._scan()[0])
        return list(self.iter_samples(load_images=True))

    def load_image(self, view: CameraView) -> bytes | None:
        """The encoded image of one view (PNG/JPEG bytes), e.g. of a sample read with
        ``load_images=False``; None when the view has no image. A finished file is searched
        through its chunk index (only the chunk holding the image is read); an unfinished one
        sequentially."""
        if view.image is not None:
            return view.image
        topic = schemas.camera_topic(view.camera, "image")
        t = int(view.host_time_ns)
        if self.complete and not self.damaged:
            from mcap.reader import make_reader

            try:
                with open(self.path, "rb") as f:
                    for _, _, msg in make_reader(f).iter_messages(topics=[topic], starting_at=t,
                                                                  ending_before=t + 1, log_time_order=False):
                        return messages.decode_image(json.loads(msg.data))
                return None
            except Exception:  # a chunk the index points to is unreadable: the tolerant pass below
                pass
        for s in self.iter_samples(load_images=True):
            v = s.views.get(view.camera)
            if v is not None and v.host_time_ns == t:
                return v.image
        return None

    def _pass_info(self) -> _Pass:
        if self._last_pass is None or not self._last_pass.finished:
            self._scan()
        return self._last_pass

    def _scan(self):
        """(samples without images, events, static transforms), from one pass, cached."""
        if self._summary is None:
            for _ in self.iter_records(load_images=False):
                pass
        return self._summary

    # --- the pass --------------------------------------------------------------------------------

    def iter_records(self, load_images: bool = True) -> Iterator[Sample | Event | StaticTransform]:
        """Every committed sample, event and static transform in file order."""
        from mcap.exceptions import EndOfFile
        from mcap.records import Channel, DataEnd, Footer, Message
        from mcap.stream_reader import StreamReader

        state = _Pass()
        warn = state.warnings.append
        with open(self.path, "rb") as f:
            records = StreamReader(f, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT).records
            channels: dict[int, Channel] = {}
            images: dict[str, bytes | None] = {}
            pending: dict[int, dict[str, CameraView]] = {}
            last_index = None
            data_end = footer = False
            light: tuple[list, list, list] = ([], [], [])  # what _scan keeps: no images
            while True:
                start = f.tell()  # the stream reader reads records (whole chunks) straight from f
                try:
                    rec = next(records)
                except StopIteration:
                    state.complete = footer
                    break
                except EndOfFile:
                    warn(self._stopped_message("ends before the writer finished it", data_end))
                    break
                except Exception as exc:
                    resume_at = self._after_damage(start, f"({type(exc).__name__}: {exc})", data_end, state,
                                                   pending, images, channels)
                    if resume_at is None:
                        break
                    f.seek(resume_at)
                    records = StreamReader(f, skip_magic=True, validate_crcs=True,
                                           record_size_limit=RECORD_SIZE_LIMIT).records
                    continue
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, DataEnd):
                    data_end = True
                elif isinstance(rec, Footer):
                    footer = True
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        warn(f"a message on unknown channel {rec.channel_id} was found; reading stopped there "
                             "(the file is damaged). Run `handeye recover` to keep what was read.")
                        break
                    try:
                        item = self._decode(ch, rec, load_images, images, pending)
                    except (ValueError, KeyError, TypeError, IndexError) as exc:
                        warn(f"a damaged message on {ch.topic} was found ({type(exc).__name__}: {exc}); "
                             "reading stopped there. Run `handeye recover` to keep what was read.")
                        break
                    if item is None:
                        continue
                    if isinstance(item, Sample):
                        if last_index is not None and item.index <= last_index:
                            warn(f"sample {item.index} comes after sample {last_index}; it was skipped.")
                            continue
                        last_index = item.index
                        light[0].append(_without_images(item) if load_images else item)
                    else:
                        light[1 if isinstance(item, Event) else 2].append(item)
                    yield item
        if pending:
            lost = ", ".join(str(i) for i in sorted(pending))
            warn(f"sample {lost} was being written when the recording stopped; its partial data was dropped.")
        state.finished = True
        self._last_pass = state
        if self._summary is None:
            self._summary = light

    def _after_damage(self, start: int, why: str, data_end: bool, state: _Pass, pending: dict, images: dict,
                      channels: dict) -> int | None:
        """Where the pass goes on after the record at byte ``start`` failed to read (``why``), or
        None to stop; says so in ``state.warnings``. A file cut short stops there; a finished file
        corrupted later (disk, copy) goes on at the next intact chunk its index names, and only
        the damaged chunk's sample is lost (``pending`` and ``images`` are dropped, ``channels``
        completed from the summary)."""
        warn = state.warnings.append
        if not self._ends_intact():
            warn(self._stopped_message(f"has a damaged or cut record at byte {start} {why}", data_end))
            return None
        state.damaged = True
        resume_at, summary_channels = self._next_chunk_after(start)
        size = self.path.stat().st_size
        if resume_at is None:
            warn(f"the file is damaged at byte {start} of {size} {why}, but its end is intact: the "
                 "writer finished it and the file was corrupted later (disk, copy or transfer). The "
                 "samples before that point were read; use another copy of the recording if you have "
                 "one." + RECOVER_ADVICE)
            return None
        warn(f"the file is damaged in bytes {start}..{resume_at} of {size} {why}, but its end is "
             "intact: the writer finished it and the file was corrupted later (disk, copy or "
             "transfer). The sample(s) stored there are lost; reading went on after the damage. Use "
             "another copy of the recording if you have one." + RECOVER_ADVICE)
        if pending:
            warn(f"sample {', '.join(str(i) for i in sorted(pending))} lost its views in the damaged "
                 "bytes; it was dropped.")
        pending.clear()
        images.clear()
        channels.update(summary_channels)
        return resume_at

    def _stopped_message(self, what: str, data_end: bool) -> str:
        if data_end:
            return (f"the file {what}, after all its data (only the index at the end is missing); every sample "
                    "was read." + RECOVER_ADVICE)
        return (f"the file {what} (the writer stopped: crash, kill or power loss); the samples before that "
                "point were read." + RECOVER_ADVICE)

    def _next_chunk_after(self, offset: int) -> tuple[int | None, dict]:
        """``(start of the first indexed chunk after offset, channels)`` from the file's summary, or
        ``(None, {})`` when the summary is unreadable or no chunk follows."""
        from mcap.reader import SeekingReader

        try:
            with open(self.path, "rb") as f:
                summary = SeekingReader(f, record_size_limit=RECORD_SIZE_LIMIT).get_summary()
        except Exception:
            return None, {}
        if summary is None:
            return None, {}
        starts = sorted(ci.chunk_start_offset for ci in summary.chunk_indexes if ci.chunk_start_offset > offset)
        return (starts[0] if starts else None), dict(summary.channels)

    def _ends_intact(self) -> bool:
        """The file ends with the MCAP magic (the writer wrote its footer)."""
        try:
            with open(self.path, "rb") as f:
                f.seek(0, 2)
                if f.tell() < 2 * len(MCAP_MAGIC):
                    return False
                f.seek(-len(MCAP_MAGIC), 2)
                return f.read() == MCAP_MAGIC
        except OSError:
            return False

    def _decode(self, ch, rec, load_images, images, pending):
        topic = ch.topic
        kind = ch.metadata.get("kind")
        if kind == "image":
            if load_images:
                images[ch.metadata["camera"]] = messages.decode_image(json.loads(rec.data))
            else:
                images[ch.metadata["camera"]] = None
            return None
        if kind == "view":
            d = json.loads(rec.data)
            image = images.pop(d["camera"], None) if d["has_image"] else None
            index, view = messages.decode_view(d, image)
            pending.setdefault(index, {})[view.camera] = view
            return None
        if topic == schemas.TOPIC_SAMPLE:
            d = json.loads(rec.data)
            return messages.decode_sample(d, pending.pop(int(d["index"]), {}))
        if topic == schemas.TOPIC_EVENT:
            return messages.decode_event(json.loads(rec.data))
        if topic == schemas.TOPIC_TF_STATIC:
            return messages.decode_static_transform(json.loads(rec.data))
        return None  # /tf (the sample holds the pose), corners and calibration are for viewers

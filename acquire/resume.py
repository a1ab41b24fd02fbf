"""Before a session connects: a new recording's output path is checked, and a recording to
continue (``--resume``) is read and checked to come from the same rig. When a session stops
early, :func:`stopped` says what was kept and how to go on."""

from __future__ import annotations

import errno
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import SessionError, SessionStopped
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.recordings.model import Sample, SessionMeta
from hybrid_handeye.recordings.rig import Rig


@dataclass
class Resumed:
    """What a recording to continue holds: its complete groups, the next group id, the TCP pose
    the envelope is centred on, and its samples (images not loaded)."""

    done: set[int] = field(default_factory=set)
    next_group: int = 0
    T_start: np.ndarray | None = None
    samples: list[Sample] = field(default_factory=list)


def check_output(out: Path) -> None:
    """A new recording's path must be an ``.mcap`` file that does not exist, in a directory that
    does (a mistyped directory is not created): checked before any driver connects."""
    if out.is_dir():
        raise SessionError(f"--out {out} is a directory; give a file name such as {out / 'session.mcap'}.")
    if out.suffix.lower() != ".mcap":
        named = out.with_name(out.name + ".mcap")
        raise SessionError(f"--out {out} does not end in .mcap; a recording is an MCAP file, and 'handeye "
                           f"calibrate' and 'inspect' know it by that extension. Give --out {named}.")
    if out.exists() or out.is_symlink():
        raise SessionError(f"recording {out} already exists and is never overwritten. Choose another output "
                           f"path, delete the old file, or continue it with --resume {out}.")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise SessionError(f"the directory {parent} for --out {out} does not exist; create it first "
                           f"(mkdir -p {parent}) or choose another path.")


def read_resume(path: Path, rig: Rig, where: str) -> Resumed:
    """The recording at ``path``, which must have been made with ``rig``."""
    from hybrid_handeye.recordings.reader import open_recording

    rec = open_recording(path)
    check_same_rig(rec.meta, rig, path, where)
    done, seen = set(), []
    for ev in rec.events():
        if ev.group is not None:
            seen.append(int(ev.group))
        if ev.kind == "group_end" and (ev.data or {}).get("complete"):
            done.add(int(ev.group))
    samples = list(rec.iter_samples(load_images=False))
    seen += [int(s.group) for s in samples]
    start = (rec.meta.extra or {}).get("T_base_tcp_start")
    T_start = tf.T_from_pose6(np.asarray(start, float)) if start is not None else None
    return Resumed(done, (max(seen) + 1 if seen else 0), T_start, samples)


def check_same_rig(meta: SessionMeta, rig: Rig, path: Path, where: str) -> None:
    """A resumed recording must continue on the rig it was made with: the same board, cameras
    (names, mounts, drivers, given intrinsics, simulated poses) and robot. The session settings
    (plan, motion, capture, session, robot.sim) may change."""
    from hybrid_handeye.recordings.errors import RecordingError
    from hybrid_handeye.recordings.rig import parse_rig

    try:
        old = parse_rig(meta.rig_yaml)
    except RecordingError:
        old = None
    problems = []
    if set(meta.cameras) != set(rig.cameras):
        problems.append(f"cameras: the recording has {', '.join(sorted(meta.cameras))}, the rig file "
                        f"{', '.join(sorted(rig.cameras))}")
    if old is not None:
        problems += _rig_differences(old, rig)
    if problems:
        raise SessionError(f"recording {path} was made with another rig than {where} ("
                           + "; ".join(problems) + "). Resume with the rig file the recording was made "
                           "with (its copy is inside the recording: handeye inspect shows it), or start a "
                           "new recording with --out.")


def _rig_differences(old: Rig, rig: Rig) -> list[str]:
    problems = []
    if old.board.to_dict() != rig.board.to_dict():
        problems.append("board: its type, squares, square or marker length, dictionary or pattern differ")
    for name in sorted(set(old.cameras) & set(rig.cameras)):
        a, b = old.cameras[name], rig.cameras[name]
        pairs = [("mount", a.mount, b.mount), ("driver", a.driver, b.driver)]
        pairs += [(k, a.raw.get(k), b.raw.get(k)) for k in ("device_id", "device", "socket")]
        for key, x, y in pairs:
            if x != y:
                problems.append(f"cameras.{name}.{key}: {x} in the recording, {y} in the rig file")
        if a.intrinsics is not None and b.intrinsics is not None and not _same(
                a.intrinsics.to_dict(), b.intrinsics.to_dict()):
            problems.append(f"cameras.{name}.intrinsics differ")
        if (a.true_pose is None) != (b.true_pose is None) or (
                a.true_pose is not None and not np.allclose(a.true_pose, b.true_pose, atol=1e-9)):
            problems.append(f"cameras.{name}.true_pose differs")
    for key in ("driver", "host"):
        default = "sim" if key == "driver" else None
        x, y = old.robot.get(key, default), rig.robot.get(key, default)
        if x != y:
            problems.append(f"robot.{key}: {x} in the recording, {y} in the rig file")
    return problems


def _same(a: dict, b: dict) -> bool:
    """Two intrinsics mappings (size, K, dist) hold the same numbers."""
    if set(a) != set(b):
        return False
    for k in a:
        x, y = np.asarray(a[k], float).ravel(), np.asarray(b[k], float).ravel()
        if x.shape != y.shape or not np.allclose(x, y, rtol=0, atol=1e-12):
            return False
    return True


def resume_hint(path) -> str:
    """How ``handeye acquire`` continues the recording at ``path``."""
    return f"continue with --resume {path}"


def stopped(exc: BaseException, samples: int, path, progress: Callable[[str], None],
            hint: Callable[[object], str] = resume_hint) -> BaseException | None:
    """A session stopped by ``exc`` after ``samples`` samples went to ``path``: prints the
    interruption notice (Ctrl-C), or returns the error to raise instead of ``exc`` (a user error or
    a full disk that names the samples kept and ``hint(path)``); None: re-raise ``exc`` as it is."""
    if isinstance(exc, KeyboardInterrupt):
        by = f" by {exc}" if str(exc).startswith("SIG") else ""  # acquire.signals.Terminated names its signal
        progress(f"interrupted{by}: {samples} samples are safe in {path}; {hint(path)}")
        return None
    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
        return SessionError(f"the disk is full ({exc.filename or path}): the {samples} samples recorded before are "
                            f"safe in {path}. Free some space, then {hint(path)}.")
    if isinstance(exc, DriverError | SessionError) and samples and not getattr(exc, "says_how_to_continue", False):
        return SessionStopped(exc, samples, path, hint(path))
    return None

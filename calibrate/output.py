"""The output folder of ``handeye calibrate``: a result is never lost, never mixed with an older one.

A calibration's files (``calibration.yaml``, the report, its figures, the ROS / URDF / JSON
exports: :data:`OWNED`, the names this tool owns in an output folder) are written aside, into a
hidden staging folder inside the output folder (the same file system), and swapped in only when
all of them are written::

    with claim_output(out_dir):                 # one run at a time per folder (a lock with its pid)
        with staged_output(out_dir) as stage:
            write_calibration_yaml(result, stage)
            write_report(result, dataset, stage)

The command refuses a folder holding an earlier result unless ``--force``
(:func:`refuse_earlier_result`). On success the files of the older result leave the folder
first (also those the new result does not write: a ``--no-report`` run removes the old report
and exports, which would describe the older result; the command says so before it starts),
then the new files move in by ``os.replace``. The files of a result are the ones its manifest
(:data:`MANIFEST`) lists, so a file of the user's own, also one inside ``report_files/``, is
never touched; a result written before manifests existed owns the top-level names of
:data:`OWNED` and the figures (``*.png``) in ``report_files/``. On an error or Ctrl-C before
the swap the staging folder is removed and the folder holds the older result, whole.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from hybrid_handeye.calibrate.export import EXPORT_FILES
from hybrid_handeye.calibrate.export_ros2 import KINEMATICS_FILE
from hybrid_handeye.calibrate.report_html import REPORT_FILES
from hybrid_handeye.recordings.calibration_file import CALIBRATION_FILE

OWNED = (CALIBRATION_FILE, "report.html", "report.md", REPORT_FILES, *EXPORT_FILES, KINEMATICS_FILE)
STAGE_PREFIX = ".handeye-partial-"
MANIFEST = ".handeye-result"  # the relative paths of the files the last result wrote, one a line
LOCK = ".handeye-lock"  # the pid of the run writing into the folder
_held = threading.local()  # the locks this thread holds: a nested claim (demo -> calibrate_path) passes


def earlier_result(out_dir: str | Path) -> list[str]:
    """The names of an earlier result's files in ``out_dir`` (top level; empty when none)."""
    out = Path(out_dir)
    if not out.is_dir():
        return []
    return sorted({p.split("/")[0] for p in _owned_files(out)})


def refuse_earlier_result(out_dir: str | Path, force: bool, *, error=None, command: str = "calibrate") -> None:
    """Raise ``error`` (default CalibrationInputError) when ``out_dir`` holds an earlier result and
    ``force`` is not set: a result is never overwritten without being asked to."""
    earlier = earlier_result(out_dir)
    if earlier and not force:
        if error is None:
            from hybrid_handeye.calibrate.errors import CalibrationInputError as error
        out = Path(out_dir)
        raise error(f"--out {out} already holds an earlier result ({', '.join(earlier)}), which is never "
                    f"overwritten without asking: give a new folder (--out {out.name}_2) or add --force to replace "
                    "it (files of your own in that folder are left alone).")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _read_pid(lock: Path) -> int | None:
    try:
        return int(lock.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


@contextlib.contextmanager
def claim_output(out_dir: str | Path, *, error=None) -> Iterator[Path]:
    """Hold ``out_dir`` for this run: a lock file with this process's pid, so a second run into
    the same folder is refused (``error``, default CalibrationInputError) instead of mixing its
    files with this one's. A lock whose process is gone (a killed run) is taken over. The folder
    is created here; if the run leaves it empty it is removed again (with the parents it made)."""
    out = Path(out_dir)
    lock = (out / LOCK).absolute()
    held = getattr(_held, "locks", None)
    if held is None:
        held = _held.locks = set()
    if lock in held:  # this thread already holds it (the demo around calibrate_path)
        yield out
        return
    created = [p for p in (out, *out.parents) if not p.exists()]  # innermost first
    out.mkdir(parents=True, exist_ok=True)
    _take(lock, out, error)
    held.add(lock)
    try:
        yield out
    finally:
        held.discard(lock)
        with contextlib.suppress(OSError):
            if _read_pid(lock) == os.getpid():
                lock.unlink()
        for folder in created:  # only those left empty: nothing was written
            try:
                folder.rmdir()
            except OSError:
                break


def _take(lock: Path, out: Path, error) -> None:
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            pid = _read_pid(lock)
            if pid is not None and _pid_alive(pid):
                if error is None:
                    from hybrid_handeye.calibrate.errors import CalibrationInputError as error
                who = "another thread of this process" if pid == os.getpid() else f"process {pid}"
                raise error(f"--out {out} is in use: another handeye run ({who}) is writing its result there "
                            f"(lock file {lock}). Wait for it to finish, or give another --out folder. If no "
                            f"such run exists, remove {lock}.") from None
            with contextlib.suppress(FileNotFoundError):  # a killed run's lock: take it over
                lock.unlink()
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        return
    raise (error or OSError)(f"--out {out}: could not take the lock file {lock}; remove it and retry.")


@contextlib.contextmanager
def staged_output(out_dir: str | Path) -> Iterator[Path]:
    """A staging folder to write a calibration's files into; published into ``out_dir`` when the
    block ends without an exception, dropped otherwise (see the module docstring)."""
    out = Path(out_dir)
    with claim_output(out):
        stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=out))
        try:
            yield stage
            publish(stage, out)
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def drop_report(stage: Path) -> None:
    """Remove what a failed report left in ``stage``: the result then goes out without one."""
    for name in OWNED:
        if name != CALIBRATION_FILE:
            _remove(Path(stage) / name)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _files(root: Path) -> list[str]:
    """Every file under ``root`` as a relative POSIX path."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() or p.is_symlink())


def _owned_files(out: Path) -> list[str]:
    """The files of the result in ``out``: its manifest's, or (a result older than manifests) the
    owned top-level names and the figures in ``report_files/``."""
    manifest = out / MANIFEST
    if manifest.is_file():
        listed = [line.strip() for line in manifest.read_text(encoding="utf-8").splitlines() if line.strip()]
        return [n for n in listed if (out / n).is_file() or (out / n).is_symlink()]
    found = [n for n in OWNED if n != REPORT_FILES and ((out / n).is_file() or (out / n).is_symlink())]
    figures = out / REPORT_FILES
    if figures.is_dir():
        found += [f"{REPORT_FILES}/{p.name}" for p in sorted(figures.glob("*.png")) if p.is_file()]
    return found


def publish(stage: Path, out: Path) -> None:
    """Swap the files in ``stage`` in for the files of the older result in ``out``, write the new
    manifest, and clear what a killed run left staged."""
    new = _files(stage)
    unknown = sorted({n.split("/")[0] for n in new} - set(OWNED))
    if unknown:
        raise ValueError(f"staged output holds files the tool does not own: {', '.join(unknown)}")
    old = stage / ".old"
    old.mkdir()
    moved: list[str] = []
    try:
        for name in _owned_files(out):  # the older result leaves first: never one old file beside a new one
            (old / name).parent.mkdir(parents=True, exist_ok=True)
            os.replace(out / name, old / name)
            moved.append(name)
        for name in new:
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            os.replace(stage / name, out / name)
    except BaseException:  # the swap failed half way: the older result goes back
        for name in new:
            if (out / name).exists() and not (stage / name).exists():
                os.replace(out / name, stage / name)
        for name in moved:
            os.replace(old / name, out / name)
        raise
    figures = out / REPORT_FILES
    if figures.is_dir() and not any(figures.iterdir()):
        figures.rmdir()
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text("".join(n + "\n" for n in new), encoding="utf-8")
    os.replace(tmp, out / MANIFEST)
    for leftover in out.glob(STAGE_PREFIX + "*"):  # under the lock: only a killed run's
        if leftover != stage:
            _remove(leftover)


__all__ = ["CALIBRATION_FILE", "LOCK", "MANIFEST", "OWNED", "STAGE_PREFIX", "claim_output", "drop_report",
           "earlier_result", "publish", "refuse_earlier_result", "staged_output"]

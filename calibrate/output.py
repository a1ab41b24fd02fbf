"""The output folder of ``handeye calibrate``: a finished result is never mixed with an older one.

A calibration's files (``calibration.yaml``, the report, its figures, the ROS / URDF / JSON
exports: :data:`OWNED`, the names this tool owns in an output folder) are written aside, into a
hidden staging folder inside the output folder (the same file system), and swapped in only when
all of them are written::

    with staged_output(out_dir) as stage:
        write_calibration_yaml(result, stage)
        write_report(result, dataset, stage)

On success every owned name of the older result leaves the folder first (also those the new
result does not write: a ``--no-report`` run removes the old report and exports), then the new
files move in by ``os.replace``. On an error or Ctrl-C before that the staging folder is removed
and the folder holds the older result, whole. Other files in the folder (a recording, the rig
file) are never touched.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from hybrid_handeye.calibrate.export import EXPORT_FILES
from hybrid_handeye.calibrate.export_ros2 import KINEMATICS_FILE
from hybrid_handeye.calibrate.report_html import REPORT_FILES
from hybrid_handeye.recordings.calibration_file import CALIBRATION_FILE

OWNED = (CALIBRATION_FILE, "report.html", "report.md", REPORT_FILES, *EXPORT_FILES, KINEMATICS_FILE)
STAGE_PREFIX = ".handeye-partial-"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextlib.contextmanager
def staged_output(out_dir: str | Path) -> Iterator[Path]:
    """A staging folder to write a calibration's files into; published into ``out_dir`` when the
    block ends without an exception, dropped otherwise (see the module docstring)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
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


def publish(stage: Path, out: Path) -> None:
    """Swap the files in ``stage`` in for the owned files of ``out`` (and clear what a killed run
    left staged)."""
    unknown = sorted(p.name for p in stage.iterdir() if p.name not in OWNED)
    if unknown:
        raise ValueError(f"staged output holds files the tool does not own: {', '.join(unknown)}")
    old = stage / ".old"
    old.mkdir()
    for name in OWNED:  # the older result leaves first: never one old file beside a new one
        if (out / name).exists() or (out / name).is_symlink():
            os.replace(out / name, old / name)
    for name in OWNED:
        if (stage / name).exists():
            os.replace(stage / name, out / name)
    for leftover in out.glob(STAGE_PREFIX + "*"):
        if leftover != stage:
            _remove(leftover)


__all__ = ["CALIBRATION_FILE", "OWNED", "STAGE_PREFIX", "drop_report", "publish", "staged_output"]

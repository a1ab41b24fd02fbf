"""The calibration report a person reads: ``DIR/report.html`` (self-contained, figures embedded)
and ``DIR/report.md`` with the figures beside it in ``DIR/report_files/``, plus the exports
of :mod:`calibrate.export` (ROS 2 static transforms, URDF/xacro, JSON).

Two entry points:

- :func:`write_report` ``(result, dataset, out_dir, truth=None)``: image level (every view
  reprojected through the result);
- :func:`write_pose_report` ``(result, data, out_dir, truth=None)``: pose level (a pose table,
  no pixels): the AXB = YC residual of every sample, per group, the rig picture.

What the report says is computed in :mod:`calibrate.report_data` (from the solver's typed
record, ``result.record``), written out by :mod:`calibrate.report_html`, with the figures of
:mod:`calibrate.report_figures` (SVG charts the browser draws, JPEG view drawings).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from hybrid_handeye.calibrate.report_data import (
    ReportData,
    group_remarks,
    report_data_from_dataset,
    report_data_from_poses,
)
from hybrid_handeye.calibrate.report_html import render_report
from hybrid_handeye.calibrate.result import CalibrationResult


def prepare(result: CalibrationResult, dataset, truth=None) -> ReportData:
    """The image-level report data of ``result`` on ``dataset``, with the result finished: its
    derived warnings (views with large residuals, groups that stand out) and its verdict added
    (:func:`finish`). Called before calibration.yaml is written, so the terminal, the file and the
    report list the same warnings."""
    data = report_data_from_dataset(result, dataset, truth)
    finish(data, list(dataset.cameras))
    return data


def prepare_poses(result: CalibrationResult, data, truth=None, source: str = "") -> ReportData:
    """:func:`prepare` for a pose-level result on a :class:`calibrate.posedata.PoseData`."""
    rd = report_data_from_poses(result, data, truth, source=source)
    finish(rd)
    return rd


def finish(data: ReportData, cameras=None) -> None:
    """Add to ``data.result`` the warnings its figures give (calibrate.verdict.result_warnings and
    the groups that stand out) and its verdict (idempotent)."""
    from hybrid_handeye.calibrate.verdict import finish as finish_result

    result = data.result
    result.warnings.extend(w for w in group_remarks(data) if w not in result.warnings)
    finish_result(result, cameras)


def write_report(result: CalibrationResult, dataset, out_dir: str | Path, truth=None, *,
                 exports: bool = True, frames: Mapping[str, str] | None = None,
                 data: ReportData | None = None) -> Path:
    """Image-level report of ``result`` on ``dataset`` into ``out_dir``; returns ``report.html``
    (``data``: what :func:`prepare` gave, to not compute it twice)."""
    return _finish(data or prepare(result, dataset, truth), out_dir, exports, frames)


def write_pose_report(result: CalibrationResult, data, out_dir: str | Path, truth=None, *,
                      exports: bool = True, frames: Mapping[str, str] | None = None,
                      source: str = "") -> Path:
    """Pose-level report (a pose table: no pixels) of ``result`` on a
    :class:`calibrate.posedata.PoseData`; returns ``report.html``."""
    return _finish(prepare_poses(result, data, truth, source=source), out_dir, exports, frames)


def _finish(data: ReportData, out_dir, exports: bool, frames) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    export_files: list[str] = []
    if exports:
        from hybrid_handeye.calibrate.export import write_exports

        export_files = list(write_exports(data.result, out, frames))
    return render_report(data, out, export_files)

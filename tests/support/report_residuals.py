"""The check that a report's residuals are the solve's own: every per-camera and per-view figure
of the report (its data, its Markdown) equals the bundle's and what calibration.yaml carries.
Shared by the walkthrough, the shipped recording and the emulated UR session's tests."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml


def assert_report_is_the_solves(result, dataset, cal_dir: Path):
    """``result`` solved from ``dataset`` and written to ``cal_dir`` (calibration.yaml, report.md):
    the report's per-camera RMS is the bundle's and calibration.yaml's, its RMS over every used
    view the solver's final RMS, and every view's RMS (the report's data, the worst views it draws)
    the one the solver reports and calibration.yaml lists. Returns the report's data."""
    from hybrid_handeye.calibrate import report_data
    from hybrid_handeye.recordings.model import group_number

    saved = yaml.safe_load((Path(cal_dir) / "calibration.yaml").read_text())
    md = (Path(cal_dir) / "report.md").read_text()
    data = report_data.report_data_from_dataset(result, dataset)
    rows = {r["camera"]: r for r in report_data.camera_rows(data)}
    assert set(rows) == set(result.cameras) == set(saved["reprojection_rms_px"])
    for name, cam in result.cameras.items():
        solved = saved["reprojection_rms_px"][name]
        assert cam.extra["reprojection_rms_px"] == pytest.approx(solved, rel=1e-9)
        assert rows[name]["rms_px"] == pytest.approx(solved, rel=1e-9), name
        # the camera table of report.md shows that figure (its last column, 3 decimals)
        line = next(ln for ln in md.splitlines() if ln.startswith(f"| {name} | {cam.mount} | "))
        assert line.rstrip(" |").rsplit("|", 1)[1].strip() == f"{solved:.3f}", (name, line)
        assert f"{name} {solved:.3f} px" in md.split("\n## ")[1]  # the verdict's residuals line
    # over all cameras it is the solver's final RMS (the convergence line)
    used = [v for v in data.views if not v.outlier]
    e = np.concatenate([v.errors_px for v in used])
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(result.record.convergence.final_rms_px, rel=1e-6)
    # every view's RMS is the one the solver reports for it, and calibration.yaml's (4 decimals)
    stats = {(s.camera, s.sample): s.rms_px for s in result.record.views}
    listed = {(d["camera"], d["sample"]): d for d in saved["view_residuals"]}
    assert set(listed) == {(v.camera, v.sample) for v in data.views}
    for v in data.views:
        assert v.rms_px == pytest.approx(stats[(v.camera, v.sample)], rel=1e-6)
        assert v.rms_px == pytest.approx(listed[(v.camera, v.sample)]["rms_px"], abs=5.1e-5), (v.camera, v.sample)
        assert v.outlier == listed[(v.camera, v.sample)]["outlier"]
    # the worst views the report draws name the solver's RMS for them
    drawn = re.findall(r"^(\w+), sample (\d+), group (\d+): RMS ([0-9.]+) px over", md, flags=re.M)
    assert drawn, "the report draws no worst view"
    for camera, sample, group, rms in drawn:
        d = listed[(camera, int(sample))]
        assert int(group) == group_number(d["group"]) and float(rms) == pytest.approx(d["rms_px"], abs=6e-4)
    return data

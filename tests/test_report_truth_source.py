"""The report's residuals are the solve's own: every per-view and per-camera figure comes from
the bundle's poses, camera model and residuals (nothing in the report re-estimates a pose), on
the README walkthrough's rig (a short acquisition) and on the shipped simulated recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hybrid_handeye.acquire.session import Session
from hybrid_handeye.calibrate import pipeline, report_data
from hybrid_handeye.calibrate.dataset import load_dataset
from hybrid_handeye.calibrate.solve_options import SolveOptions
from hybrid_handeye.recordings.rig import parse_rig

from tests.support.report_residuals import assert_report_is_the_solves

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "samples" / "sim_2x10.mcap"


@pytest.fixture(scope="module")
def walkthrough(tmp_path_factory):
    """examples/sim_rig.yaml, cut to 4 groups of 6 moves on the virtual clock, recorded and solved."""
    raw = yaml.safe_load((ROOT / "examples" / "sim_rig.yaml").read_text())
    raw["plan"].update(groups=4, moves_per_group=6)
    raw["robot"]["sim"]["clock"] = "virtual"
    out = tmp_path_factory.mktemp("walk")
    Session(parse_rig(raw), out / "sim.mcap", progress=lambda line: None).run()
    return out / "sim.mcap", out


def _solved(path, out):
    opts = SolveOptions()
    result = pipeline.calibrate_path(path, out / "cal", options=opts)
    return result, load_dataset(path, opts.load)


def test_walkthrough_report_rms_is_the_bundles(walkthrough):
    path, out = walkthrough
    result, dataset = _solved(path, out)
    data = assert_report_is_the_solves(result, dataset, out / "cal")
    # perfect renders: the solve's residuals are the corner noise, a small fraction of a pixel
    assert max(v.rms_px for v in data.views) < 0.3
    assert not [w for w in result.warnings if "focus" in w]
    md = (out / "cal" / "report.md").read_text()
    assert "focus" not in md
    # a good simulated result says use it, first, alike in calibration.yaml and the report
    saved = yaml.safe_load((out / "cal" / "calibration.yaml").read_text())
    assert list(saved)[0] == "verdict" and saved["verdict"]["answer"] == "use it", saved["verdict"]
    assert md.split("\n## ")[1].startswith("Verdict: use it")
    assert all(f"- {r}" in md for r in saved["verdict"]["reasons"])


def test_shipped_recording_report_rms_is_the_bundles(tmp_path):
    result, dataset = _solved(SAMPLE, tmp_path)
    assert_report_is_the_solves(result, dataset, tmp_path / "cal")
    assert not [w for w in result.warnings if "focus" in w]


def test_a_pose_level_report_uses_the_projects_pose_estimator(tmp_path, monkeypatch):
    """A result without the solver's reprojection (read back from calibration.yaml) gets its board
    poses from detect.estimate_pose, the project's one pose estimator."""
    from hybrid_handeye.calibrate import detect
    from hybrid_handeye.calibrate.result import read_calibration_yaml

    result, dataset = _solved(SAMPLE, tmp_path)
    back = read_calibration_yaml(tmp_path / "cal")
    calls = []
    real = detect.estimate_pose
    monkeypatch.setattr(detect, "estimate_pose", lambda *a, **k: calls.append(1) or real(*a, **k))
    data = report_data.report_data_from_dataset(back, dataset)
    assert len(calls) == len(dataset.views)
    # the board poses it averaged put the views within a fraction of a pixel of the bundle's
    rows = {r["camera"]: r for r in report_data.camera_rows(data)}
    for name, cam in result.cameras.items():
        assert rows[name]["rms_px"] < 3 * cam.extra["reprojection_rms_px"] + 0.1


def _loop_mm(X, Y, A, B, C) -> float:
    """Translation (mm) of (A X B)^-1 (Y C): how far the chain through the arm misses the one
    through the fixed camera."""
    from hybrid_handeye import transforms as tf

    return float(np.linalg.norm((tf.inv_T(A @ X @ B) @ (Y @ C))[:3, 3]) * 1e3)


def test_the_exported_matrix_goes_with_the_controllers_reported_poses(walkthrough, tmp_path):
    """With the arm's kinematics estimated, matrix (and every export) is the transform for the
    poses the controller reports: on held samples it closes A X B = Y C (A: the reported pose,
    B and C: the views' board poses by detect.estimate_pose) better than the physical one."""
    import dataclasses
    import json

    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.calibrate.export import write_exports
    from hybrid_handeye.recordings.model import Detection

    path, _ = walkthrough
    ds = load_dataset(path, SolveOptions().load)
    held = {s for s in ds.samples if s % 3 == 0}
    fit = dataclasses.replace(ds, views=[v for v in ds.views if v.sample not in held],
                              samples={s: v for s, v in ds.samples.items() if s not in held})
    result = pipeline.solve_image_level(fit)
    assert result.extra["robot_kinematics"]["applied"], result.extra["robot_kinematics"]
    wrist, fixed = result.cameras["wrist"], result.cameras["fixed"]
    assert wrist.T_physical is not None and fixed.T_physical is not None
    assert "uncorrected" not in result.extra["robot_kinematics"]
    pose = {}
    for v in ds.views:
        if v.sample in held:
            intr = ds.cameras[v.camera].intrinsics
            est = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), ds.board, intr.K,
                                intr.dist)
            if est is not None:
                pose[(v.camera, v.sample)] = est[0]
    both = [s for s in sorted(held) if ("wrist", s) in pose and ("fixed", s) in pose]
    assert len(both) >= 3
    deployed = [_loop_mm(wrist.T, fixed.T, ds.samples[s][1], pose[("wrist", s)], pose[("fixed", s)]) for s in both]
    physical = [_loop_mm(wrist.T_physical, fixed.T_physical, ds.samples[s][1], pose[("wrist", s)],
                         pose[("fixed", s)]) for s in both]
    print(f"held-sample loop RMS: deployed {np.sqrt(np.mean(np.square(deployed))):.3f} mm, physical "
          f"{np.sqrt(np.mean(np.square(physical))):.3f} mm")
    assert np.sqrt(np.mean(np.square(deployed))) < 0.9 * np.sqrt(np.mean(np.square(physical))), (deployed, physical)
    # every export carries the deployed transform, the physical one beside it and named
    write_exports(result, tmp_path)
    js = json.loads((tmp_path / "calibration.json").read_text())["cameras"]["wrist"]
    assert np.allclose(js["matrix"], wrist.T) and np.allclose(js["physical"]["matrix"], wrist.T_physical)
    tf_script = (tmp_path / "ros2_static_tf.sh").read_text()
    live = [ln for ln in tf_script.splitlines() if ln.startswith("ros2 run")]
    assert len(live) == 2 and f"--x {float(wrist.T[0, 3])!r}" in live[0]
    assert "physical transform" in tf_script and f"--x {float(wrist.T_physical[0, 3])!r}" in tf_script

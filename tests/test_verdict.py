"""The verdict a result opens with (calibrate.verdict): its rules, each with a case that sets it
off and one just inside it, and that the terminal, calibration.yaml and the report say the same."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from hybrid_handeye.calibrate import verdict
from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult, write_calibration_yaml
from hybrid_handeye.calibrate.solve_record import LoopResiduals, SolveRecord, ViewStat


def _result(groups=5, per_group=6, rms=0.1, flagged=0, emp_ratio=1.2, sigma=True, cameras=("wrist", "fixed")):
    """A finished image-level result: ``groups`` x ``per_group`` samples seen by every camera."""
    cams, views = {}, []
    for name in cameras:
        c = CameraResult(name, "wrist" if name == "wrist" else "fixed", np.eye(4))
        if sigma:
            c.set_sigma_from_covariance(np.diag([1e-8] * 3 + [1e-7] * 3))
            seen = {"translation_mm": c.sigma_translation_mm, "rotation_deg": c.sigma_rotation_deg}
            c.extra["sigma_empirical"] = {"translation_mm": emp_ratio * seen["translation_mm"],
                                          "rotation_deg": seen["rotation_deg"], "units": groups, "by": "groups",
                                          "model_seen": seen}
        c.extra["reprojection_rms_px"] = rms
        cams[name] = c
        for s in range(groups * per_group):
            views.append(ViewStat(name, s, s // per_group, 24, rms, outlier=s < flagged))
    rec = SolveRecord(solver="image-level bundle adjustment", views=tuple(views))
    return CalibrationResult(cameras=cams, method="auto", samples_used=groups * per_group, record=rec)


def test_a_good_result_says_use_it():
    v = verdict.judge(_result(), cameras=["wrist", "fixed"])
    assert v.answer == verdict.USE and v.level == 0
    assert [r.split(":")[0] for r in v.reasons()] == ["coverage", "agreement", "residuals", "outliers"]


@pytest.mark.parametrize("ratio, answer", [(1.9, verdict.USE), (2.1, verdict.CARE), (0.55, verdict.USE),
                                           (0.45, verdict.CARE)])
def test_model_and_jackknife_apart_by_more_than_2x_says_care(ratio, answer):
    v = verdict.judge(_result(emp_ratio=ratio))
    assert v.answer == answer, v.reasons()
    if answer == verdict.CARE:
        assert v.reasons()[0].startswith("agreement:") and "beyond 2x" in v.reasons()[0]


@pytest.mark.parametrize("groups, per_group, answer", [(3, 4, verdict.USE), (2, 6, verdict.CARE),
                                                       (3, 3, verdict.CARE), (1, 5, verdict.REJECT)])
def test_few_board_poses_or_views_say_care_too_few_samples_do_not_use(groups, per_group, answer):
    v = verdict.judge(_result(groups=groups, per_group=per_group))
    assert v.answer == answer, v.reasons()
    if answer != verdict.USE:
        assert v.reasons()[0].startswith("coverage:")


def test_one_board_pose_is_enough_for_a_wrist_camera_alone():
    """Eye-in-hand with a static board (the shipped real UR5 set): one board pose, every arm pose a
    new view; board poses only count where a fixed camera sees the board."""
    v = verdict.judge(_result(groups=1, per_group=20, cameras=("wrist",)), cameras=["wrist"])
    assert v.answer == verdict.USE, v.reasons()
    assert "in 1 board pose," in v.reasons()[0]


def test_a_camera_left_uncalibrated_says_do_not_use():
    v = verdict.judge(_result(cameras=("wrist",)), cameras=["wrist", "fixed"])
    assert v.answer == verdict.REJECT and "fixed not calibrated" in v.reasons()[0]


@pytest.mark.parametrize("rms, answer", [(0.9, verdict.USE), (1.2, verdict.CARE), (3.5, verdict.REJECT)])
def test_residuals(rms, answer):
    assert verdict.judge(_result(rms=rms)).answer == answer


@pytest.mark.parametrize("flagged, answer", [(3, verdict.USE), (4, verdict.CARE), (9, verdict.REJECT)])
def test_outliers(flagged, answer):  # of 30 views per camera: 10 %, 13 %, 30 %
    assert verdict.judge(_result(flagged=flagged)).answer == answer


def test_no_one_sigma_says_care():
    res = _result(sigma=False)
    v = verdict.judge(res)
    assert v.answer == verdict.CARE and "gives no 1-sigma" in v.reasons()[0]


def test_pose_level_loop_residual():
    res = CalibrationResult(cameras={"wrist": CameraResult("wrist", "wrist", np.eye(4))}, method="closed-form",
                            samples_used=30)
    res.cameras["wrist"].set_sigma_from_covariance(np.eye(6) * 1e-8)
    res.record = SolveRecord(solver="pose", loop=LoopResiduals(0.01, 0.02, 0.5, 1.0))
    assert verdict.judge(res).answer == verdict.USE
    res.record = SolveRecord(solver="pose", loop=LoopResiduals(0.01, 0.02, 3.0, 6.0))
    assert verdict.judge(res).answer == verdict.CARE


def test_high_residual_views_are_warned_about_everywhere(tmp_path):
    """The large-residual warning is the result's: in its warnings (the terminal prints those) and
    in calibration.yaml, with the verdict at the top of the file."""
    from hybrid_handeye.calibrate.calibrate_cmd import summary

    res = _result(rms=1.5)
    v = verdict.finish(res, ["wrist", "fixed"])
    assert any("above 1.0 px" in w and "focus" in w for w in res.warnings)
    verdict.finish(res)  # idempotent
    assert sum("focus" in w for w in res.warnings) == 1
    write_calibration_yaml(res, tmp_path)
    y = yaml.safe_load((tmp_path / "calibration.yaml").read_text())
    assert list(y)[0] == "verdict" and y["verdict"] == v.to_dict() and y["verdict"]["answer"] == verdict.CARE
    assert any("focus" in w for w in y["warnings"])
    text = summary(res, tmp_path / "calibration.yaml").splitlines()
    assert text[0] == "verdict: USE IT WITH CARE" and text[1].strip().startswith("residuals:")
    assert any("warning:" in t and "focus" in t for t in text)

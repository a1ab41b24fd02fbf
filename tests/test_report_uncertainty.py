"""The report shows the empirical 1-sigma beside the model's and the estimated noise levels, with
the values calibration.yaml holds."""

from __future__ import annotations

import html
import re

import numpy as np
import pytest
import yaml
from hybrid_handeye.calibrate import report, report_html
from hybrid_handeye.calibrate.bundle.empirical import disagreement_warnings
from hybrid_handeye.calibrate.pipeline import solve_image_level
from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult, write_calibration_yaml

from tests.support.synthetic import simulate


def _section(page: str, key: str) -> str:
    m = re.search(rf"<h2 id='{key}'>(.*?)(?=<h2 |</body>)", page, re.S)
    assert m, f"no section {key}"
    return m.group(1)


def _rows(section: str) -> list[list[str]]:
    body = re.search(r"<tbody>(.*?)</tbody>", section, re.S).group(1)
    return [[html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", r)] for r in re.findall(r"<tr>(.*?)</tr>", body)]


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """A solve with the robot's error modelled and the jackknife on (5 groups: units are groups),
    its calibration.yaml and report."""
    out = tmp_path_factory.mktemp("solve")
    ds, _ = simulate(n_groups=5, per_group=4, noise_px=0.3, rng=3, robot_error_mm=0.5)
    res = solve_image_level(ds)
    write_calibration_yaml(res, out)
    report.write_report(res, ds, out, exports=False)
    return yaml.safe_load((out / "calibration.yaml").read_text()), (out / "report.html").read_text(), \
        (out / "report.md").read_text()


def test_report_shows_the_empirical_sigma_beside_the_model_one(solved):
    y, page, md = solved
    rows = {r[0]: r for r in _rows(_section(page, "uncertainty"))}
    assert set(rows) == {"wrist", "fixed"}
    for name, row in rows.items():
        c = y["cameras"][name]
        # compared with: the part of the model a jackknife sees (the disagreement warning's test)
        emp = c["sigma_empirical"]
        model = emp["model_seen"]
        assert emp["by"] == "groups" and emp["units"] == 5
        assert row[1] == f"{model['translation_mm']:.3f}" and row[2] == f"{emp['translation_mm']:.3f}"
        assert row[4] == f"{model['rotation_deg']:.4f}" and row[5] == f"{emp['rotation_deg']:.4f}"
        rt, rr = emp["translation_mm"] / model["translation_mm"], emp["rotation_deg"] / model["rotation_deg"]
        assert row[3] == f"{rt:.2f}" and row[6] == f"{rr:.2f}"
        assert row[7] == "5 groups"
        agree = 0.5 <= min(rt, rr) and max(rt, rr) <= 2
        assert row[8] == ("yes" if agree else "no: see the warning below")
        # the pointer points at a warning that exists, in calibration.yaml and in the section
        said = [w for w in y.get("warnings", []) if f"camera '{name}'" in w and "disagree by more than" in w]
        assert bool(said) == (not agree), (row, said)
        reported = f"{c['sigma']['translation_mm']:.3f}, {c['sigma']['rotation_deg']:.4f}"
        inflated = {q: f["factor"] for q, f in (c.get("sigma_inflation") or {}).items() if round(f["factor"], 3) > 1}
        for q, f in inflated.items():  # the one factor: the reported 1-sigma over the model's
            key = "translation_mm" if q == "translation" else "rotation_deg"
            assert f == pytest.approx(c["sigma"][key] / c["sigma_model"][key], rel=1e-9)
        text = ", ".join(f"{q} x{f:.2f}" for q, f in inflated.items())
        assert row[9] == reported + (f" (inflated: {text})" if inflated else "")
    assert "Uncertainty: the model's and the empirical 1-sigma" in md


def test_report_shows_the_estimated_noise_levels(solved):
    y, page, md = solved
    nz = y["noise"]
    sec = html.unescape(_section(page, "noise"))
    rows = _rows(sec)
    assert rows[0][1] == f"{nz['pixel_px']:.3f} px"
    assert abs(nz["pixel_px"] - 0.3) < 0.03  # the corners' simulated noise
    assert rows[1][1] == f"{nz['robot_translation_mm']:.4f} mm"
    assert rows[1][2] == report_html._vec(nz["robot_translation_mm_tool_xyz"], ".4f")
    assert rows[2][1] == f"{nz['robot_rotation_deg']:.5f} deg"
    assert nz["robot_translation_mm"] > 0.01  # the arm's 0.5 mm error is seen, not 0
    assert "variance components" in sec and "arm's reported pose" in sec
    lv = nz["robot_levels"]
    assert f"translation {lv['translation']}, rotation {lv['rotation']}" in sec
    assert "## Noise levels" in md


def _result(emp_factor: float) -> CalibrationResult:
    cov = np.diag([1e-8] * 3 + [1e-7] * 3)
    c = CameraResult("wrist", "wrist", np.eye(4))
    c.set_sigma_from_covariance(cov)
    c.extra = {"sigma_empirical": {"translation_mm": emp_factor * c.sigma_translation_mm,
                                   "rotation_deg": c.sigma_rotation_deg, "units": 6, "by": "samples"}}
    warns = disagreement_warnings({"wrist": c.extra["sigma_empirical"]}, {"wrist": cov})
    return CalibrationResult(cameras={"wrist": c}, method="image", samples_used=12, warnings=warns,
                             extra={"noise": {"pixel_px": 0.25}})


@pytest.mark.parametrize("factor, agree", [(1.5, True), (3.0, False), (0.4, False)])
def test_a_disagreement_is_shown_with_its_warning(tmp_path, factor, agree):
    from hybrid_handeye.calibrate.report_data import ReportData

    res = _result(factor)
    sections = {s.key: s for s in report_html.sections(ReportData(result=res, noise=dict(res.extra["noise"])), [], [])}
    unc = sections["uncertainty"]
    row = unc.table[1][0]
    assert row[3] == f"{factor:.2f}" and row[7] == "6 samples"
    assert row[8] == ("yes" if agree else "no: see the warning below")
    assert bool(unc.items) == (not agree) and all("disagree by more than 2x" in w for w in unc.items)
    if not agree:
        assert ("larger" if factor > 1 else "smaller") in unc.items[0]
    noise = sections["noise"]  # a solve without the robot's error: the pixel level only, and says so
    assert len(noise.table[1]) == 1 and "taken as exact" in noise.text


def test_an_inflated_sigma_shows_the_models_own_beside_the_reported_one():
    """When the solve inflated the reported 1-sigma to the jackknife's, the model column shows
    ``sigma_model`` (not the inflated value) and the reported column says it was inflated."""
    from hybrid_handeye.calibrate.report_data import ReportData

    res = _result(3.0)
    c = res.cameras["wrist"]
    model_t, model_r = c.sigma_translation_mm, c.sigma_rotation_deg
    c.extra["sigma_model"] = {"translation_mm": model_t, "rotation_deg": model_r}
    c.extra["sigma_inflation"] = {"translation": {"factor": 3.0}, "rotation": {"factor": 1.0}}
    c.sigma_translation_mm = 3.0 * model_t  # the reported one: the jackknife's
    sections = {s.key: s for s in report_html.sections(ReportData(result=res, noise=dict(res.extra["noise"])), [], [])}
    row = sections["uncertainty"].table[1][0]
    assert row[1] == f"{model_t:.3f}" and row[3] == "3.00"  # against the model's own sigma
    assert row[9] == f"{3.0 * model_t:.3f}, {model_r:.4f} (inflated: translation x3.00)"


def test_report_shows_how_the_arms_kinematics_were_handled(solved):
    y, page, md = solved
    kin = y["robot_kinematics"]
    sec = html.unescape(_section(page, "kinematics"))
    assert f"Arm: {kin['model_note']}." in sec and kin["model"] in kin["model_note"]
    assert f"Mode {kin['mode']}:" in sec and "robot.kinematic_accuracy x" in sec
    for name, share in kin["sigma_share"].items():
        assert f"{name}: the arm's kinematic share of the 1-sigma {share['translation_mm']:.3f} mm" in sec
    if kin["applied"]:
        rows = _rows(sec)
        assert rows, "no DH correction the data determine"
        factor = kin["prior_scale"]["factor"]
        for name, value, sigma, prior, z in rows:  # only what the data see better than the prior
            c, p = kin["correction"][name], kin["prior_sigma"][name] * factor
            assert c["sigma"] < 0.9 * p
            spec, unit = (".3f", "mm") if name[0] in "ad" and "alpha" not in name else (".4f", "deg")
            assert [value, sigma, prior] == [f"{v:{spec}} {unit}" for v in (c["value"], c["sigma"], p)]
            assert z == f"{c['value'] / c['sigma']:+.2f}"
        zs = [abs(float(r[4])) for r in rows]
        assert zs == sorted(zs, reverse=True)
    assert "Robot kinematics" in md


def test_report_says_when_the_kinematics_are_not_modelled(tmp_path):
    ds, _ = simulate(n_groups=3, per_group=4, noise_px=0.3, rng=3)  # no joints: a pose-table-like input
    res = solve_image_level(ds)
    report.write_report(res, ds, tmp_path, exports=False)
    sec = html.unescape(_section((tmp_path / "report.html").read_text(), "kinematics"))
    assert "Not modelled:" in sec and "joint angles" in sec

"""``handeye study`` on tiny settings: the table, the CSV, the PNGs, and bad arguments."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate import study


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        code = main(["study", "--trials", "2", "--groups", "2", "--noise", "high", "low", "--out", str(out),
                     "--seed", "3"])
    return code, buf.getvalue(), out


def test_study_writes_table_csv_and_plots(tiny_study):
    code, text, out = tiny_study
    assert code == 0
    for word in ("noise high", "noise low", "CRB", *study.METHODS, "rot X [deg]", "t Y [mm]", "/CRB rot X"):
        assert word in text, word
    with (out / "study.csv").open() as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == tuple(study.CSV_COLUMNS)
        rows = list(reader)
    # 2 levels x 2 sample counts x (CRB + 4 methods)
    assert len(rows) == 2 * 2 * (1 + len(study.METHODS))
    assert {r["samples"] for r in rows} == {"10", "20"}
    assert {r["method"] for r in rows} == {"CRB", *study.METHODS}
    for r in rows:
        assert r["trials"] == "2"
        for q in study.QUANTITIES:
            v = float(r[f"{q}_{study.UNITS[q][0]}"])
            assert math.isfinite(v) and v > 0, (r, q)
            assert math.isfinite(float(r[f"ratio_{q}"]))
        if r["method"] == "CRB":
            assert all(float(r[f"ratio_{q}"]) == pytest.approx(1.0) for q in study.QUANTITIES)
        else:
            assert r["failures"] == "0"
            assert float(r["median_time_ms"]) > 0
    for lv in ("high", "low"):
        png = out / f"study_{lv}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        import matplotlib.image

        img = matplotlib.image.imread(png)
        assert img.shape[0] > 400 and img.shape[1] > 600


def _rows(out):
    with (out / "study.csv").open() as f:
        return list(csv.DictReader(f))


def test_study_numbers_are_consistent(tiny_study):
    _, _, out = tiny_study
    rows = _rows(out)
    crb = {(r["noise"], int(r["samples"])): r for r in rows if r["method"] == "CRB"}
    for n in (10, 20):
        for q in study.QUANTITIES:
            col = f"{q}_{study.UNITS[q][0]}"
            # The same robot poses at every noise level: low noise is Table II's 1/20 of high.
            assert float(crb[("low", n)][col]) == pytest.approx(0.05 * float(crb[("high", n)][col]), rel=1e-6)
            # More samples, smaller bound.
        assert all(float(crb[(lv, 20)][f"{q}_{study.UNITS[q][0]}"]) < float(crb[(lv, 10)][f"{q}_{study.UNITS[q][0]}"])
                   for lv in ("high", "low") for q in study.QUANTITIES)
    # The maximum-likelihood method is near the bound (3x is far outside what 2 trials of an
    # efficient estimator give: chi^2 with 6 degrees of freedom above 54).
    for r in rows:
        if r["method"] == "ml":
            assert all(float(r[f"ratio_{q}"]) < 3.0 for q in study.QUANTITIES), r
        # The RMS column and the ratio column agree with the bound row.
        ref = crb[(r["noise"], int(r["samples"]))]
        for q in study.QUANTITIES:
            col = f"{q}_{study.UNITS[q][0]}"
            assert float(r[col]) == pytest.approx(float(r[f"ratio_{q}"]) * float(ref[col]), rel=1e-6)


def test_run_study_api_is_deterministic():
    a = study.run_study(levels=["medium"], trials=1, groups=1, methods=["closed-form"], seed=5)
    b = study.run_study(levels=["medium"], trials=1, groups=1, methods=["closed-form"], seed=5)
    assert [r["method"] for r in a] == ["CRB", "closed-form"]
    for ra, rb in zip(a, b):
        for k, v in ra.items():
            if k != "median_time_ms":
                assert v == rb[k] or (isinstance(v, float) and np.isnan(v) and np.isnan(rb[k]))
    assert "closed-form" in study.format_table(a)


@pytest.mark.parametrize("argv, needle", [
    (["--noise", "extreme"], "noise level"),
    (["--methods", "auto", "magic"], "unknown method"),
    (["--trials", "0"], "--trials"),
    (["--groups", "0"], "--groups"),
    (["--per-group", "2"], "--per-group"),
])
def test_bad_arguments_exit_2(argv, needle, capsys, tmp_path):
    assert main(["study", "--out", str(tmp_path / "o"), *argv]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_out_is_a_file_and_unparsable_numbers_exit_2(capsys, tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["study", "--out", str(f)]) == 2
    assert "not a directory" in " ".join(capsys.readouterr().err.split())
    with pytest.raises(SystemExit) as exc:
        main(["study", "--trials", "many"])
    assert exc.value.code == 2
    assert "--trials" in capsys.readouterr().err


def test_sampling_range_matches_a_simulation():
    lo, hi = study.sampling_range(50)
    assert 0.85 < lo < 0.92 < 1.08 < hi < 1.15
    rng = np.random.default_rng(0)
    rms = np.sqrt(np.mean(np.sum(rng.standard_normal((4000, 50, 3)) ** 2, axis=2) / 3, axis=1))
    assert np.mean((rms >= lo) & (rms <= hi)) == pytest.approx(0.95, abs=0.015)
    assert study.sampling_range(5000)[1] < 1.02

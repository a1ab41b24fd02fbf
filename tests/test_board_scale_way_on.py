"""Refused for the board's scale: the message says how to go on, and that way works."""

from dataclasses import replace

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import bundle_adjust
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.pipeline import solve_image_level
from hybrid_handeye.calibrate.solve_options import SolveOptions

from tests.support.synthetic import simulate


def test_board_scale_refusal_offers_the_option_that_goes_on():
    from hybrid_handeye.acquire import cli

    ds, truth = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=5)
    ds.board = replace(ds.board, square_length_m=ds.board.square_length_m / 0.965,
                       marker_length_m=ds.board.marker_length_m / 0.965)  # 3.5 % off, as one real set
    with pytest.raises(CalibrationInputError, match=r"squares measure.*go on with --no-board-scale-check"):
        bundle_adjust(ds)
    args = cli.build_parser().parse_args(["calibrate", "x", "--out", "d", "--no-board-scale-check"])
    res = solve_image_level(ds, None, SolveOptions.from_args(args).bundle)
    assert not [w for w in res.warnings if "board.square_length_m" in w]
    # the rig file's size is kept: the translations carry the scale error (16 and 28 mm here, a few % of
    # the camera-board distances), the rotations stay within a few tenths of a degree
    for name, T in truth.cameras.items():
        rot, tr = tf.pose_error(res.T(name), T)
        assert np.degrees(rot) < 0.6 and 0.005 < tr < 0.06, (name, np.degrees(rot), tr)
    assert not cli.build_parser().parse_args(["calibrate", "x", "--out", "d"]).no_board_scale_check
    default = SolveOptions.from_args(cli.build_parser().parse_args(["calibrate", "x", "--out", "d"]))
    assert default.bundle.check_board_scale
    with pytest.raises(CalibrationInputError, match="squares measure"):
        solve_image_level(ds, None, default.bundle)


def test_estimate_board_scale_measures_a_mis_sized_print():
    from hybrid_handeye.acquire import cli

    ds, truth = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=5)
    ds.board = replace(ds.board, square_length_m=ds.board.square_length_m / 0.965,
                       marker_length_m=ds.board.marker_length_m / 0.965)  # the print is 3.5 % small
    with pytest.raises(CalibrationInputError, match=r"--estimate-board-scale"):
        bundle_adjust(ds)  # the refusal names the option
    args = cli.build_parser().parse_args(["calibrate", "x", "--out", "d", "--estimate-board-scale"])
    opts = SolveOptions.from_args(args).bundle
    assert opts.estimate_board_scale
    res = solve_image_level(ds, None, opts)
    bs = res.extra["board_scale_by_arm_motion"]
    assert bs["estimated"] and 0 < bs["sigma"] < 0.003, bs
    assert abs(bs["factor"] - 0.965) < max(4 * bs["sigma"], 5e-4), bs
    assert any("--estimate-board-scale" in w and "+-" in w for w in res.warnings)
    # with the size estimated the translations are right again (tens of mm off with the size kept)
    for name, T in truth.cameras.items():
        rot, tr = tf.pose_error(res.T(name), T)
        assert tr < 0.002 and np.degrees(rot) < 0.1, (name, tr, np.degrees(rot))


def _arm_scaled(ds, k):
    """The arm's reported translations ``k`` times the true ones (nominal kinematics measuring the
    motions long or short); the views stay those of the true poses."""
    rep = {}
    for s, (_g, A) in ds.samples.items():
        B = A.copy()
        B[:3, 3] *= k
        rep[s] = B
    return replace(ds, views=[replace(v, T_base_tcp=rep[v.sample]) for v in ds.views],
                   samples={s: (g, rep[s]) for s, (g, _) in ds.samples.items()})


def _cli(monkeypatch, tmp_path, ds, *extra):
    """``handeye calibrate`` on the in-memory ``ds`` (the loader returns it): (exit code, stderr
    text, calibration.yaml as a dict or None)."""
    import contextlib
    import io

    import yaml
    from hybrid_handeye.acquire.cli import main
    from hybrid_handeye.calibrate import dataset as dataset_module

    monkeypatch.setattr(dataset_module, "load_dataset", lambda *a, **k: ds)
    (tmp_path / "in").mkdir()
    out, err = tmp_path / "out", io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["calibrate", str(tmp_path / "in"), "--out", str(out), "--no-report", "--quiet", *extra])
    y = out / "calibration.yaml"
    return rc, err.getvalue(), yaml.safe_load(y.read_text()) if y.exists() else None


def test_a_scale_error_the_arm_can_explain_is_a_warning_and_the_answer_is_written(monkeypatch, tmp_path):
    ds, truth = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=5)
    rc, err, y = _cli(monkeypatch, tmp_path, _arm_scaled(ds, 1.007))  # the arm's motions 0.7 % long
    assert rc == 0, err
    bs = y["board_scale_by_arm_motion"]
    assert abs(bs["factor"] - 1.007) < max(3 * bs["sigma"], 5e-4), bs  # the arm's scale, measured
    ex = bs["explainable"]
    # the robot's noise here is the scale's own misfit (the arm is exact otherwise): no explanation
    assert abs(bs["factor"] - 1) < 3 * ex["total"] and ex["focal"] == 0.005 and ex["robot"] < 0.001
    warned = [w for w in y["warnings"] if "scale discrepancy" in w]
    assert warned and "within what the arm's kinematics and the intrinsics can explain" in warned[0]
    assert "--estimate-board-scale" in warned[0]
    for name, T in truth.cameras.items():  # the answer is the rig's, its translations carry < 1 % of a metre
        rot, tr = tf.pose_error(np.array(y["cameras"][name]["matrix"]), T)
        assert np.degrees(rot) < 0.3 and tr < 0.008, (name, np.degrees(rot), tr)


def test_a_gross_scale_error_is_refused_with_the_way_on_and_that_way_measures_it(monkeypatch, tmp_path):
    ds, truth = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=5)
    ds.board = replace(ds.board, square_length_m=ds.board.square_length_m / 0.965,
                       marker_length_m=ds.board.marker_length_m / 0.965)  # a print 3.5 % small
    rc, err, y = _cli(monkeypatch, tmp_path, ds)
    assert rc == 2 and y is None and "Traceback" not in err
    assert "more than the robot's and the intrinsics' errors can explain" in err and "--estimate-board-scale" in err
    (tmp_path / "again").mkdir()
    rc, err, y = _cli(monkeypatch, tmp_path / "again", ds, "--estimate-board-scale")
    assert rc == 0, err
    bs = y["board_scale_by_arm_motion"]
    assert bs["estimated"] and 0 < bs["sigma"] < 0.003
    assert abs(bs["factor"] - 0.965) < 3 * bs["sigma"], bs  # the injected factor within its 3-sigma
    assert any("--estimate-board-scale" in w and "+-" in w for w in y["warnings"])
    for name, T in truth.cameras.items():
        rot, tr = tf.pose_error(np.array(y["cameras"][name]["matrix"]), T)
        assert tr < 0.002 and np.degrees(rot) < 0.1, (name, tr, np.degrees(rot))

"""``handeye calibrate`` on a capture folder and an MCAP recording (rendered images of a
simulated rig): image-level solve through calibrate.pipeline, and bad inputs exiting 2."""

import argparse
import re

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate.dataset import LoadOptions
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.pipeline import calibrate_path
from hybrid_handeye.calibrate.result import read_calibration_yaml
from hybrid_handeye.calibrate.solve_options import SolveOptions, parse_detector_params
from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics

from tests.support.synthetic import simulate, write_capture_folder

BOARD = BoardSpec(squares=(7, 5), square_length_m=0.04, marker_length_m=0.03)
INTR = CameraIntrinsics((640, 480), np.array([[600.0, 0, 318], [0, 601.0, 242], [0, 0, 1]]),
                        np.array([-0.1, 0.05, 0.001, -0.001, 0.0]))


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    ds, truth = simulate(board=BOARD, intrinsics=INTR, n_groups=3, per_group=5, noise_px=0.0, rng=8)
    root = tmp_path_factory.mktemp("cap")
    write_capture_folder(ds, truth, root, pad=0, noise_grey=1.0, rng=1)
    return root, truth


def _errors(result, truth):
    return {n: tf.pose_error(result.T(n), truth.cameras[n]) for n in truth.cameras}


def test_cli_calibrates_a_capture_folder(capture, tmp_path, capsys):
    root, truth = capture
    out = tmp_path / "out"
    assert main(["calibrate", str(root), "--out", str(out)]) == 0
    res = read_calibration_yaml(out)
    d = yaml.safe_load((out / "calibration.yaml").read_text())
    assert d["method"] == "auto" and d["samples_used"] == 15
    assert set(d["reprojection_rms_px"]) == {"wrist", "fixed"} and max(d["reprojection_rms_px"].values()) < 0.5
    assert d["convergence"]["converged"] and len(d["board_poses"]) == 3
    for n, (r, t) in _errors(res, truth).items():
        assert t < 1.5e-3 and np.degrees(r) < 0.1, (n, t, np.degrees(r))
        c = res.cameras[n]
        assert c.sigma_translation_mm is not None and 0 < c.sigma_translation_mm < 2.0
    assert "auto" in capsys.readouterr().out
    assert (out / "report.html").exists()


def test_pose_level_method_on_the_same_folder(capture, tmp_path):
    root, truth = capture
    res = calibrate_path(root, tmp_path / "o", method="closed-form",
                         options=SolveOptions(load=LoadOptions(workers=1), report=False))
    assert res.method == "closed-form"
    loop = res.record.loop
    assert loop.translation_mm_rms == res.extra["residuals"]["loop_translation_mm_rms"] < loop.translation_mm_max
    for n, (r, t) in _errors(res, truth).items():
        assert t < 10e-3 and np.degrees(r) < 0.5, (n, t)
    assert (tmp_path / "o" / "calibration.yaml").exists()


def test_image_level_beats_pose_level_on_noisy_corners(tmp_path):
    """Same synthetic views: bundle adjustment vs PnP + closed form (no rendering)."""
    from hybrid_handeye.calibrate.pipeline import solve_image_level, solve_pose_level

    ds, truth = simulate(n_groups=4, per_group=8, noise_px=0.5, rng=4)
    img = _errors(solve_image_level(ds), truth)
    pose = _errors(solve_pose_level(ds, "closed-form"), truth)
    assert sum(t for _, t in img.values()) < 0.6 * sum(t for _, t in pose.values())


def test_cli_mcap_input_and_options(capture, tmp_path, capsys):
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.recordings.model import CameraView, Sample, SessionMeta
    from hybrid_handeye.recordings.writer import RecordingWriter

    root, truth = capture
    ds = load_capture_folder(root)
    rig_text = (root / "rig.yaml").read_text()
    rig = yaml.safe_load(rig_text)
    meta = SessionMeta(format_version=1, software_version="t", rig_yaml=rig_text, board=rig["board"],
                       cameras={n: {"mount": c["mount"], "intrinsics": c["intrinsics"]}
                                for n, c in rig["cameras"].items()}, robot={}, start_time_ns=1)
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path, meta) as w:
        for s, (g, A) in sorted(ds.samples.items()):
            views = {}
            for cam in ("wrist", "fixed"):
                f = root / "images" / cam / f"{s}.png"
                if f.exists():
                    views[cam] = CameraView(camera=cam, host_time_ns=100 + s, image=f.read_bytes())
            w.write_sample(Sample(group=g, index=s, T_base_tcp=A, joints=np.zeros(6), controller_time_s=float(s),
                                  host_time_ns=100 + s, views=views))
    assert main(["calibrate", str(path), "--out", str(tmp_path / "c")]) == 0  # the command, default options
    for n, (r, t) in _errors(read_calibration_yaml(tmp_path / "c"), truth).items():
        assert t < 1.5e-3 and np.degrees(r) < 0.1, (n, t)
    ns = argparse.Namespace(workers=2, refine_intrinsics=True, detector_param=["minMarkers=2"], no_report=True)
    opts = SolveOptions.from_args(ns)  # flags left out keep their defaults
    assert opts.bundle.refine_intrinsics and opts.load.detector_params == {"minMarkers": 2} and not opts.report
    assert opts.load.min_corners == 4 and opts.bundle.loss == "huber"
    res = calibrate_path(path, tmp_path / "m", options=opts)
    for n, (r, t) in _errors(res, truth).items():
        # refined intrinsics: the fixed camera saw only 3 board poses, so its sigma is honest but large
        c = res.cameras[n]
        assert t * 1e3 < 4 * c.sigma_translation_mm and np.degrees(r) < 4 * c.sigma_rotation_deg, n
    assert _errors(res, truth)["wrist"][1] < 2e-3
    assert res.cameras["wrist"].intrinsics is not None
    assert abs(res.cameras["wrist"].intrinsics["K"][0][0] - 600.0) < 6.0


def test_detector_params_parsing():
    assert parse_detector_params(["minMarkers=2", "x=0.5", "tryRefineMarkers=true"]) == \
        {"minMarkers": 2, "x": 0.5, "tryRefineMarkers": True}
    with pytest.raises(CalibrationInputError, match="KEY=VALUE"):
        parse_detector_params(["minMarkers"])


def test_cli_bad_inputs_exit_2(capture, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["calibrate", str(empty), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "rig.yaml" in err and "Traceback" not in err
    assert main(["calibrate", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.mcap" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["calibrate", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.mcap" in capsys.readouterr().err


def test_chessboard_capture_folder(tmp_path):
    board = BoardSpec(type="chessboard", squares=(8, 5), square_length_m=0.04)
    ds, truth = simulate(board=board, intrinsics=INTR, n_groups=2, per_group=5, noise_px=0.0, rng=8)
    write_capture_folder(ds, truth, tmp_path / "cap", noise_grey=1.0, rng=3)
    res = calibrate_path(tmp_path / "cap", tmp_path / "out",
                         options=SolveOptions(load=LoadOptions(workers=2), report=False))
    assert max(res.extra["reprojection_rms_px"].values()) < 0.1
    # the report's typed record says what calibration.yaml says
    rec = res.record
    assert rec.convergence.costs == tuple(res.extra["convergence"]["cost_history"]) and rec.convergence.converged
    assert set(rec.board_poses) == set(res.extra["board_poses"])
    for g, T in rec.board_poses.items():
        np.testing.assert_allclose(T, res.extra["board_poses"][g]["matrix"])
    assert len(rec.views) == len(res.extra["view_residuals"])
    assert rec.outlier_views() == {(d["camera"], d["sample"]) for d in res.extra["outlier_views"]}
    for n, (r, t) in _errors(res, truth).items():
        assert t < 1e-3 and np.degrees(r) < 0.05, (n, t)


@pytest.mark.parametrize("extra, rig_edit, says", [
    (["--detector-param", "minMarkers=-3"], None, "refused the detector settings"),
    (["--detector-param", "cornerRefinementMethod=CORNER_REFINE_NONE"], None, None),
    ([], {"square_length_m": 0.0388, "marker_length_m": 0.0291}, r"squares measure (39\.9|40\.0)\d* mm"),
    ([], {"dictionary": "DICT_4X4_50"}, "board.dictionary"),
], ids=["opencv-assert", "constant-name", "printed-3%-larger", "dictionary"])
def test_cli_image_level_user_errors_exit_2(capture, tmp_path, capsys, extra, rig_edit, says):
    import shutil

    root, _ = capture
    if rig_edit:
        root = shutil.copytree(root, tmp_path / "cap")
        rig = yaml.safe_load((root / "rig.yaml").read_text())
        rig["board"].update(rig_edit)
        (root / "rig.yaml").write_text(yaml.safe_dump(rig))
    rc = main(["calibrate", str(root), "--out", str(tmp_path / "o"), "--no-report", "--workers", "2", *extra])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if says is None:
        assert rc == 0
        return
    assert rc == 2 and re.search(says, " ".join(err.split())), err


def test_min_corners_above_what_the_views_show_is_not_blamed_on_the_board(capture, tmp_path, capsys):
    root, _ = capture
    assert main(["calibrate", str(root), "--out", str(tmp_path / "o"), "--no-report", "--min-corners", "30"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "30 is more than the board's 24 corners" in err and "legacy" not in err, err


def test_rig_camera_without_images_is_named_once_and_the_rest_calibrates(capture, tmp_path):
    import shutil

    root, truth = capture
    d = shutil.copytree(root, tmp_path / "cap")
    shutil.rmtree(d / "images" / "fixed")
    res = calibrate_path(d, tmp_path / "o", options=SolveOptions(load=LoadOptions(workers=2), report=False))
    assert set(res.cameras) == {"wrist"}
    about_fixed = [w for w in res.warnings if "camera 'fixed'" in w]
    assert len(about_fixed) == 1 and "has no images in" in about_fixed[0], res.warnings
    r, t = tf.pose_error(res.T("wrist"), truth.cameras["wrist"])
    assert t < 1.5e-3


def test_cli_validate_holds_samples_out_and_predicts_them(capture, tmp_path, capsys):
    """``--validate K``: the K held-out samples never reach the solve; their prediction error is in
    calibration.yaml, the summary and the report."""
    root, truth = capture
    out = tmp_path / "out"
    assert main(["calibrate", str(root), "--out", str(out), "--validate", "3", "--validate-seed", "2",
                 "--workers", "2"]) == 0
    printed = capsys.readouterr().out
    d = yaml.safe_load((out / "calibration.yaml").read_text())
    val = d["validation"]
    held = set(val["held_out_samples"])
    assert len(held) == 3 and d["samples_used"] == 12 and val["training_samples"] == 12
    assert not held & {v["sample"] for v in d["view_residuals"]}  # the solve never saw them
    for cam in ("wrist", "fixed"):
        c = val["cameras"][cam]
        assert c["views"] == 3 and 0 < c["rms_px"] < 1.0 and 0 < c["rms_mm"] < 1.0
        assert c["predicted_rms_px"] > 0 and c["ratio"] == pytest.approx(c["rms_px"] / c["predicted_rms_px"], rel=1e-2)
    assert "held-out prediction (3 samples" in printed and "the 1-sigma predicts" in printed
    assert "Held-out prediction" in (out / "report.html").read_text()
    again = tmp_path / "again"
    assert main(["calibrate", str(root), "--out", str(again), "--validate", "3", "--validate-seed", "2",
                 "--workers", "2", "--no-report"]) == 0
    assert yaml.safe_load((again / "calibration.yaml").read_text())["validation"]["held_out_samples"] == sorted(held)


@pytest.mark.parametrize("k, says", [("0", "--validate 0 is not allowed"),
                                      ("14", "--validate 14: choose between 1 and 9 held-out samples")])
def test_cli_validate_bad_counts_exit_2(capture, tmp_path, capsys, k, says):
    root, _ = capture
    rc = main(["calibrate", str(root), "--out", str(tmp_path / "o"), "--validate", k, "--no-report", "--workers", "2"])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 2 and says in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()

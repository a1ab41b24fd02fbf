"""``handeye calibrate POSES.csv`` end to end through acquire.cli.main."""


import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate import simulate as S
from hybrid_handeye.calibrate.posedata import PoseData
from hybrid_handeye.calibrate.posetable import HEADER, write_pose_table


@pytest.fixture(scope="module")
def noisy_csv(tmp_path_factory):
    sim = S.simulate_paper(5, noise="medium", rng=77)
    p = write_pose_table(tmp_path_factory.mktemp("csv") / "poses.csv", sim.data)
    return sim, p


def _load(out):
    return yaml.safe_load((out / "calibration.yaml").read_text())


def test_calibrate_csv_auto(noisy_csv, tmp_path, capsys):
    sim, p = noisy_csv
    assert main(["calibrate", str(p), "--out", str(tmp_path)]) == 0
    d = _load(tmp_path)
    assert d["method"] == "ml" and d["samples_used"] == 50  # auto on a pose table: the pose-level ML
    w, f = d["cameras"]["wrist"], d["cameras"]["fixed"]
    assert w["mount"] == "wrist" and w["parent"] == "tcp" and f["mount"] == "fixed" and f["parent"] == "base"
    X, Y = np.array(w["matrix"]), np.array(f["matrix"])
    assert np.allclose(X[:3, 3], w["translation_m"]) and np.allclose(tf.quat_from_matrix(Y[:3, :3]),
                                                                      f["quaternion_xyzw"])
    for T, T_true, c in ((X, sim.X, w), (Y, sim.Y, f)):
        er, et = tf.pose_error(T, T_true)
        s = c["sigma"]
        assert 0.005 < s["rotation_deg"] < 0.2 and 0.05 < s["translation_mm"] < 2.0
        assert np.degrees(er) < 4 * s["rotation_deg"] and et * 1e3 < 4 * s["translation_mm"]
    assert d["residuals"]["loop_translation_mm_rms"] > 0
    out = capsys.readouterr().out
    assert "wrist" in out and "fixed" in out and " mm" in out and " deg" in out and "1-sigma" in out


def test_calibrate_csv_paper_with_initial_guess(noisy_csv, tmp_path, capsys):
    sim, p = noisy_csv
    X0, Y0 = S.paper_initial_guess()
    g = tmp_path / "guess.yaml"
    g.write_text(yaml.safe_dump({"X": X0.tolist(), "Y": Y0.tolist()}))
    out = tmp_path / "out"
    assert main(["calibrate", str(p), "--out", str(out), "--method", "paper", "--initial-guess", str(g)]) == 0
    d = _load(out)
    assert d["method"] == "paper" and d["converged"] is True
    steps = [it["dr_norm_rad"] for it in d["iterations"]]
    assert steps[0] > 0.1 and steps[-1] < 1e-10
    assert "sigma" not in d["cameras"]["wrist"]  # the paper's method gives no uncertainty
    er, et = tf.pose_error(np.array(d["cameras"]["wrist"]["matrix"]), sim.X)
    assert np.degrees(er) < 0.3 and et < 3e-3


@pytest.mark.parametrize("method", ["auto", "ml", "closed-form", "paper", "two-step"])
def test_every_method_exact_on_noise_free_table(tmp_path, method, capsys):
    sim = S.simulate_paper(3, noise=None, rng=12)
    p = write_pose_table(tmp_path / "clean.csv", sim.data)
    assert main(["calibrate", str(p), "--out", str(tmp_path / "o"), "--method", method]) == 0
    d = _load(tmp_path / "o")
    assert d["method"] == ("ml" if method == "auto" else method)  # auto on a pose table: the pose-level ML
    for cam, T_true in (("wrist", sim.X), ("fixed", sim.Y)):
        er, et = tf.pose_error(np.array(d["cameras"][cam]["matrix"]), T_true)
        assert er < 1e-9 and et < 1e-9


def _rows_for(A, sim):
    """A consistent noise-free table for arm poses A (the board poses of ``sim``)."""
    g = sim.data.groups
    W = sim.T_base_board[g]
    B = tf.inv_T(sim.X)[None] @ tf.inv_T(A) @ W
    C = tf.inv_T(sim.Y)[None] @ W
    return PoseData(A, B, C, g)


def _bad_cases(tmp_path):
    sim = S.simulate_paper(3, noise=None, rng=2)
    row = ",".join(["0.1"] * 18)
    fixed_rot = sim.data.A.copy()
    fixed_rot[:, :3, :3] = sim.data.A[0, :3, :3]
    one_axis = sim.data.A.copy()
    ang = np.linspace(-0.5, 0.5, len(one_axis))
    one_axis[:, :3, :3] = sim.data.A[0, :3, :3] @ tf.exp_so3(np.outer(ang, [0.0, 0.6, 0.8]))
    return {
        "nan": (f"{HEADER}\n0,{row}\n0,{row.replace('0.1', 'nan', 1)}\n", r"line 3.*'ax'.*NaN"),
        "columns": (f"{HEADER}\n0,{row}\n0,{row},7\n", r"line 3: has 20 columns"),
        "text": (f"{HEADER}\n0,{row.replace('0.1', 'x', 1)}\n", r"column 'ax' is 'x'.*not a number"),
        "empty": ("", "is empty"),
        "binary": (b"\x00\x01\x02\x03PK\x03\x04", "binary"),
        "header": ("a,b,c\n1,2,3\n", "header"),
        "never rotates": (_rows_for(fixed_rot, sim), "never rotates"),
        "one axis": (_rows_for(one_axis, sim), "share one axis"),
        "too few": (sim.data.first(2), "only 2 sample"),
        "repeated rows": (_doubled(sim), r"8 row\(s\) repeat an earlier row exactly \(line 3 = line 2, .*Remove"),
        "group": (f"{HEADER}\n-1,{row}\n", r"'group' is '-1'.*board-pose index"),
    }


def _doubled(sim):
    """Every sample of the first group given twice (each row followed by its copy)."""
    d = sim.data.first(8)
    idx = np.repeat(np.arange(8), 2)
    return PoseData(d.A[idx], d.B[idx], d.C[idx], d.groups[idx])


@pytest.mark.parametrize("case", ["nan", "columns", "text", "empty", "binary", "header", "never rotates",
                                  "one axis", "too few", "repeated rows", "group"])
def test_bad_input_exits_2_with_a_message(tmp_path, capsys, case):
    body, pattern = _bad_cases(tmp_path)[case]
    p = tmp_path / "bad.csv"
    if isinstance(body, PoseData):
        write_pose_table(p, body)
    elif isinstance(body, bytes):
        p.write_bytes(body)
    else:
        p.write_text(body)
    assert main(["calibrate", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "handeye calibrate: error:" in err
    import re

    assert re.search(pattern, " ".join(err.split())), err
    assert str(p) in err.replace("\n", "") or "bad.csv" in err
    assert not (tmp_path / "o" / "calibration.yaml").exists()


def _err(capsys) -> str:
    return " ".join(capsys.readouterr().err.split())


def test_missing_unknown_and_truncated_inputs(tmp_path, capsys):
    assert main(["calibrate", str(tmp_path / "nope.csv"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in _err(capsys)
    q = tmp_path / "poses.txt"
    q.write_text("x")
    assert main(["calibrate", str(q), "--out", str(tmp_path)]) == 2
    err = _err(capsys)
    assert "unknown input type '.txt'" in err and "Traceback" not in err
    assert main(["calibrate", str(tmp_path / "missing.mcap"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in _err(capsys)
    assert main(["calibrate", str(tmp_path / "no_such_capture_folder"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in _err(capsys)
    m = tmp_path / "rec.mcap"
    m.write_bytes(b"\x89MCAP0\r\n")  # the magic and nothing else
    assert main(["calibrate", str(m), "--out", str(tmp_path)]) == 2
    err = _err(capsys)
    assert "rec.mcap" in err and "Traceback" not in err


def test_bad_initial_guess_exits_2(noisy_csv, tmp_path, capsys):
    _, p = noisy_csv
    g = tmp_path / "g.yaml"
    g.write_text("X: [[1, 2], [3, 4]]\nY: 3\n")
    assert main(["calibrate", str(p), "--out", str(tmp_path), "--method", "paper", "--initial-guess", str(g)]) == 2
    assert "4x4" in capsys.readouterr().err


def test_cli_method_names_match_the_solvers():
    import argparse

    from hybrid_handeye.calibrate import calibrate_cmd, solvers

    p = argparse.ArgumentParser()
    calibrate_cmd.add_arguments(p)
    method = next(a for a in p._actions if a.dest == "method")
    assert method.default == "auto" and tuple(method.choices) == ("auto", *solvers.METHODS)
    assert "ml" in solvers.METHODS and "auto" not in solvers.METHODS  # one meaning per name


def test_cli_handeye_methods_match_the_two_step_solver():
    from hybrid_handeye.acquire import cli
    from hybrid_handeye.calibrate.solvers.two_step import HANDEYE_METHODS

    args = cli.build_parser().parse_args(["calibrate", "x.csv", "--out", "d", "--handeye-method", "tsai"])
    assert args.handeye_method == "tsai"
    for name in HANDEYE_METHODS:
        assert cli.build_parser().parse_args(["calibrate", "x.csv", "--out", "d", "--handeye-method", name])


def test_cli_choices_are_the_bundle_options_choices():
    """The flags' choices and BundleOptions' are one list each (the options' own check refuses the rest)."""
    import argparse
    import dataclasses

    from hybrid_handeye.calibrate import calibrate_cmd
    from hybrid_handeye.calibrate.bundle.kinematic import KINEMATICS_MODES
    from hybrid_handeye.calibrate.bundle.options import ARM_NOISE, BOARD_MOUNTS, BundleOptions
    from hybrid_handeye.calibrate.lsq import LOSSES

    p = argparse.ArgumentParser()
    calibrate_cmd.add_arguments(p)
    choices = {a.dest: tuple(a.choices) for a in p._actions if a.choices}
    assert choices["board_mount"] == BOARD_MOUNTS and set(choices["loss"]) == set(LOSSES)
    assert choices["kinematics"] == KINEMATICS_MODES and choices["arm_noise"] == ARM_NOISE
    opts = BundleOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.loss = "cauchy"  # a variant is dataclasses.replace(opts, loss="cauchy")
    assert dataclasses.replace(opts, loss="cauchy").loss == "cauchy" and opts.loss == "huber"


def test_image_level_options_are_parsed_and_checked(tmp_path, capsys):
    from hybrid_handeye.acquire import cli

    parser = cli.build_parser()
    args = parser.parse_args(["calibrate", "x.mcap", "--out", "d", "--refine-intrinsics", "--board-mount", "tool",
                              "--workers", "2", "--detector-param", "minMarkers=2", "--min-corners", "6",
                              "--loss", "cauchy", "--loss-scale-px", "1.5", "--outlier-factor", "4"])
    assert args.refine_intrinsics and args.board_mount == "tool" and args.workers == 2
    assert args.detector_param == ["minMarkers=2"] and args.min_corners == 6
    assert args.loss == "cauchy" and args.loss_scale_px == 1.5 and args.outlier_factor == 4
    for bad in (["--workers", "0"], ["--min-corners", "3"], ["--loss-scale-px", "-1"], ["--outlier-factor", "1"]):
        assert cli.main(["calibrate", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "o"), *bad]) == 2
        err = capsys.readouterr().err
        assert bad[0] in err and "Traceback" not in err


def test_frame_names_for_a_pose_table(noisy_csv, tmp_path, capsys):
    _, p = noisy_csv
    assert main(["calibrate", str(p), "--out", str(tmp_path / "a"), "--frame-name", "tcp=tool0"]) == 0
    assert "--frame-id tool0 --child-frame-id wrist" in (tmp_path / "a" / "ros2_static_tf.sh").read_text()
    assert main(["calibrate", str(p), "--out", str(tmp_path / "b"), "--frame-name", "camera=c"]) == 2
    assert "camera" in _err(capsys) and not (tmp_path / "b" / "calibration.yaml").exists()


def test_image_level_options_on_a_pose_table_are_named_not_ignored(noisy_csv, tmp_path, capsys):
    _, p = noisy_csv
    out = tmp_path / "o"
    assert main(["calibrate", str(p), "--out", str(out), "--refine-intrinsics", "--loss", "cauchy",
                 "--detector-param", "minMarkers=2"]) == 2
    err = _err(capsys)
    assert "--refine-intrinsics, --detector-param, --loss apply to images" in err and "pose table" in err, err
    assert not (out / "calibration.yaml").exists()
    assert main(["calibrate", str(p), "--out", str(out), "--min-corners", "6"]) == 2
    assert "--min-corners applies to images" in _err(capsys)


def test_every_image_level_option_is_checked_on_pose_tables():
    import argparse

    from hybrid_handeye.calibrate import calibrate_cmd

    parser = argparse.ArgumentParser()
    calibrate_cmd.add_arguments(parser)
    group = next(g for g in parser._action_groups if g.title.startswith("image-level"))
    assert {a.dest for a in group._group_actions} == set(calibrate_cmd.IMAGE_OPTIONS)

"""A first-time user's mistakes, through the real dispatcher (acquire.cli.main): every bad input is
exit 2 with a one-paragraph message that names the file, the line/field and the fix (never a
traceback, never exit 1), or exit 0 with a correct answer."""


import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate import simulate as S
from hybrid_handeye.calibrate.posetable import write_pose_table


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    sim = S.simulate_paper(3, noise="medium", rng=31)
    p = write_pose_table(tmp_path_factory.mktemp("t") / "T.csv", sim.data)
    return sim, p


def _rows(p):
    lines = p.read_text().splitlines()
    return lines[0], lines[1:]


def _calibrate(capsys, *argv, report=False):
    rc = main(["calibrate", *map(str, argv)] + ([] if report else ["--no-report"]))
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.out, " ".join(cap.err.split())


def _assert_close(out_dir, sim, rot_deg=0.3, t_mm=3.0):
    d = yaml.safe_load((out_dir / "calibration.yaml").read_text())
    for cam, T_true in (("wrist", sim.X), ("fixed", sim.Y)):
        er, et = tf.pose_error(np.array(d["cameras"][cam]["matrix"]), T_true)
        assert np.degrees(er) < rot_deg and et * 1e3 < t_mm
    return d


# ------------------------------------------------------------------------------ pose table
def _edit(p, tmp_path, name, header=None, row=None, text=None):
    hdr, rows = _rows(p)
    if header is not None:
        hdr = header(hdr)
    if row is not None:
        rows = [row(i, r) for i, r in enumerate(rows)]
    out = tmp_path / name
    out.write_text(text(hdr, rows) if text else hdr + "\n" + "\n".join(rows) + "\n")
    return out


def _field(i_row, col, value):
    def f(i, r):
        if i != i_row:
            return r
        parts = r.split(",")
        parts[col] = value
        return ",".join(parts)
    return f


def test_huge_group_label_is_a_user_error(table, tmp_path, capsys):
    sim, p = table
    bad = _edit(p, tmp_path, "g.csv", row=_field(4, 0, "1e30"))
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "g.csv, line 6" in err and "'group'" in err


def test_huge_number_names_the_column_without_numpy_warnings(table, tmp_path, capsys):
    sim, p = table
    bad = _edit(p, tmp_path, "h.csv", row=_field(2, 2, "1e300"))
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "h.csv, line 4" in err and "'ay'" in err
    assert "RuntimeWarning" not in err and "overflow" not in err


@pytest.mark.parametrize("sep,word", [("\t", "tab"), (";", "semicolon")])
def test_other_separators_are_named(table, tmp_path, capsys, sep, word):
    sim, p = table
    bad = _edit(p, tmp_path, "s.csv", text=lambda h, rows: "\n".join([h] + rows).replace(",", sep) + "\n")
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "s.csv, line 1" in err and word in err and "comma" in err
    assert "missing:" not in err


def test_trailing_commas_are_tolerated(table, tmp_path, capsys):
    sim, p = table
    good = _edit(p, tmp_path, "tc.csv", header=lambda h: h + ",", row=lambda i, r: r + ",")
    rc, _, err = _calibrate(capsys, good, "--out", tmp_path / "o")
    assert rc == 0, err
    _assert_close(tmp_path / "o", sim)
    good2 = _edit(p, tmp_path, "tc2.csv", row=lambda i, r: r + ",,")
    assert _calibrate(capsys, good2, "--out", tmp_path / "o2")[0] == 0


def test_extra_column_is_named_not_called_a_wrong_order(table, tmp_path, capsys):
    sim, p = table
    bad = _edit(p, tmp_path, "x.csv", header=lambda h: h + ",temperature", row=lambda i, r: r + ",21.5")
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "x.csv, line 1" in err and "temperature" in err and "wrong order" not in err


def test_a_repeated_header_is_named(table, tmp_path, capsys):
    sim, p = table
    bad = _edit(p, tmp_path, "d.csv", text=lambda h, rows: "\n".join([h] + rows[:10] + [h] + rows[10:]) + "\n")
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "d.csv, line 12" in err and "header" in err and "not a number" not in err


def test_non_utf8_comment_is_harmless_and_non_utf8_data_names_the_line(table, tmp_path, capsys):
    sim, p = table
    hdr, rows = _rows(p)
    ok = tmp_path / "latin1.csv"
    ok.write_bytes(("# caf\xe9 calibration\n" + hdr + "\n" + "\n".join(rows) + "\n").encode("latin-1"))
    rc, _, err = _calibrate(capsys, ok, "--out", tmp_path / "o")
    assert rc == 0, err
    bad = tmp_path / "latin1b.csv"
    rows[3] = rows[3].replace(",", ",\xb5", 1)
    bad.write_bytes((hdr + "\n" + "\n".join(rows) + "\n").encode("latin-1"))
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o2")
    assert rc == 2 and "latin1b.csv, line 5" in err and "UTF-8" in err


@pytest.mark.parametrize("kind", ["crlf", "bom", "quoted", "spaces"])
def test_harmless_formatting_variants_solve_correctly(table, tmp_path, capsys, kind):
    sim, p = table
    hdr, rows = _rows(p)
    f = tmp_path / f"{kind}.csv"
    if kind == "crlf":
        f.write_bytes(("\r\n".join([hdr] + rows) + "\r\n").encode())
    elif kind == "bom":
        f.write_bytes(("\ufeff" + "\n".join([hdr] + rows) + "\n").encode())
    elif kind == "quoted":
        f.write_text("\n".join(",".join(f'"{x}"' for x in line.split(",")) for line in [hdr] + rows) + "\n")
    else:
        f.write_text("\n".join(", ".join(line.split(",")) for line in [hdr] + rows) + "\n")
    rc, _, err = _calibrate(capsys, f, "--out", tmp_path / "o")
    assert rc == 0, err
    _assert_close(tmp_path / "o", sim)


# ------------------------------------------------------------------------------ --out
def test_out_is_an_existing_file(table, tmp_path, capsys):
    sim, p = table
    f = tmp_path / "afile"
    f.write_text("keep me")
    rc, _, err = _calibrate(capsys, p, "--out", f)
    assert rc == 2 and str(f) in err and "--out" in err and f.read_text() == "keep me"


def test_out_where_calibration_yaml_is_a_directory(table, tmp_path, capsys):
    sim, p = table
    (tmp_path / "o" / "calibration.yaml").mkdir(parents=True)
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o")
    assert rc == 2 and "calibration.yaml" in err


def test_out_that_cannot_be_created(table, tmp_path, capsys):
    sim, p = table
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    rc, _, err = _calibrate(capsys, p, "--out", blocker / "sub")
    assert rc == 2 and "blocker" in err and "--out" in err


# ------------------------------------------------------------------------------ --initial-guess
def _guess(tmp_path, X, Y, name="g.yaml"):
    g = tmp_path / name
    g.write_text(yaml.safe_dump({"X": np.asarray(X).tolist(), "Y": np.asarray(Y).tolist()}))
    return g


def test_initial_guess_is_a_directory(table, tmp_path, capsys):
    sim, p = table
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "paper", "--initial-guess", tmp_path)
    assert rc == 2 and "directory" in err and str(tmp_path) in err


@pytest.mark.parametrize("what", ["reflection", "scaled", "zero", "last_row"])
def test_non_rigid_initial_guess_is_refused(table, tmp_path, capsys, what):
    sim, p = table
    X = sim.X.copy()
    if what == "reflection":
        X[:3, 0] *= -1
    elif what == "scaled":
        X[:3, :3] *= 2.0
    elif what == "zero":
        X[:3, :3] = 0.0
    else:
        X[3] = [1.0, 1.0, 1.0, 1.0]
    g = _guess(tmp_path, X, sim.Y)
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "paper", "--initial-guess", g)
    assert rc == 2 and "g.yaml" in err and " X " in f" {err} ".replace(":", " ")
    assert not (tmp_path / "o" / "calibration.yaml").exists()


def test_rough_table_one_guess_is_still_accepted(table, tmp_path, capsys):
    sim, p = table
    g = tmp_path / "t1.yaml"
    rows = [[-0.9525, 0.1851, -0.2419, 0.003], [-0.1081, -0.9478, -0.2998, 0.022],
            [-0.2848, -0.2594, 0.9228, -0.048], [0, 0, 0, 1]]  # Table I, rounded to 4 digits
    g.write_text(yaml.safe_dump({"X": rows, "Y": S.paper_initial_guess()[1].tolist()}))
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "paper", "--initial-guess", g)
    assert rc == 0, err
    _assert_close(tmp_path / "o", sim)


def test_initial_guess_in_millimetres_is_named(table, tmp_path, capsys):
    sim, p = table
    X = sim.X.copy()
    X[:3, 3] *= 1000.0
    X[2, 3] = -50.0 * 1000
    g = _guess(tmp_path, X, sim.Y)
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "paper", "--initial-guess", g)
    assert rc == 2 and "millimetres" in err and "X" in err


def test_wrong_shape_guess_says_its_shape(table, tmp_path, capsys):
    sim, p = table
    g = _guess(tmp_path, np.eye(3), sim.Y)
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--initial-guess", g)
    assert rc == 2 and "3x3" in err and "4x4" in err


def test_garbage_yaml_guess_is_one_paragraph(table, tmp_path, capsys):
    sim, p = table
    g = tmp_path / "bad.yaml"
    g.write_text("X: [[1, 0, 0, 0],\n  [0, 1\nY: {{{\n")
    rc = main(["calibrate", str(p), "--out", str(tmp_path / "o"), "--initial-guess", str(g)])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.yaml" in err and "line" in err and "^" not in err
    assert "\n\n" not in err.strip() and len(err.strip().splitlines()) <= 4


def test_paper_not_converging_from_the_users_guess_is_not_a_silent_answer(table, tmp_path, capsys, monkeypatch):
    sim, p = table
    import hybrid_handeye.calibrate.solvers.paper as paper

    monkeypatch.setattr(paper, "MAX_ITERATIONS", 2)  # Table I's guess needs ~5: stopped short of convergence
    g = _guess(tmp_path, *S.paper_initial_guess())
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "paper", "--initial-guess", g)
    assert rc == 2 and "converge" in err and "g.yaml" in err and "--method auto" in err
    assert not (tmp_path / "o" / "calibration.yaml").exists()
    monkeypatch.undo()
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "paper", "--initial-guess", g)
    assert rc == 0, err
    _assert_close(tmp_path / "o", sim)


@pytest.mark.parametrize("method", ["closed-form", "two-step"])
def test_an_unused_initial_guess_is_said(table, tmp_path, capsys, method):
    sim, p = table
    g = _guess(tmp_path, *S.paper_initial_guess())
    rc, out, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", method, "--initial-guess", g)
    assert rc == 0, err
    assert "initial guess" in out and "not use" in out


# ------------------------------------------------------------------------------ frame mix-ups
@pytest.mark.parametrize("mixup,words", [
    ("inverse_b", "b* columns are T_board_wrist"),
    ("inverse_c", "c* columns are T_board_fixed"),
    ("swap_bc", "b* and c* columns are swapped"),
    ("inverse_a", "a* columns are T_tcp_base"),
])
@pytest.mark.parametrize("method", ["auto", "closed-form"])
def test_a_frame_mixup_is_named_instead_of_a_wrong_answer(table, tmp_path, capsys, mixup, words, method):
    from hybrid_handeye.calibrate.posedata import PoseData

    sim, _ = table
    d = sim.data
    A, B, C = d.A, d.B, d.C
    if mixup == "inverse_b":
        B = tf.inv_T(B)
    elif mixup == "inverse_c":
        C = tf.inv_T(C)
    elif mixup == "swap_bc":
        B, C = C, B
    else:
        A = tf.inv_T(A)
    p = write_pose_table(tmp_path / "mix.csv", PoseData(A, B, C, d.groups))
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", method)
    assert rc == 2 and "mix.csv" in err and "do not fit" in err and words in err
    assert not (tmp_path / "o" / "calibration.yaml").exists()


def test_high_noise_and_a_few_outliers_are_not_called_inconsistent(tmp_path, capsys):
    from hybrid_handeye.calibrate.posedata import PoseData

    sim = S.simulate_paper(3, noise="high", rng=5)
    B = sim.data.B.copy()
    B[[3, 17], :3, 3] += [0.08, 0.0, 0.0]  # two samples 8 cm off
    p = write_pose_table(tmp_path / "hi.csv", PoseData(sim.data.A, B, sim.data.C, sim.data.groups))
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o")
    assert rc == 0, err
    _assert_close(tmp_path / "o", sim, rot_deg=0.5, t_mm=5.0)


def test_samples_in_the_wrong_group_fail_two_step_with_advice(table, tmp_path, capsys):
    from hybrid_handeye.calibrate.posedata import PoseData

    sim, _ = table
    g = sim.data.groups.copy()
    g[12] = 0  # group 1's sample labelled group 0: the board "moved" inside group 0
    p = write_pose_table(tmp_path / "wg.csv", PoseData(sim.data.A, sim.data.B, sim.data.C, g))
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "two-step")
    if rc == 0:  # the baseline may absorb it; then the answer must still be right
        _assert_close(tmp_path / "o", sim, rot_deg=1.0, t_mm=10.0)
    else:
        assert rc == 2 and "did not move within a group" in err and "--method auto" in err
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o2", "--method", "auto")
    assert rc == 0, err
    _assert_close(tmp_path / "o2", sim)


def test_a_pose_table_gets_the_report_the_contract_promises(table, tmp_path, capsys):
    sim, p = table
    rc, out, err = _calibrate(capsys, p, "--out", tmp_path / "o", report=True)
    assert rc == 0, err
    html = (tmp_path / "o" / "report.html").read_text()
    assert "wrist" in html and "fixed" in html and "report.html" in out
    _assert_close(tmp_path / "o", sim)
    assert _calibrate(capsys, p, "--out", tmp_path / "n")[0] == 0
    assert not (tmp_path / "n" / "report.html").exists()


@pytest.mark.parametrize("method", ["auto", "closed-form"])
def test_a_bad_sample_is_named_by_its_line(table, tmp_path, capsys, method):
    from hybrid_handeye.calibrate.posedata import PoseData

    sim, _ = table
    B = sim.data.B.copy()
    B[7, :3, 3] += [0.05, 0.0, 0.0]  # the 8th sample: line 9 (after the header)
    p = write_pose_table(tmp_path / "o7.csv", PoseData(sim.data.A, B, sim.data.C, sim.data.groups))
    rc, out, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", method)
    assert rc == 0, err
    warn = " ".join(out.split())
    assert "line 9 of" in warn or "line 9:" in warn
    clean = write_pose_table(tmp_path / "clean.csv", sim.data)
    rc, out, _ = _calibrate(capsys, clean, "--out", tmp_path / "o2", "--method", method)
    assert rc == 0 and "line" not in out


@pytest.mark.parametrize("col", [1, 7, 13])
def test_an_all_zero_pose_is_not_taken_for_a_pose(table, tmp_path, capsys, col):
    sim, p = table

    def zero(i, r):
        if i != 5:
            return r
        parts = r.split(",")
        parts[col:col + 6] = ["0"] * 6
        return ",".join(parts)
    bad = _edit(p, tmp_path, "z.csv", row=zero)
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "z.csv, line 7" in err and "all zeros" in err and "leave the sample out" in err


def test_two_step_on_one_sample_groups_says_to_record_more_per_group(table, tmp_path, capsys):
    from hybrid_handeye.calibrate.posedata import PoseData

    sim, _ = table
    d = sim.data
    p = write_pose_table(tmp_path / "singles.csv", PoseData(d.A, d.B, d.C, np.arange(len(d))))
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "two-step")
    assert rc == 2 and "the largest has 1 sample" in err and "group column" in err
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", "auto")
    assert rc == 0, err
    _assert_close(tmp_path / "o", sim, rot_deg=0.5, t_mm=5.0)


def test_an_unreadable_pose_table_is_a_message(table, tmp_path, capsys, monkeypatch):
    from pathlib import Path

    sim, p = table

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", denied)  # (running as root, chmod would not stop us)
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o")
    assert rc == 2 and "T.csv cannot be read: Permission denied" in err


@pytest.mark.parametrize("scale", [100.0, 1000.0])
def test_centimetres_and_millimetres_are_named(table, tmp_path, capsys, scale):
    sim, p = table

    def scaled(i, r):
        parts = r.split(",")
        parts[7:10] = [repr(float(x) * scale) for x in parts[7:10]]
        return ",".join(parts)
    bad = _edit(p, tmp_path, "u.csv", row=scaled)
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "o")
    assert rc == 2 and "u.csv, line 2" in err and "centimetres" in err and "bx,by,bz" in err


def test_a_bad_input_leaves_no_empty_output_folder(tmp_path, capsys):
    bad = tmp_path / "empty.csv"
    bad.write_text("")
    rc, _, err = _calibrate(capsys, bad, "--out", tmp_path / "new" / "out")
    assert rc == 2 and "empty.csv" in err and not (tmp_path / "new").exists()


@pytest.mark.parametrize("method", ["auto", "ml", "closed-form", "paper", "two-step"])
def test_calibration_yaml_follows_the_contract_key_by_key(table, tmp_path, capsys, method):
    from scipy.spatial.transform import Rotation

    sim, p = table
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--method", method)
    assert rc == 0, err
    d = _assert_close(tmp_path / "o", sim, rot_deg=0.5, t_mm=5.0)
    ran = "ml" if method == "auto" else method  # auto on a pose table is the pose-level ML
    assert d["method"] == ran and d["samples_used"] == len(sim.data) and isinstance(d["samples_used"], int)
    for cam, parent in (("wrist", "tcp"), ("fixed", "base")):
        c = d["cameras"][cam]
        assert c["mount"] == cam and c["parent"] == parent
        M = np.array(c["matrix"])
        assert M.shape == (4, 4) and np.array_equal(M[3], [0, 0, 0, 1])
        assert np.array_equal(M[:3, 3], c["translation_m"])
        q = np.array(c["quaternion_xyzw"])  # scipy's as_quat is x, y, z, w: an independent check of the order
        assert np.allclose(Rotation.from_quat(q).as_matrix(), M[:3, :3], atol=1e-12)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        if ran == "ml":
            s = c["sigma"]
            assert set(s) == {"rotation_deg", "translation_mm"} and all(0 < v < 5 for v in s.values())


def test_a_recording_cut_off_before_its_first_sample_says_so_and_points_to_recover(tmp_path, capsys):
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "sim_2x10.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sample.read_bytes()[:5000])  # the session metadata, no complete sample
    assert main(["calibrate", str(cut), "--out", str(tmp_path / "o"), "--no-report"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "Traceback" not in err and "holds no samples" not in err
    assert "is cut off" in err and f"handeye recover {cut} OUT.mcap" in err, err
    assert not (tmp_path / "o" / "calibration.yaml").exists()


# ------------------------------------------------------------------------------ capture folder
@pytest.mark.parametrize("edit, says", [
    (lambda lines: lines[:6] + [lines[0]] + lines[6:], "samples.csv, line 7: repeats the header row"),
    (lambda lines: lines[:1] + [",".join(v[:2] + [repr(float(x) * 1000) for x in v[2:5]] + v[5:])
                                for v in (ln.split(",") for ln in lines[1:])],
     "samples.csv, line 2: the translation x,y,z is 1397 m away: are these millimetres"),
], ids=["two-logs-pasted", "millimetres"])
def test_a_capture_folder_with_a_bad_samples_csv_is_a_message(tmp_path, capsys, edit, says):
    """The shipped UR5 capture folder with its samples.csv spoilt: exit 2 and the line, before any image is read."""
    from pathlib import Path

    real = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "ur5_wrist_chessboard"
    d = tmp_path / "capture"
    (d / "images").mkdir(parents=True)
    (d / "images" / "wrist").symlink_to(real / "images" / "wrist", target_is_directory=True)
    (d / "rig.yaml").write_text((real / "rig.yaml").read_text())
    (d / "samples.csv").write_text("\n".join(edit((real / "samples.csv").read_text().splitlines())) + "\n")
    rc, _, err = _calibrate(capsys, d, "--out", tmp_path / "o")
    assert rc == 2 and says in err and str(d / "samples.csv") in err, err
    assert "integers" not in err and not (tmp_path / "o").exists()


def test_validate_on_a_pose_table_is_named(table, tmp_path, capsys):
    """--validate predicts board corners, which a pose table does not hold: exit 2, nothing written."""
    _, p = table
    rc, _, err = _calibrate(capsys, p, "--out", tmp_path / "o", "--validate", "3")
    assert rc == 2 and "--validate applies to images" in err and not (tmp_path / "o").exists(), err


@pytest.mark.parametrize("encoding, name", [("utf-16", "UTF-16LE"), ("utf-16-be", "UTF-16BE"),
                                            ("utf-16-le", "UTF-16LE")])
def test_a_utf16_table_is_named_with_its_fix_not_called_binary(table, tmp_path, capsys, encoding, name):
    _, p = table
    wide = tmp_path / "wide.csv"
    wide.write_bytes(p.read_text().encode(encoding))
    rc, _, err = _calibrate(capsys, wide, "--out", tmp_path / "o")
    assert rc == 2 and "wide.csv" in err and f"is {name} text, not UTF-8" in err and "binary" not in err
    assert f"iconv -f {name} -t UTF-8 wide.csv" in err and not (tmp_path / "o").exists()


def test_two_step_andreff_far_from_park_is_warned_and_a_close_method_is_not(tmp_path, capsys):
    sim = S.simulate_paper(5, noise="medium", rng=1)
    p = write_pose_table(tmp_path / "poses.csv", sim.data)
    said = {}
    for method in ("andreff", "daniilidis"):
        rc, out, err = _calibrate(capsys, p, "--out", tmp_path / method, "--method", "two-step",
                                  "--handeye-method", method)
        assert rc == 0, err
        said[method] = " ".join(out.split())
    assert "andreff hand-eye method's X fits" in said["andreff"] and "prefer --handeye-method park" in said["andreff"]
    assert "fits the arm's and the camera's relative motions" not in said["daniilidis"]
    doc = yaml.safe_load((tmp_path / "andreff" / "calibration.yaml").read_text())
    X = np.asarray(doc["cameras"]["wrist"]["matrix"])
    assert np.linalg.norm(X[:3, 3] - sim.X[:3, 3]) > 2e-3  # the warned answer is indeed off


def test_two_step_andreff_on_the_shipped_recording_falls_back_to_park_with_a_message(tmp_path, capsys):
    from pathlib import Path

    rec = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "sim_2x10.mcap"
    args = ["calibrate", str(rec), "--method", "two-step", "--no-report", "--quiet"]
    assert main(args + ["--out", str(tmp_path / "a"), "--handeye-method", "andreff"]) == 0
    cap = capsys.readouterr()
    said = " ".join(cap.out.split())
    assert "Traceback" not in cap.err and "andreff hand-eye method failed on every group" in said
    assert "X is the park method's instead" in said
    assert main(args + ["--out", str(tmp_path / "p"), "--handeye-method", "park"]) == 0

    def wrist(d):
        return np.asarray(yaml.safe_load((tmp_path / d / "calibration.yaml").read_text())["cameras"]["wrist"]["matrix"])

    assert np.allclose(wrist("a"), wrist("p"), atol=1e-12)


@pytest.mark.parametrize("argv, says", [
    (["--seed", "-5"], "--seed must be a whole number >= 0, got -5"),
    (["--moves-per-group", "1000"], "--moves-per-group must be 3 to 100 arm moves per board pose"),
])
def test_demo_options_out_of_range_name_the_option_not_the_internal_rig_file(tmp_path, capsys, argv, says):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *argv]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert says in err and "rig.yaml" not in err and not out.exists()


def test_a_rig_planning_too_many_moves_is_refused_before_any_motion(tmp_path, capsys):
    from hybrid_handeye.drivers.sim.example import example_rig

    raw = example_rig(640, 480)
    raw["plan"] = {"moves_per_group": 1000}
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(raw))
    assert main(["acquire", "--rig", str(rig), "--dry-run"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "plan.moves_per_group" in err and "1000" in err and "100" in err


def test_acquire_out_without_mcap_extension_is_refused_before_anything_is_written(tmp_path, capsys):
    from hybrid_handeye.drivers.sim.example import example_rig

    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(example_rig(640, 480)))
    out = tmp_path / "rec_no_ext"
    assert main(["acquire", "--rig", str(rig), "--out", str(out), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"--out {out} does not end in .mcap" in err and f"Give --out {out}.mcap" in err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["rig.yaml"]

"""``handeye demo``: a reduced run end to end (acquisition -> MCAP -> image-level solve -> report),
its result against the simulated truth, and the printed errors being the true errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire import demo
from hybrid_handeye.acquire.cli import main

GROUPS, MOVES = 2, 6


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    import contextlib
    import io

    out = tmp_path_factory.mktemp("demo")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["demo", "--out", str(out), "--groups", str(GROUPS), "--moves-per-group", str(MOVES),
                     "--seed", "3"])
    return code, out, buf.getvalue()


def _truth() -> dict[str, np.ndarray]:
    return {n: np.asarray(c["true_pose"], dtype=float) for n, c in demo.DEMO_RIG["cameras"].items()}


def test_demo_runs_end_to_end(demo_run):
    code, out, text = demo_run
    assert code == 0, text
    for name in ("demo.mcap", "calibration.yaml", "report.html", "report.md", "rig.yaml", "ros2_static_tf.sh",
                 "calibration.urdf.xacro", "calibration.json"):
        assert (out / name).is_file(), name
    assert any((out / "report_files").glob("worst_view_*.jpg"))
    # the recording holds the session: every group, the planned number of samples per group
    from hybrid_handeye.recordings.reader import open_recording

    rec = open_recording(out / "demo.mcap")
    samples = rec.samples(load_images=False)
    assert sorted({s.group for s in samples}) == list(range(GROUPS))
    assert len(samples) >= GROUPS * (MOVES - 1)
    # The solve recovers the simulated truth (rendered 960x540 images, 12 samples) as well as a real
    # cell allows: the demo's arm has a real UR5's pose error (robot.sim.kinematic_error, ~0.75 mm /
    # 0.055 deg RMS expected, drivers/sim/robot_settings.py), which the image-level solve cannot
    # beat, so the bound is twice that and not 5 of the reported 1-sigma (which leaves out the
    # robot's share until the errors-in-variables solve of issue 10 lands).
    cal = yaml.safe_load((out / "calibration.yaml").read_text())
    for name, T in _truth().items():
        # the truth is the camera's mount: the physical transform where the kinematics were corrected
        cam = cal["cameras"][name]
        rot, t = tf.pose_error(np.asarray(cam.get("physical", cam)["matrix"]), T)
        sig = cal["cameras"][name]["sigma"]
        assert np.degrees(rot) < 0.15, (name, np.degrees(rot), sig)
        assert t * 1e3 < 2.0, (name, t * 1e3, sig)
    assert str(out / "report.html") in text or "report.html" in text


def test_the_demo_arm_reports_through_its_factory_calibration_and_the_solve_takes_its_table(demo_run):
    from hybrid_handeye import kinematics
    from hybrid_handeye.calibrate.bundle.arm_models import consistency
    from hybrid_handeye.recordings.reader import open_recording

    code, out, _ = demo_run
    assert code == 0
    samples = open_recording(out / "demo.mcap").samples(load_images=False)
    Q, A = np.array([s.joints for s in samples]), np.array([s.T_base_tcp for s in samples])
    mm, deg = consistency(kinematics.UR5, Q, A, np.eye(4))
    assert 0.5 < mm < 15.0 and deg < 2.0, (mm, deg)  # the controller's table, not the nominal one
    kin = yaml.safe_load((out / "calibration.yaml").read_text())["robot_kinematics"]
    assert kin["model"] == "UR5" and kin["mode"] == "auto", kin  # the arm's table, its error modelled


def test_printed_errors_are_the_true_errors(demo_run):
    code, out, text = demo_run
    assert code == 0
    cal = yaml.safe_load((out / "calibration.yaml").read_text())
    for name, T in _truth().items():
        m = re.search(rf"^\s+{name}\s+(wrist|fixed)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$", text, re.M)
        assert m, text
        # the truth is the camera's mount: the physical transform where the kinematics were corrected
        cam = cal["cameras"][name]
        rot, t = tf.pose_error(np.asarray(cam.get("physical", cam)["matrix"]), T)
        assert float(m.group(2)) == pytest.approx(np.degrees(rot), abs=1e-4)
        assert float(m.group(4)) == pytest.approx(t * 1e3, abs=1e-3)
        sig = cal["cameras"][name]["sigma"]
        assert float(m.group(3)) == pytest.approx(sig["rotation_deg"], abs=1e-4)
        assert float(m.group(5)) == pytest.approx(sig["translation_mm"], abs=1e-3)


def test_demo_rig_is_seeded_and_valid():
    from hybrid_handeye.acquire.settings import acquire_settings
    from hybrid_handeye.recordings.rig import parse_rig

    a, b = demo.demo_rig(seed=1, groups=3), demo.demo_rig(seed=2, groups=3)
    assert a != b and a == demo.demo_rig(seed=1, groups=3)
    rig = parse_rig(a)
    assert rig.is_simulated and set(rig.cameras) == {"wrist", "fixed"} and a["plan"]["groups"] == 3
    assert demo.DEMO_RIG["plan"]["groups"] == demo.DEFAULT_GROUPS  # the built-in copy is not modified
    acquire_settings(rig)  # every section and key is one a session reads
    from hybrid_handeye.drivers.sim.robot_settings import SimRobotSettings

    sims = [SimRobotSettings.parse(r["robot"]).sim for r in (a, b)]  # the seed reaches the arm, its
    assert sims[0].seed == 1 and sims[1].seed == 2  # reading noise and the operator's placements
    assert sims[0].kinematic_seed != sims[1].kinematic_seed
    assert sims[0].factory_seed != sims[1].factory_seed and sims[0].factory_error.kinematic  # its own table


def test_bad_arguments_exit_2(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--groups", "0"]) == 2
    assert "--groups" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["demo", "--out", str(f)]) == 2
    assert "is a file" in capsys.readouterr().err


def test_an_earlier_demo_folder_is_refused_and_kept(demo_run, capsys):
    code, out, _ = demo_run
    before = (out / "demo.mcap").read_bytes(), (out / "calibration.yaml").read_bytes()
    assert main(["demo", "--out", str(out), "--groups", "1"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "--force" in err and "new folder (--out" in err and "demo.mcap" in err
    assert ((out / "demo.mcap").read_bytes(), (out / "calibration.yaml").read_bytes()) == before


def test_ctrl_c_in_a_forced_demo_keeps_the_older_recording_and_says_how_to_run_again(tmp_path, capsys, monkeypatch):
    from hybrid_handeye.acquire.session import Session

    out = tmp_path / "d"
    out.mkdir()
    (out / "demo.mcap").write_bytes(b"the older recording")
    (out / "calibration.yaml").write_text("method: auto\n")
    write = Session.write

    def write_then_interrupt(self, cap):
        write(self, cap)
        if self.summary.samples >= 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(Session, "write", write_then_interrupt)
    assert main(["demo", "--out", str(out), "--force", "--groups", "1", "--moves-per-group", "3"]) == 130
    text = " ".join(capsys.readouterr().out.split())
    assert "interrupted: 2 samples are safe in" in text and "demo.partial.mcap" in text
    assert f"handeye demo --out {out} --force" in text and "--resume" not in text
    assert (out / "demo.mcap").read_bytes() == b"the older recording"
    assert (out / "calibration.yaml").read_text() == "method: auto\n"


def _run_small(out, seed: int):
    """The demo's pipeline at its smallest whole path: two board poses (the live estimate, a
    second placement, the multi-group solve) of three moves each."""
    import json

    from hybrid_handeye.recordings.reader import open_recording

    demo.run_demo(out, 2, seed, moves_per_group=3, progress=lambda line: None)
    with open_recording(out / demo.RECORDING) as rec:
        samples = rec.samples(load_images=True)
    return json.loads((out / "calibration.json").read_text()), samples


def test_the_same_seed_gives_the_same_recording_and_result_and_another_seed_does_not(tmp_path):
    # the simulated clock is virtual: the reading noise, frames and controller times follow the
    # simulation, not the host's scheduling (a busy machine, a slower second run)
    cal_a, rec_a = _run_small(tmp_path / "a", seed=5)
    cal_b, rec_b = _run_small(tmp_path / "b", seed=5)
    assert cal_a == cal_b  # every number of calibration.json, exactly
    assert len(rec_a) == len(rec_b) >= 2 * 3
    for x, y in zip(rec_a, rec_b):
        assert (x.group, x.index, x.controller_time_s) == (y.group, y.index, y.controller_time_s)
        np.testing.assert_array_equal(x.T_base_tcp, y.T_base_tcp)  # the arm's reading noise too
        np.testing.assert_array_equal(x.joints, y.joints)
        for name, view in x.views.items():
            assert bytes(view.image) == bytes(y.views[name].image), (x.index, name)  # the same pixels
    cal_c, _ = _run_small(tmp_path / "c", seed=6)
    for name in cal_a["cameras"]:
        a, c = np.asarray(cal_a["cameras"][name]["matrix"]), np.asarray(cal_c["cameras"][name]["matrix"])
        assert np.abs(a[:3, 3] - c[:3, 3]).max() > 1e-6, name  # another seed: another arm, noise and placements

"""Replay the shipped sample recordings (recordings/samples/*.mcap, made by the simulated rig
with `python -m tests.support.samples`) through the user's commands: inspect, then calibrate with
every method; the result must agree with the simulated truth the recording carries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire import cli
from hybrid_handeye.recordings.reader import open_recording

SAMPLES = sorted((Path(__file__).resolve().parents[1] / "recordings" / "samples").glob("*.mcap"))


def test_there_are_sample_recordings():
    assert SAMPLES, "recordings/samples/ has no .mcap: run python -m tests.support.samples"


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.name)
def test_inspect_reads_the_whole_sample(path, capsys):
    assert cli.main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    rec = open_recording(path)
    assert rec.complete and not rec.warnings
    assert str(len(rec.samples(load_images=False))) in out


@pytest.mark.parametrize("method", ["auto", "ml", "closed-form", "paper", "two-step"])
@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.name)
def test_calibrating_the_sample_recovers_the_simulated_truth(path, method, tmp_path, capsys):
    truth = open_recording(path).meta.extra["sim_truth"]
    out = tmp_path / method
    assert cli.main(["calibrate", str(path), "--out", str(out), "--method", method, "--no-report"]) == 0
    result = yaml.safe_load((out / "calibration.yaml").read_text())
    assert result["method"] == method
    # image-level (auto) is the accurate one; the pose-level methods on PnP poses are coarser
    rot_tol_deg, t_tol_mm = (0.05, 0.5) if method == "auto" else (0.1, 1.5)
    for name, cam in result["cameras"].items():
        T_true = np.asarray(truth[name]["matrix"])
        assert cam["parent"] == truth[name]["parent"]
        r, t = tf.pose_error(np.asarray(cam["matrix"]), T_true)
        assert np.degrees(r) < rot_tol_deg and t * 1e3 < t_tol_mm, (name, np.degrees(r), t * 1e3)
        if method == "auto":
            # and the reported 1-sigma is honest to a factor of a few
            assert t * 1e3 < 6 * cam["sigma"]["translation_mm"] + 0.05


def test_frame_names_reach_the_ros_exports(tmp_path, capsys):
    path = SAMPLES[0]
    out = tmp_path / "o"
    assert cli.main(["calibrate", str(path), "--out", str(out), "--frame-name", "tcp=tool0",
                     "--frame-name", "wrist=wrist_optical"]) == 0
    script = (out / "ros2_static_tf.sh").read_text()
    assert "--frame-id tool0 --child-frame-id wrist_optical" in script
    assert "--frame-id base --child-frame-id fixed" in script
    for bad in (["--frame-name", "tcp"], ["--frame-name", "tcp=tool 0"]):
        assert cli.main(["calibrate", str(path), "--out", str(tmp_path / "x"), *bad]) == 2
        assert "--frame-name" in capsys.readouterr().err
    assert cli.main(["calibrate", str(path), "--out", str(tmp_path / "y"), "--frame-name", "elbow=e"]) == 2
    err = capsys.readouterr().err
    assert "elbow" in err and "Traceback" not in err
    assert not (tmp_path / "y" / "calibration.yaml").exists()  # refused before any work


def test_image_level_calibrate_says_where_the_report_is(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["calibrate", str(SAMPLES[0]), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "report:" in printed and str(out / "report.html") in printed and (out / "report.html").exists()

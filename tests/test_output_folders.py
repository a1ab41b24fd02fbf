"""Output folders: a finished result is never mixed with an older one, a recording is never
overwritten (issue 12)."""

from __future__ import annotations

import pytest
import yaml
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate import simulate as S
from hybrid_handeye.calibrate.output import STAGE_PREFIX, staged_output
from hybrid_handeye.calibrate.posetable import write_pose_table


@pytest.fixture(scope="module")
def csv(tmp_path_factory):
    return write_pose_table(tmp_path_factory.mktemp("csv") / "poses.csv", S.simulate_paper(4, noise="low", rng=5).data)


def _method(out):
    return yaml.safe_load((out / "calibration.yaml").read_text())["method"]


def _tree(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_calibrate_into_a_folder_with_an_earlier_result_exits_2_and_changes_nothing(csv, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["calibrate", str(csv), "--out", str(out)]) == 0
    before = _tree(out)
    capsys.readouterr()
    assert main(["calibrate", str(csv), "--out", str(out), "--method", "closed-form"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"--out {out} already holds an earlier result" in err and "--force" in err and "calibration.yaml" in err
    assert _tree(out) == before and _method(out) == "ml"  # auto on a pose table: the pose-level ML


def test_force_replaces_the_result_and_leaves_the_users_own_files(csv, tmp_path):
    out = tmp_path / "out"
    assert main(["calibrate", str(csv), "--out", str(out)]) == 0
    (out / "report_files" / "my_notes.txt").write_text("mine, beside the figures")
    (out / "notes.txt").write_text("mine")
    def figures():
        return sorted(p.name for p in (out / "report_files").iterdir() if p.name != "my_notes.txt")

    assert figures()  # the report's charts (SVG) and drawn views
    assert main(["calibrate", str(csv), "--out", str(out), "--method", "closed-form", "--force"]) == 0
    assert _method(out) == "closed-form"
    assert (out / "report_files" / "my_notes.txt").read_text() == "mine, beside the figures"
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "report.html").exists() and figures()


def test_a_no_report_run_leaves_no_older_report_or_export_beside_the_new_result(csv, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["calibrate", str(csv), "--out", str(out)]) == 0
    assert (out / "report.html").exists() and (out / "ros2_static_tf.sh").exists() and (out / "report_files").is_dir()
    assert _method(out) == "ml"
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert main(["calibrate", str(csv), "--out", str(out), "--method", "closed-form", "--no-report", "--force"]) == 0
    said = " ".join(capsys.readouterr().out.split())
    assert "--no-report: the earlier result's" in said and "report.html" in said and "will be removed" in said
    assert _method(out) == "closed-form"
    left = sorted(p.name for p in out.iterdir())
    assert left == [".handeye-result", "calibration.yaml", "notes.txt"], left  # old report, figures and exports gone


def test_a_second_run_into_a_folder_in_use_is_refused_and_a_stale_lock_is_taken_over(csv, tmp_path, capsys):
    import subprocess
    import sys

    from hybrid_handeye.calibrate.output import LOCK

    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        (out / LOCK).write_text(f"{holder.pid}\n")
        assert main(["calibrate", str(csv), "--out", str(out)]) == 2
        err = " ".join(capsys.readouterr().err.split())
        assert f"--out {out} is in use" in err and f"process {holder.pid}" in err and "Wait for it" in err
        assert not (out / "calibration.yaml").exists() and (out / LOCK).exists()
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone (a killed run): its lock no longer stops a run, and is cleared after it
    assert main(["calibrate", str(csv), "--out", str(out)]) == 0
    assert (out / "calibration.yaml").exists() and not (out / LOCK).exists()


def test_a_refused_run_creates_no_folder(csv, tmp_path):
    out = tmp_path / "new" / "out"
    assert main(["calibrate", str(csv), "--out", str(out), "--initial-guess", str(tmp_path / "missing.yaml")]) == 2
    assert not out.exists()


def test_an_interrupted_report_leaves_the_older_result_whole(csv, tmp_path, monkeypatch):
    out = tmp_path / "out"
    assert main(["calibrate", str(csv), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    from hybrid_handeye.calibrate import report

    monkeypatch.setattr(report, "write_pose_report", interrupted)
    assert main(["calibrate", str(csv), "--out", str(out), "--method", "closed-form", "--force"]) == 130
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before and _method(out) == "ml"
    assert not list(out.glob(STAGE_PREFIX + "*"))


def test_staged_output_swaps_in_whole_and_drops_on_error(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "calibration.yaml").write_text("old")
    (out / "report.html").write_text("old report")
    (out / "demo.mcap").write_bytes(b"recording")
    with pytest.raises(RuntimeError), staged_output(out) as stage:
        (stage / "calibration.yaml").write_text("new")
        raise RuntimeError("solver died")
    assert (out / "calibration.yaml").read_text() == "old" and (out / "report.html").exists()
    with staged_output(out) as stage:
        (stage / "calibration.yaml").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [".handeye-result", "calibration.yaml", "demo.mcap"]
    assert (out / "calibration.yaml").read_text() == "new" and (out / "demo.mcap").read_bytes() == b"recording"


def test_a_full_disk_during_acquire_names_the_samples_kept_and_the_resume_line(tmp_path, capsys, monkeypatch):
    import errno
    import os

    from hybrid_handeye.drivers.sim.example import example_rig
    from hybrid_handeye.recordings.reader import open_recording
    from hybrid_handeye.recordings.writer import RecordingWriter

    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500}}
    raw["capture"] = {"settle_s": 0.0}
    raw["plan"] = {"groups": 1, "moves_per_group": 6}
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(raw))
    rec = tmp_path / "cell.mcap"
    write = RecordingWriter.write_sample

    def full_disk(self, sample):
        if self.samples_written >= 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
        return write(self, sample)

    monkeypatch.setattr(RecordingWriter, "write_sample", full_disk)
    assert main(["acquire", "--rig", str(rig), "--out", str(rec), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "disk is full" in err and "the 3 samples recorded before are safe" in err
    assert f"--resume {rec}" in err and "Traceback" not in err
    assert len(open_recording(rec).samples(load_images=False)) == 3


def test_a_swap_failing_half_way_puts_the_older_result_back(tmp_path, monkeypatch):
    import errno
    import os

    from hybrid_handeye.calibrate import output

    out = tmp_path / "o"
    with staged_output(out) as stage:
        (stage / "calibration.yaml").write_text("old")
        (stage / "report.html").write_text("old report")
        (stage / "report_files").mkdir()
        (stage / "report_files" / "a.png").write_bytes(b"old png")
    (out / "report_files" / "mine.txt").write_text("mine")
    before = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    real = os.replace
    calls = {"n": 0}

    def failing(src, dst):
        if ".old" not in str(src) and ".old" not in str(dst) and STAGE_PREFIX in str(src):
            calls["n"] += 1
            if calls["n"] == 2:  # the second new file cannot move in
                raise OSError(errno.EIO, "I/O error", str(dst))
        return real(src, dst)

    monkeypatch.setattr(output.os, "replace", failing)
    with pytest.raises(OSError), staged_output(out) as stage:
        (stage / "calibration.yaml").write_text("new")
        (stage / "report.html").write_text("new report")
        (stage / "report_files").mkdir()
        (stage / "report_files" / "a.png").write_bytes(b"new png")
    monkeypatch.setattr(output.os, "replace", real)
    after = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before and not list(out.glob(STAGE_PREFIX + "*"))

"""SIGTERM during a move of a real ``handeye acquire --move`` process against the emulated UR
controller (through the real ur_rtde clients): the arm is stopped with stopL, the recording is
finished and the way to --resume is printed, as after Ctrl-C."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from hybrid_handeye.recordings.reader import open_recording

from tests.fakes.rtde import emulated_controller, wait_until
from tests.test_ur_emulated_session import emulated_rig

pytest.importorskip("rtde_control")
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_during_a_move_stops_the_arm_and_finishes_the_recording(tmp_path, sig):
    raw = emulated_rig("127.0.0.1", plan={"groups": 2, "moves_per_group": 4, "min_angle_deg": 15,
                                          "max_angle_deg": 30})
    raw["motion"]["speed_m_s"] = 0.05  # slow moves: the signal falls during one
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(raw))
    with emulated_controller(rig=str(rig_file), perfect_robot=False) as sp:
        raw["robot"]["host"] = sp.host
        rig_file.write_text(yaml.safe_dump(raw))
        out = tmp_path / "rec.mcap"
        proc = subprocess.Popen([sys.executable, "-m", "hybrid_handeye.acquire.cli", "acquire", "--rig", str(rig_file),
                                 "--out", str(out), "--move"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        try:
            def moving_after_a_sample() -> bool:
                sent = [t for t in sp.command("targets").split(";") if t]
                return len(sent) >= 3 and "movel" in sp.command("program")

            assert wait_until(moving_after_a_sample, 240.0), sp.stderr_text()[-2000:]
            time.sleep(0.3)  # on its way to the third target
            proc.send_signal(sig)
            output, _ = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        commands = sp.command("program").split("commands=", 1)[1]
    assert proc.returncode == 130, output
    assert f"interrupted by {sig.name}:" in output and "--resume" in output, output
    assert "stopl" in commands  # the driver stopped the arm (stopL), not left it to finish
    rec = open_recording(out)
    assert rec.complete  # finished: footer written, readable by the strict reader

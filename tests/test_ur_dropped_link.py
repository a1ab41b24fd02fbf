"""A dropped RTDE link through the real ur_rtde clients and the UR driver, against the emulated
controller. The scenario (tests/support/ur_drop_scenario.py) runs in a process of its own: a crash
inside ur_rtde (1.6.5 dies of a segmentation fault when it hosts a control interface whose link
dropped) then fails this test instead of killing pytest."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hybrid_handeye.drivers.ur_control import ControlProcess

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scenario():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.run([sys.executable, "-m", "tests.support.ur_drop_scenario"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=180)
    steps = {}
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            step = json.loads(line)
            steps[step["step"]] = step
    done = proc.stdout.rstrip().endswith("done")
    return proc.returncode, done, steps, proc.stderr[-3000:]


def test_the_scenario_process_survives_every_drop_and_its_own_exit(scenario):
    code, done, steps, err = scenario
    assert code == 0 and done, f"exit status {code} (a negative one is the signal that killed it)\n{err}"


def test_a_drop_while_idle_is_named_and_a_new_control_process_moves_the_arm(scenario):
    _, _, steps, err = scenario
    idle = steps.get("idle")
    assert idle, err
    # the state stream or the control process (which ends itself on a drop) tells first
    assert ("lost the RTDE connection" in idle["message"] or "lost the control connection (the RTDE link "
            "dropped)" in idle["message"].replace(f" to the UR controller at {idle['host']}", "")), idle
    assert not idle["old_alive"] and "RTDE link dropped" in idle["old_why"]
    # the old process was ended before ur_rtde's own reconnect could stop the program
    assert "state=running" in idle["program_after_drop"] and "stop_script" not in idle["program_after_drop"]
    assert idle["new_process"] and idle["error_mm"] < 1e-3


def test_a_drop_mid_move_pauses_the_session_and_the_move_is_made_after_it(scenario):
    _, _, steps, err = scenario
    move = steps.get("mid_move")
    assert move, err
    assert move["made"] and move["events"] == ["fault", "resume"], move
    assert "lost the RTDE connection" in move["said"][0] or "RTDE link dropped" in move["said"][0]
    assert move["travel_mm"] > 40 and move["error_mm"] < 1.0  # ARRIVED_M: at the target, not short of it


def test_a_crashed_control_interface_is_named_and_replaced(scenario):
    _, _, steps, err = scenario
    crash = steps.get("crash")
    assert crash, err
    assert crash["survived_ctrl_c"]  # the driver can still send stopL after Ctrl-C
    assert "lost the control connection" in crash["message"] and "SIGSEGV" in crash["message"]
    assert crash["error_mm"] < 1e-3
    # closing the driver stopped the control script through the live interface
    assert "ended='stopScript'" in steps["closed"]["program"]


def test_a_control_interface_that_cannot_connect_raises_urrtdes_error():
    import random

    host = f"127.{random.randint(1, 254)}.{random.randint(0, 255)}.{random.randint(1, 254)}"  # nothing listens
    with pytest.raises(RuntimeError) as exc:
        ControlProcess(host, start_timeout_s=20.0)
    assert str(exc.value)  # ur_rtde's own message, e.g. "Connection refused"

"""The emulated UR controller: the real ``rtde_control``/``rtde_receive`` clients drive the simulated
UR5 through ur_rtde's own control script (uploaded to the script port, recognised against the
installed library, its register protocol carried out over RTDE); the register protocol and the
refusals checked in-process."""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.sim import faults
from hybrid_handeye.drivers.sim.controller import protocol as wire
from hybrid_handeye.drivers.sim.controller.modes import STEP_S
from hybrid_handeye.drivers.sim.controller.program import DONE, READY, ControlProgram
from hybrid_handeye.drivers.sim.controller.script import ControlScript, recognise
from hybrid_handeye.drivers.sim.controller.server import RTDEServer
from hybrid_handeye.drivers.sim.controller.sources import robot_state_source
from hybrid_handeye.drivers.sim.robot import SimRobot
from hybrid_handeye.drivers.ur_safety import dashboard_query
from hybrid_handeye.kinematics import ArmKinematics

from tests.fakes.rtde import emulated_controller, free_port, wait_until


def _wait(pred, timeout_s=5.0):
    return wait_until(pred, timeout_s)


@pytest.fixture(scope="module")
def cell():
    import rtde_control
    import rtde_receive

    with emulated_controller() as sp:
        c = rtde_control.RTDEControlInterface(sp.host)
        r = rtde_receive.RTDEReceiveInterface(sp.host)
        try:
            yield sp, c, r
        finally:
            for iface in (c, r):
                iface.disconnect()


def test_real_control_interface_runs_its_script_and_moves_the_simulated_arm(cell):
    sp, c, r = cell
    assert c.isProgramRunning() and "running" in sp.command("program")
    assert r.getRuntimeState() == faults.RUNTIME_STATE_PLAYING
    p = r.getActualTCPPose()
    target = list(p)
    target[0] += 0.04
    target[2] -= 0.03
    assert c.moveL(target, 0.25, 1.2)  # synchronous: returns once the arm is there
    # (the receive interface's latest package may be some cycles older than the control's)
    assert _wait(lambda: np.abs(np.subtract(r.getActualTCPPose(), target)).max() < 1e-6)
    assert c.isSteady()
    assert c.getTCPOffset() == pytest.approx([0.0] * 6)
    # asynchronous: the progress word says running, then finished with the same operation id
    assert c.moveL(p, 0.05, 0.5, True)
    st = c.getAsyncOperationProgressEx()
    assert st.isAsyncOperationRunning() and c.getAsyncOperationProgress() >= 0
    op = st.operationId()
    assert not c.isSteady()
    assert _wait(lambda: not c.getAsyncOperationProgressEx().isAsyncOperationRunning(), 10.0)
    assert c.getAsyncOperationProgressEx().operationId() == op
    assert c.getAsyncOperationProgress() < 0
    assert _wait(lambda: np.abs(np.subtract(r.getActualTCPPose(), p)).max() < 1e-6)
    # stopL halts an asynchronous move short of its target
    far = list(p)
    far[1] += 0.1
    assert c.moveL(far, 0.05, 0.5, True)
    time.sleep(0.3)
    c.stopL(2.0)
    assert not c.getAsyncOperationProgressEx().isAsyncOperationRunning()
    time.sleep(0.05)
    here = r.getActualTCPPose()
    time.sleep(0.1)
    assert r.getActualTCPPose() == pytest.approx(here, abs=1e-9)  # still
    assert 0.005 < here[1] - p[1] < 0.09
    # reach: a pose 3 m away is refused, the current one accepted
    assert c.isPoseWithinSafetyLimits(here)
    assert not c.isPoseWithinSafetyLimits([3.0, 0.0, 0.4] + list(here[3:]))
    assert c.teachMode() and c.endTeachMode()
    done = sp.command("program")
    for name in ("movel", "stopl", "is_pose_within_safety_limits", "is_steady", "get_tcp_offset",
                 "teach_mode", "end_teach_mode"):
        assert name in done


def test_stop_script_faults_power_and_dashboard(cell):
    sp, c, r = cell
    host = sp.host
    c.stopScript()
    assert not c.isProgramRunning()
    assert _wait(lambda: r.getRuntimeState() == faults.RUNTIME_STATE_STOPPED)  # streamed a moment later
    assert c.reuploadScript()
    assert _wait(c.isProgramRunning)  # not at once: the controller starts it a moment later
    # a protective stop ends the program; unlocking and re-uploading resumes
    sp.command("fault protective_stop")
    assert _wait(r.isProtectiveStopped) and _wait(lambda: not c.isProgramRunning())
    assert not c.moveL(r.getActualTCPPose(), 0.1, 0.5)
    # refused within 5 s of the stop (x the tests' delay scale 0.05: 0.25 s), then released
    assert dashboard_query(host, ["unlock protective stop"])["unlock protective stop"].startswith(
        "Cannot unlock protective stop until 5s after occurrence")
    assert _wait(lambda: dashboard_query(host, ["unlock protective stop"])["unlock protective stop"]
                 == "Protective stop releasing")
    assert _wait(lambda: not r.isProtectiveStopped())
    assert c.reuploadScript() and _wait(c.isProgramRunning)
    # recovery mode and e-stops are in the safety words
    sp.command("fault recovery")
    assert _wait(lambda: r.getSafetyMode() == faults.SAFETY_MODE_RECOVERY)
    assert r.getSafetyStatusBits() & faults.SAFETY_BIT_RECOVERY_MODE
    sp.command("clear")
    # power off: robot mode, no program, an upload refused until power on and brake release
    replies = dashboard_query(host, ["power off", "robotmode", "programState"])
    assert replies == {"power off": "Powering off", "robotmode": "Robotmode: POWER_OFF",
                       "programState": "STOPPED rtde_control"}
    assert _wait(lambda: r.getRobotMode() == faults.ROBOT_MODE_POWER_OFF)
    assert not c.isProgramRunning() and not r.getRobotStatus() & faults.ROBOT_STATUS_POWER_ON
    c.reuploadScript()
    assert _wait(lambda: "refused: robot mode POWER_OFF" in sp.command("program"))
    assert not c.isProgramRunning()
    # power on and brake release pass through the modes a UR passes, each for a while: the
    # controller's own mode history (a stream sample may miss the 25 ms POWER_ON of this delay
    # scale on a loaded machine), the dashboard's answer at once, and the stream showing them in order
    seen = []
    replies = dashboard_query(host, ["power on", "robotmode", "brake release"])
    assert replies["power on"] == "Powering on" and replies["brake release"] == "Brake releasing"
    assert replies["robotmode"] == "Robotmode: POWER_ON"
    assert _wait(lambda: seen.append(r.getRobotMode()) or r.getRobotMode() == faults.ROBOT_MODE_RUNNING)
    history = [(float(t), int(m)) for t, m in (w.split(":") for w in sp.command("modes").split()[1:])]
    off = max(i for i, (_, m) in enumerate(history) if m == faults.ROBOT_MODE_POWER_OFF)
    passed = history[off:]
    # POWER_OFF, POWER_ON, BOOTING, BACKDRIVE, RUNNING; no rest in IDLE when the release came while
    # booting (queued), a rest there when the loaded dashboard carried it out after the boot
    order = [3, 4, 2, 5, 6, 7]
    assert [m for _, m in passed] in ([3, 4, 2, 6, 7], order), history
    for (t0, mode), (t1, _) in zip(passed, passed[1:]):  # each passing mode for its time (delay scale)
        if mode in STEP_S:
            assert t1 - t0 == pytest.approx(STEP_S[mode] * sp.delay_scale, rel=1e-6), (mode, passed)
    assert passed[-1][0] - passed[1][0] >= 5.0 * sp.delay_scale * (1 - 1e-6)  # a UR's 5 s, at the tests' pace
    shown = [m for i, m in enumerate(seen) if i == 0 or m != seen[i - 1]]
    assert shown[-1] == faults.ROBOT_MODE_RUNNING
    assert [order.index(m) for m in shown] == sorted(order.index(m) for m in shown), seen  # never back
    assert c.reuploadScript() and _wait(c.isProgramRunning)
    assert dashboard_query(host, ["running", "is in remote control"]) == {
        "running": "Program running: true", "is in remote control": "true"}
    sp.command("script_stop")  # as from the pendant
    assert _wait(lambda: not c.isProgramRunning())
    assert c.reuploadScript() and _wait(c.isProgramRunning)


def test_the_mode_history_keeps_every_passing_mode_however_briefly():
    from hybrid_handeye.drivers.sim.controller.modes import RobotModes

    modes = RobotModes(faults.ROBOT_MODE_POWER_OFF, delay_scale=0.002)  # 1-6 ms a mode
    modes.power_on()
    modes.brake_release()
    time.sleep(0.05)  # nobody reads the mode meanwhile
    history = modes.history()
    assert [m for _, m in history] == [3, 4, 2, 6, 7]
    assert [round((b - a) / 0.002, 6) for (a, _), (b, _) in zip(history[1:], history[2:])] == [0.5, 3.0, 1.5]
    modes.set(faults.ROBOT_MODE_POWER_OFF)
    assert modes.history()[-1][1] == 3 and modes.mode == 3


def test_a_program_other_than_ur_rtdes_script_is_refused(cell):
    sp, _, _ = cell
    with socket.create_connection((sp.host, 30002), timeout=5) as s:
        s.sendall(b"def mine():\n  movej([0, 0, 0, 0, 0, 0])\nend\n")
    assert _wait(lambda: "refused: not ur_rtde's control program" in sp.command("program")
                 or "lines are in the installed ur_rtde" in sp.command("program"))
    assert recognise("def rtde_control():\n  movej([0, 0, 0, 0, 0, 0])\nend\n")[0] is None


# -- in process: the register protocol without a client -----------------------------------------

SCRIPT = ControlScript({"movel": 3, "stopl": 33, "is_pose_within_safety_limits": 36, "is_steady": 47,
                        "get_tcp_offset": 40, "teach_mode": 18, "end_teach_mode": 19, "stop_script": 255,
                        "movej": 1}, int_offset=0, float_offset=0)


@pytest.fixture
def program():
    # a perfect arm (no kinematic error, no reading noise): it reports its controller's calibrated
    # table, which it also plans through, so reported poses are compared with targets exactly
    robot = SimRobot({"driver": "sim", "tcp_offset": [0, 0, 0.1, 0, 0, 0],
                      "sim": {"kinematic_error": None, "reading_noise": None},
                      "joint_limits": [[-3, 3], [-3.2, 0], [-3, 3], [-3.2, 3.2], [-3.2, 3.2], [-3.2, 3.2]]})
    robot.connect()
    server = RTDEServer(state_source=robot_state_source(robot), port=free_port(), dashboard_port=None)
    prog = ControlProgram(server, SCRIPT, robot).start()
    server.program = prog
    try:
        yield server, prog, robot
    finally:
        prog.end("test over")


def _command(server, prog, cmd, ints=(), floats=()):
    values = {"input_int_register_0": cmd}
    values.update({f"input_int_register_{i + 1}": v for i, v in enumerate(ints)})
    values.update({f"input_double_register_{i}": v for i, v in enumerate(floats)})
    server.store_inputs(values)
    assert _wait(lambda: prog.outputs()["output_int_register_0"] == DONE or not prog.running)
    out = prog.outputs()
    server.store_inputs({"input_int_register_0": 0})
    assert _wait(lambda: prog.outputs()["output_int_register_0"] == READY or not prog.running)
    return out


def test_register_protocol_in_process(program):
    server, prog, robot = program
    assert prog.outputs()["output_int_register_0"] == READY
    assert server.current_values()["runtime_state"] == faults.RUNTIME_STATE_PLAYING
    out = _command(server, prog, 40)
    assert [out[f"output_double_register_{i}"] for i in range(6)] == pytest.approx([0, 0, 0.1, 0, 0, 0])
    pose = tf.pose6_from_T(robot.snapshot().T_base_tcp)
    assert _command(server, prog, 36, floats=pose)["output_int_register_1"] == 1
    # reachable in space, but only with the shoulder outside this arm's joint limits
    q = np.array(robot.snapshot().joints)
    q[1] = 0.5
    T = robot.kin.fk(q)
    assert ArmKinematics(tcp_offset=[0, 0, 0.1, 0, 0, 0]).reachable(T)  # with the UR5's full range
    assert _command(server, prog, 36, floats=tf.pose6_from_T(T))["output_int_register_1"] == 0
    target = pose + np.array([0.05, 0, 0, 0, 0, 0])
    word0 = prog.outputs()["output_int_register_2"]
    _command(server, prog, 3, ints=(1,), floats=list(target) + [0.1, 0.5])
    word = prog.outputs()["output_int_register_2"]
    assert word & 32768 and (word >> 24) == (word0 >> 24) + 1  # running, a new operation id
    assert _command(server, prog, 47)["output_int_register_1"] == 0  # moving
    assert _wait(lambda: not prog.outputs()["output_int_register_2"] & 32768, 10.0)
    assert tf.pose6_from_T(robot.snapshot().T_base_tcp) == pytest.approx(target, abs=1e-6)
    assert _command(server, prog, 47)["output_int_register_1"] == 1
    _command(server, prog, 18)
    assert robot.freedrive
    _command(server, prog, 19)
    assert not robot.freedrive
    _command(server, prog, 1)  # a command the emulator does not model ends the program, named
    assert not prog.running and "movej" in prog.ended
    assert server.current_values()["runtime_state"] == faults.RUNTIME_STATE_STOPPED


def test_a_refused_move_ends_the_program_as_a_runtime_error(program):
    server, prog, robot = program
    _command(server, prog, 3, floats=[3.0, 0, 0.4, 0, 3.14, 0, 0.1, 0.5])
    assert not prog.running and "runtime error in movel" in prog.ended and "reach" in prog.ended


def test_cb3_refuses_rates_above_125_hz_and_unknown_names():
    port = free_port()
    server = RTDEServer(port=port, dashboard_port=None, controller_version=(3, 15, 7, 0)).start()
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            def setup(freq, names):
                body = struct.pack(">d", freq) + ",".join(names).encode()
                s.sendall(struct.pack(">HB", 3 + len(body), wire.CONTROL_PACKAGE_SETUP_OUTPUTS) + body)
                head = s.recv(3)
                size, _ = struct.unpack(">HB", head)
                reply = b""
                while len(reply) < size - 3:
                    reply += s.recv(size - 3 - len(reply))
                return reply[0], reply[1:].decode().split(",")
            assert setup(500.0, ["timestamp"]) == (0, ["DOUBLE"])
            assert setup(125.0, ["timestamp"]) == (1, ["DOUBLE"])
            assert setup(125.0, ["timestamp", "no_such_thing"]) == (0, ["DOUBLE", "NOT_FOUND"])
    finally:
        server.stop()
    with pytest.raises(ValueError, match="loopback"):
        RTDEServer(host="192.168.1.10")


# -- handeye sim-robot --------------------------------------------------------------------------

def test_sim_robot_command_refuses_a_non_loopback_host_and_a_bad_version(capsys):
    from hybrid_handeye.acquire.cli import main

    assert main(["sim-robot", "--host", "192.168.1.10"]) == 2
    assert "loopback address only" in capsys.readouterr().err
    assert main(["sim-robot", "--version", "five"]) == 2
    assert "MAJOR.MINOR" in capsys.readouterr().err


def test_sim_robot_command_serves_the_real_client_until_interrupted():
    import os
    import random
    import signal
    import subprocess
    import sys

    import rtde_receive

    rng = random.Random()
    deadline = time.monotonic() + 60
    while True:  # a loopback address whose UR ports are free
        host = f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        proc = subprocess.Popen([sys.executable, "-m", "hybrid_handeye.acquire.cli", "sim-robot", "--host", host,
                                 "--version", "3.15", "--duration", "60"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=dict(os.environ))
        line = proc.stdout.readline()
        if line.startswith("emulated UR controller 3.15.0.0"):
            break
        proc.wait(10)
        assert time.monotonic() < deadline, proc.stderr.read()
    try:
        r = rtde_receive.RTDEReceiveInterface(host)
        t0 = r.getTimestamp()
        assert _wait(lambda: r.getTimestamp() > t0)
        assert len(r.getActualQ()) == 6 and r.getRobotMode() == faults.ROBOT_MODE_RUNNING
        r.disconnect()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "stopped" in out


# -- the UR driver through the real client ---------------------------------------------------------

@pytest.fixture(scope="module")
def ur_cell():
    from hybrid_handeye.drivers.ur import URRobot

    with emulated_controller() as sp:
        # stale data only after 3 s: a loaded test machine can hold a package back for a second
        robot = URRobot({"driver": "ur", "host": sp.host, "stale_timeout_s": 3.0})
        robot.connect()
        try:
            yield sp, robot
        finally:
            robot.close()


def _nudge(robot, dx=0.0, dy=0.0, dz=0.0):
    T = robot.state().T_base_tcp.copy()
    T[:3, 3] += [dx, dy, dz]
    return T


def _once_moving(robot, *actions, gap_s=0.4):
    """A thread that, once the arm moves (bounded wait), sends each control line ``gap_s`` apart
    (the fault, then what the person at the pendant does)."""
    import threading

    sp = actions[0]

    def run():
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and np.abs(robot._rx.getActualQd()).max() < 0.01:
            time.sleep(0.005)
        for i, line in enumerate(actions[1:]):
            if i:
                time.sleep(gap_s)
            sp.command(line)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_driver_restarts_a_stopped_script_and_waits_for_it(ur_cell):
    sp, robot = ur_cell
    sp.command("script_stop")  # as from the pendant: the next move uploads the script again
    assert _wait(lambda: "ended=" in sp.command("program"))
    assert _wait(lambda: not robot._ctl.isProgramRunning())  # the client's view, a package later
    T = _nudge(robot, dz=0.02)
    robot.move_to(T, 0.25, 1.2)  # reuploadScript returns before the program runs
    assert np.abs(robot.state().T_base_tcp[:3, 3] - T[:3, 3]).max() < 1e-3
    assert robot.reachable(T) is True and robot.reachable(_nudge(robot, dx=3.0)) is False


def test_driver_sees_a_move_the_controller_abandons_at_once(ur_cell):
    from hybrid_handeye.drivers.errors import RobotFault

    sp, robot = ur_cell
    T = _nudge(robot, dy=0.08)
    stopper = _once_moving(robot, sp, "script_stop")
    try:
        with pytest.raises(RobotFault, match="abandoned the move"):
            robot.move_to(T, 0.05, 0.5)  # would take ~2 s; without the check seen only after ~9 s
    finally:
        stopper.join(15)
    assert robot.state().fault == "program_stopped"  # a pause for the session, not a refused pose
    robot.clear_fault()  # uploads the script again
    assert robot.state().fault is None
    robot.move_to(_nudge(robot, dy=-0.01), 0.25, 1.2)


def test_driver_names_recovery_mode_and_robot_modes(ur_cell):
    from hybrid_handeye.drivers.errors import DriverError, RobotFault
    from hybrid_handeye.drivers.ur import URRobot
    from hybrid_handeye.drivers.ur_safety import fault_from_bits

    sp, robot = ur_cell
    assert fault_from_bits(faults.SAFETY_BIT_RECOVERY_MODE, faults.SAFETY_MODE_RECOVERY) == "recovery"
    sp.command("fault recovery")
    try:
        assert _wait(lambda: robot.state().fault == "recovery")
        with pytest.raises(RobotFault, match="recovery mode"):
            robot.check()
    finally:
        sp.command("clear")
    sp.command("power off")
    try:
        assert _wait(lambda: robot.state().fault == "power_off")
        with pytest.raises(RobotFault, match="powered off"):
            robot.move_to(_nudge(robot, dz=0.01), 0.1, 0.5)
        with pytest.raises(DriverError, match="powered off"):  # not a message about remote control
            URRobot({"driver": "ur", "host": sp.host}).connect()
        sp.command("power on")
        assert _wait(lambda: robot.state().fault == "brakes_engaged")
    finally:
        sp.command("power release")
    assert _wait(lambda: robot.state().fault is None)
    robot.move_to(_nudge(robot, dz=0.01), 0.25, 1.2)


def test_a_second_control_client_is_answered_in_use(ur_cell):
    """The module's driver holds its input registers: a second control client is answered IN_USE
    (ur_rtde's own error), which the driver names with its fix."""
    from hybrid_handeye.drivers.ur import URRobot

    sp, robot = ur_cell
    with pytest.raises(DriverError, match=r"answered IN_USE .*registers 0-23.*another RTDE client"):
        URRobot({"driver": "ur", "host": sp.host}).connect()
    robot.move_to(_nudge(robot, dz=0.005), 0.25, 1.2)  # the first one is undisturbed


def test_registers_held_by_a_fieldbus_unit_are_in_use_and_the_upper_range_serves():
    from hybrid_handeye.drivers.ur import URRobot

    with emulated_controller() as sp:
        sp.command("hold input_int_register_0 input_double_register_0")  # an EtherNet/IP adapter's
        with pytest.raises(DriverError, match=r"IN_USE .*EtherNet/IP, PROFINET or MODBUS.*upper_range_registers: true"):
            URRobot({"driver": "ur", "host": sp.host}).connect()
        robot = URRobot({"driver": "ur", "host": sp.host, "upper_range_registers": True})
        robot.connect()  # ur_rtde's script on registers 24-47
        try:
            assert robot.info().extra["upper_range_registers"] is True
            robot.move_to(_nudge(robot, dz=0.01), 0.25, 1.2)
            assert "movel" in sp.command("program")
        finally:
            robot.close()
        assert _wait(lambda: "ended='stopScript'" in sp.command("program"))  # closing stops the script


@pytest.mark.parametrize("fault, clear, cleared_by", [
    ("script_stop", None, "the guard"),                 # as from the pendant: uploaded again
    ("fault emergency_stop", ("clear", "power on", "power release"), "the operator"),  # released, re-enabled
    ("power off", ("power release",), "the operator"),  # powered on (on the way) and brakes released
])
def test_a_fault_mid_move_pauses_and_the_move_is_made_after_it(ur_cell, fault, clear, cleared_by):
    from hybrid_handeye.acquire.faults import FaultGuard

    sp, robot = ur_cell
    events, said = [], []
    guard = FaultGuard(robot, None, simulated=True, wait_s=1.5, progress=said.append,
                       event=lambda kind, *a: events.append(kind), sleep=time.sleep)

    class Limiter:
        move_to = staticmethod(lambda T: robot.move_to(T, 0.05, 0.5))

    T = _nudge(robot, dx=-0.04)
    # the fault once the arm moves, then (if it needs a person) the pendant while the session waits
    pendant = _once_moving(robot, sp, fault, *(clear or ()))
    try:
        made = guard.move(Limiter, T, 0)  # not skipped: the pose is reached after the pause
    finally:
        pendant.join(15)
    assert made and events == ["fault", "resume"], (events, said, cleared_by)
    assert np.abs(robot.state().T_base_tcp[:3, 3] - T[:3, 3]).max() < 1e-3


def test_a_pose_the_controller_refuses_is_skipped_and_the_next_one_made(ur_cell):
    from hybrid_handeye.acquire.faults import FaultGuard

    sp, robot = ur_cell
    events = []
    guard = FaultGuard(robot, None, simulated=True, wait_s=0.1, progress=lambda m: None,
                       event=lambda kind, *a: events.append(kind), sleep=time.sleep)

    class Limiter:
        move_to = staticmethod(lambda T: robot.move_to(T, 0.25, 1.2))

    far = _nudge(robot, dx=3.0)
    assert robot.reachable(far) is False
    assert not guard.move(Limiter, far, 0) and events == ["skip"]
    assert guard.move(Limiter, _nudge(robot, dz=-0.02), 0) and events == ["skip"]


def test_a_protective_stop_mid_move_backs_off_and_the_move_is_not_sent_again(ur_cell):
    from hybrid_handeye.acquire.faults import FaultGuard

    sp, robot = ur_cell
    events, said = [], []
    guard = FaultGuard(robot, None, simulated=True, wait_s=0.5, progress=said.append,
                       event=lambda kind, group, message, *a: events.append((kind, message)), sleep=time.sleep)

    class Limiter:
        move_to = staticmethod(lambda T: robot.move_to(T, 0.05, 0.5))

    start = robot.state().T_base_tcp
    T = _nudge(robot, dx=-0.04)
    sent = len([t for t in sp.command("targets").split(";") if t])
    pendant = _once_moving(robot, sp, "fault protective_stop")
    try:
        made = guard.move(Limiter, T, 0)
    finally:
        pendant.join(15)
    assert not made and [k for k, _ in events] == ["fault", "resume", "skip"], (events, said)
    assert "protective stop ended the move" in events[-1][1] and "backed off" in events[-1][1]
    # the arm went back to where the move started; the target was sent once, then the way back
    assert np.abs(robot.state().T_base_tcp[:3, 3] - start[:3, 3]).max() < 1e-3
    targets = [t for t in sp.command("targets").split(";") if t][sent:]
    assert len(targets) == 2, targets


def test_the_speed_slider_scales_the_move_deadline_and_is_reported(ur_cell):
    """At 30 % a move takes 1/0.3 times its planned time: with a deadline of twice the plan + 0.2 s
    it would have been stopped and skipped; the driver counts the controller's time at the slider's
    speed, so the move completes, and the session's guard says the slider is low (once)."""
    import dataclasses

    from hybrid_handeye.acquire.faults import FaultGuard

    sp, robot = ur_cell
    said, events = [], []
    guard = FaultGuard(robot, None, simulated=True, wait_s=0.1, progress=said.append,
                       event=lambda kind, *a: events.append(kind), sleep=time.sleep)

    class Limiter:
        move_to = staticmethod(lambda T: robot.move_to(T, 0.05, 0.5))

    settings = robot.settings
    sp.command("slider 0.3")
    try:
        assert _wait(lambda: abs(robot.speed_fraction() - 0.3) < 1e-9)
        robot.settings = dataclasses.replace(settings, move_timeout_margin_s=0.2)  # plan 1.2 s: 2.6 s at 100 %
        t0 = time.monotonic()
        T = _nudge(robot, dx=0.05)
        assert guard.move(Limiter, T, 0) and guard.move(Limiter, _nudge(robot, dx=-0.05), 0)
        assert time.monotonic() - t0 > 2 * 2.6  # each took longer than its unscaled deadline
    finally:
        robot.settings = settings
        sp.command("slider 1")
    assert events == ["note"] and "speed slider is at 30%" in said[0]


def test_a_5_4_controller_without_get_robot_model_still_names_the_arm(tmp_path):
    """PolyScope 5.4 answers 'could not understand' to 'get robot model' and 'get serial number':
    the driver does not ask, and reads the model from the RTDE stream (the joints and pose the
    controller reports, through the e-Series tables)."""
    import yaml
    from hybrid_handeye.drivers.ur import URRobot

    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"robot": {"driver": "ur", "host": "127.0.0.1", "sim": {"model": "UR5e"}}}))
    with emulated_controller(rig=str(rig), perfect_robot=False, controller_version="5.4.3.0") as sp:
        with URRobot({"driver": "ur", "host": sp.host}) as robot:
            info = robot.info()
        asked = sp.command("dashboard").split("|")
    assert info.model == "UR5" and info.controller_version.startswith("5.4.3")
    assert info.extra["model_from"].startswith("RTDE kinematics")
    assert "get robot model" not in asked and "get serial number" not in asked and "PolyscopeVersion" in asked
    assert not info.serial.startswith("could not")


def test_a_command_the_emulator_does_not_carry_out_is_refused_not_ignored(cell):
    """ur_rtde's speedL does not wait for the script, so it returns True; the emulator ends the
    program with a runtime error naming the command (as a controller stops on an error), so the
    next call fails instead of the arm silently doing nothing."""
    sp, c, r = cell
    assert _wait(c.isProgramRunning) or (c.reuploadScript() and _wait(c.isProgramRunning))
    c.speedL([0.01, 0, 0, 0, 0, 0], 0.5, 0.1)
    assert _wait(lambda: not c.isProgramRunning())
    assert "runtime error" in sp.command("program") and "does not emulate" in sp.command("program")
    assert not c.servoL([0.1] * 6, 0.1, 0.1, 0.008, 0.1, 300)
    assert c.reuploadScript() and _wait(c.isProgramRunning)


def test_a_data_stall_mid_move_is_waited_out_not_a_fault(ur_cell):
    """The stream stops for 1.2 s mid-move while the link stays up (a loaded machine): with a
    stale timeout of 0.3 s the driver waits for fresh data instead of faulting; the move completes,
    nothing is skipped or paused for, and the stall is counted."""
    import dataclasses

    from hybrid_handeye.acquire.faults import FaultGuard

    sp, robot = ur_cell
    events = []
    guard = FaultGuard(robot, None, simulated=True, wait_s=0.1, progress=lambda m: None,
                       event=lambda kind, *a: events.append(kind), sleep=time.sleep)

    class Limiter:
        move_to = staticmethod(lambda T: robot.move_to(T, 0.05, 0.5))

    settings, stalls = robot.settings, len(robot.stalls)
    robot.settings = dataclasses.replace(settings, stale_timeout_s=0.3)
    try:
        T = _nudge(robot, dy=0.04)
        pendant = _once_moving(robot, sp, "pause", "resume", gap_s=1.2)
        try:
            assert guard.move(Limiter, T, 0)
        finally:
            pendant.join(15)
    finally:
        robot.settings = settings
    assert events == [] and len(robot.stalls) > stalls and max(robot.stalls[stalls:]) > 0.9
    assert np.abs(robot.state().T_base_tcp[:3, 3] - T[:3, 3]).max() < 1e-3


def test_a_move_waits_while_the_arm_boots_and_releases_its_brakes():
    """Power on and brake release at a controller's pace (delay scale 1: POWER_ON, BOOTING and
    BACKDRIVE take 5 s together): a move asked for meanwhile waits for RUNNING, uploads the control
    script again and is made; it is neither a fault nor refused."""
    from hybrid_handeye.drivers.ur import URRobot
    from hybrid_handeye.drivers.ur_safety import PASSING_MODES

    with emulated_controller(delay_scale=1.0) as sp:
        with URRobot({"driver": "ur", "host": sp.host}) as robot:
            sp.command("power off")
            assert _wait(lambda: robot.state().fault == "power_off")
            sp.command("power release")  # the pendant: brake release from power off powers on first
            assert _wait(lambda: int(robot._rx.getRobotMode()) in PASSING_MODES)
            assert robot.state().fault is None  # passing: not a fault
            T = _nudge(robot, dz=0.01)
            robot.move_to(T, 0.25, 1.2)
            assert int(robot._rx.getRobotMode()) == faults.ROBOT_MODE_RUNNING
            assert np.abs(robot.state().T_base_tcp[:3, 3] - T[:3, 3]).max() < 1e-3

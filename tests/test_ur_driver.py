"""URRobot against the real ur_rtde receive client and the loopback controller (a child
process), and its control path against a fake ``rtde_control`` at the library boundary."""

from __future__ import annotations

import dataclasses
import socket
import time

import numpy as np
import pytest
from hybrid_handeye.drivers.errors import DriverError, RobotFault
from hybrid_handeye.drivers.sim import controller as rs
from hybrid_handeye.drivers.sim import faults
from hybrid_handeye.drivers.ur import URRobot, fault_from_bits, matrix_to_pose, pose_to_matrix
from scipy.spatial.transform import Rotation

from tests.fakes.rtde import ControlLog, free_port, make_fake_rtde_control, rtde_port_lock, use_fake_control

POSE = [0.31, -0.22, 0.45, 2.9, -0.8, 0.1]
Q = [0.4, -1.3, 1.2, -1.4, -1.57, 0.2]


@pytest.fixture
def controller():
    with rtde_port_lock():
        sp = rs.ServerProcess(dashboard_port=free_port(), controller_version="5.11.1.108318").start()
        sp.command("pose " + " ".join(map(str, POSE)))
        sp.command("q " + " ".join(map(str, Q)))
        try:
            yield sp
        finally:
            sp.stop()


def _cfg(sp, **kw):
    return {"driver": "ur", "host": "127.0.0.1", "dashboard_port": sp.dashboard_port,
            "stale_timeout_s": 0.3, "control": False, **kw}


def _wait_raises(fn, exc, timeout_s=4.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            fn()
        except exc as e:
            return e
        time.sleep(0.02)
    pytest.fail(f"{fn} never raised {exc.__name__}")


def test_read_only_state_and_info_from_the_real_client(controller):
    with URRobot(_cfg(controller)) as robot:
        s1 = robot.state()
        T_expected = np.eye(4)
        T_expected[:3, :3] = Rotation.from_rotvec(POSE[3:]).as_matrix()
        T_expected[:3, 3] = POSE[:3]
        np.testing.assert_allclose(s1.T_base_tcp, T_expected, atol=1e-12)
        np.testing.assert_allclose(s1.joints, Q, atol=1e-12)
        assert s1.fault is None and not s1.moving
        assert abs(s1.host_time_ns - time.time_ns()) < 5e9
        time.sleep(0.05)
        s2 = robot.state()
        assert s2.controller_time_s > s1.controller_time_s
        info = robot.info()
        assert info.controller_version == "5.11.1.108318"
        assert info.model == "UR5" and info.serial == "20185500000"
        assert info.extra["control"] is False and info.extra["tcp_offset_from_controller"] is False
        with pytest.raises(DriverError, match="read-only"):
            robot.move_to(s1.T_base_tcp, 0.1, 0.5)
        with pytest.raises(DriverError, match="read-only"):
            robot.set_freedrive(True)


def test_paused_stream_is_stale_and_drop_then_reconnect_recovers(controller):
    with URRobot(_cfg(controller)) as robot:
        robot.state()
        controller.command("pause")
        e = _wait_raises(robot.state, RobotFault)
        assert "stale" in str(e) and "127.0.0.1" in str(e)
        with pytest.raises(RobotFault, match="accepts connections but sends no data"):
            robot.reconnect()  # bounded, where ur_rtde's own reconnect would wait forever
        controller.command("resume")
        robot.reconnect()
        robot.state()
        controller.command("drop")
        e = _wait_raises(robot.state, RobotFault)
        assert "lost the RTDE connection" in str(e) or "stale" in str(e)
        robot.reconnect()
        s = robot.state()
        np.testing.assert_allclose(s.joints, Q, atol=1e-12)


def test_reconnect_fails_while_the_controller_is_down_then_works_when_back(controller):
    dash = controller.dashboard_port
    with URRobot(_cfg(controller)) as robot:
        robot.state()
        controller.stop()
        _wait_raises(robot.state, RobotFault)
        with pytest.raises(DriverError, match="cannot reach the UR controller at 127.0.0.1:30004"):
            robot.reconnect()
        back = rs.ServerProcess(dashboard_port=dash).start()
        try:
            back.command("q 1 2 3 4 5 6")
            robot.reconnect()
            np.testing.assert_allclose(robot.state().joints, [1, 2, 3, 4, 5, 6])
        finally:
            back.stop()


def test_protective_and_emergency_stop_are_faults_with_a_clear_message(controller):
    with URRobot(_cfg(controller)) as robot:
        controller.command("fault protective_stop")
        deadline = time.monotonic() + 2
        while robot.state().fault is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert robot.fault() == "protective_stop"
        with pytest.raises(RobotFault, match="protective stop.*unlock"):
            robot.check()
        robot.clear_fault()  # through the dashboard server
        deadline = time.monotonic() + 2
        while robot.state().fault is not None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert robot.check().fault is None
        controller.command("fault emergency_stop")
        deadline = time.monotonic() + 2
        while robot.state().fault is None and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(RobotFault, match="emergency-stopped"):
            robot.check()
        with pytest.raises(RobotFault, match="cannot be cleared remotely"):
            robot.clear_fault()


def test_control_path_at_the_library_boundary(controller, monkeypatch):
    log = ControlLog()
    use_fake_control(monkeypatch, log)
    arrive = _arrive(controller)
    log.on_move = arrive
    with URRobot(_cfg(controller), control=True) as robot:
        info = robot.info()
        assert info.tcp_offset == tuple(log.tcp_offset) and info.extra["tcp_offset_from_controller"]
        target = pose_to_matrix([0.4, -0.1, 0.3, 0.0, 3.1, 0.2])
        robot.move_to(target, speed=0.12, acceleration=0.6)
        name, pose, speed, acc, asynchronous = next(c for c in reversed(log.calls) if c[0] == "moveL")
        assert name == "moveL" and asynchronous  # waited for in Python: interruptible
        np.testing.assert_allclose(robot.state().T_base_tcp, target, atol=1e-9)
        np.testing.assert_allclose(pose, [0.4, -0.1, 0.3, 0.0, 3.1, 0.2], atol=1e-12)
        assert (speed, acc) == (0.12, 0.6)
        robot.set_freedrive(True)
        with pytest.raises(DriverError, match="freedrive"):
            robot.move_to(target, 0.1, 0.5)
        robot.set_freedrive(False)
        assert log.names()[-2:] == ["teachMode", "endTeachMode"]
        robot.stop()
        assert log.calls[-1][0] == "stopL"
        with pytest.raises(DriverError, match="rigid"):
            robot.move_to(np.diag([2.0, 1, 1, 1]), 0.1, 0.5)
        with pytest.raises(DriverError, match="speed"):
            robot.move_to(target, 10.0, 0.5)
        n_moves = log.names().count("moveL")

        # a protective stop mid-move: the controller raises it while moveL runs, moveL fails
        log.on_move = lambda *a: (controller.command("fault protective_stop"), time.sleep(0.05))
        log.move_result = False
        with pytest.raises(RobotFault, match="stopped as the move was sent: protective stop") as err:
            robot.move_to(target, 0.1, 0.5)
        assert (err.value.kind, err.value.sent) == ("protective_stop", True)
        # faulted: the next move is refused before anything is sent
        log.on_move = arrive
        with pytest.raises(RobotFault, match="protective stop"):
            robot.move_to(target, 0.1, 0.5)
        assert log.names().count("moveL") == n_moves + 1
        controller.command("clear")
        time.sleep(0.05)
        with pytest.raises(RobotFault, match="did not complete the move"):
            robot.move_to(target, 0.1, 0.5)
        # the stop ended the control script: it is uploaded again before the next move
        log.move_result = True
        log.program_running = False
        robot.move_to(target, 0.1, 0.5)
        assert log.names()[-2:] == ["reuploadScript", "moveL"]
        log.program_running, log.reupload_result = False, False
        with pytest.raises(RobotFault, match="control program .* is not running"):
            robot.move_to(target, 0.1, 0.5)
        log.program_running = True
        robot.set_freedrive(True)
    # freedrive never outlives the link, nor the control script
    assert log.names()[-3:] == ["endTeachMode", "stopScript", "disconnect"]


def _arrive(controller):
    """An on_move hook: the (static) loopback controller reports the arm at the target at once."""
    def hook(pose, speed, acceleration):
        controller.command("pose " + " ".join(map(str, pose)))
    return hook


class _CtrlCDuringWait:
    """``time`` as drivers/ur.py sees it, where Ctrl-C arrives in the move's wait loop once
    ``after_s`` have passed: Python raises KeyboardInterrupt in the waiting code (here at its
    sleep) whichever thread runs the test (a pytest-xdist worker need not be the main thread)."""

    def __init__(self, after_s: float):
        self.at = time.monotonic() + after_s

    def __getattr__(self, name):  # monotonic, time_ns, ...: the real clock
        return getattr(time, name)

    def sleep(self, s: float) -> None:
        if time.monotonic() >= self.at:
            self.at = float("inf")  # once
            raise KeyboardInterrupt
        time.sleep(s)


def test_a_move_that_is_interrupted_or_never_ends_is_stopped(controller, monkeypatch):
    import hybrid_handeye.drivers.ur as ur_module

    log = ControlLog()
    use_fake_control(monkeypatch, log)
    target = pose_to_matrix([POSE[0] + 0.01] + POSE[1:])  # the arm never gets there: nothing moves it
    with URRobot(_cfg(controller, move_timeout_margin_s=60.0), control=True) as robot:
        with monkeypatch.context() as mp:
            mp.setattr(ur_module, "time", _CtrlCDuringWait(0.15))  # Ctrl-C while the move runs
            with pytest.raises(KeyboardInterrupt):
                robot.move_to(target, 0.5, 1.0)
        assert log.names()[-2:] == ["moveL", "stopL"]
        robot.settings = dataclasses.replace(robot.settings, move_timeout_margin_s=0.3)  # frozen: a new set
        with pytest.raises(RobotFault, match="did not complete the move within 0.5 s"):
            robot.move_to(target, 0.5, 10.0)  # 0.01 m at 0.5 m/s, 10 m/s^2: 0.12 s planned, 2 x 0.12 + 0.3 s
        assert log.names()[-2:] == ["moveL", "stopL"]


def test_a_script_that_ends_under_the_move_command_is_a_refused_move_never_a_pendant_stop(controller, monkeypatch):
    """The control script ends as moveL is sent and the arm stays where it is: that is what a
    controller does on a runtime error (a target or path it cannot follow), even for a pose it
    called reachable (``isPoseWithinSafetyLimits`` checks the end pose only). :class:`MoveRejected`
    (the session skips the pose and never sends it again), not a stop from the pendant (which
    would have the operator act on the pendant and the same move sent again)."""
    from hybrid_handeye.drivers.errors import MoveRejected

    log = ControlLog()
    use_fake_control(monkeypatch, log)
    target = pose_to_matrix([POSE[0] + 0.01] + POSE[1:])

    def ended_under_it(pose, speed, acceleration):
        log.program_running = False
        log.move_result = False

    with URRobot(_cfg(controller), control=True) as robot:
        log.on_move = ended_under_it
        assert robot.reachable(target)
        with pytest.raises(MoveRejected, match="refused the move .*runtime error.*not sent again") as err:
            robot.move_to(target, 0.5, 1.0)
        assert not isinstance(err.value, RobotFault)  # not a fault to pause for
        assert robot.state().fault is None
        # the next move uploads the script again first
        log.on_move, log.move_result = _arrive(controller), True
        robot.move_to(target, 0.5, 1.0)
        assert log.names()[-2:] == ["reuploadScript", "moveL"]


def test_reachable_asks_the_controllers_safety_limits_and_is_unknown_read_only(controller, monkeypatch):
    log = ControlLog()
    use_fake_control(monkeypatch, log)
    near = [0.4, -0.1, 0.3, 0.0, 3.1, 0.2]
    log.within_limits = lambda pose: abs(pose[0]) < 0.8  # the controller's answer: x beyond 0.8 m is out
    with URRobot(_cfg(controller), control=True) as robot:
        assert robot.reachable(pose_to_matrix(near)) is True
        np.testing.assert_allclose(log.calls[-1][1], near, atol=1e-12)  # [x, y, z, rx, ry, rz], metres, rotvec
        assert robot.reachable(pose_to_matrix([0.9, -0.1, 0.3, 0.0, 3.1, 0.2])) is False
        with pytest.raises(DriverError, match="rigid"):
            robot.reachable(np.diag([2.0, 1, 1, 1]))
        log.program_running = False  # a stop ended the control script: it is restarted before asking
        assert robot.reachable(pose_to_matrix(near)) is True
        assert log.names()[-2:] == ["reuploadScript", "isPoseWithinSafetyLimits"]

        def broken(pose):
            raise RuntimeError("RTDEControlInterface: not connected")

        log.within_limits = broken
        with pytest.raises(RobotFault, match="reachable"):
            robot.reachable(pose_to_matrix(near))
        assert "moveL" not in log.names()  # asking never moves the arm
    with URRobot(_cfg(controller)) as robot:  # read-only: the controller cannot be asked
        assert robot.reachable(pose_to_matrix(near)) is None


def test_control_program_that_cannot_start_is_a_driver_error(controller, monkeypatch):
    log = ControlLog()
    log.connect_error = "ur_rtde: Failed to start control script, before timeout of 5 seconds"
    use_fake_control(monkeypatch, log)
    robot = URRobot(_cfg(controller, control=True))
    with pytest.raises(DriverError, match="remote control.*control: false"):
        robot.connect()
    with pytest.raises(DriverError, match="not connected"):
        robot.state()


def test_unreachable_host_fails_fast_with_what_to_check():
    with rtde_port_lock():
        with pytest.raises(DriverError) as e:
            URRobot({"host": "127.0.0.1", "connect_timeout_s": 0.5}).connect()
    msg = str(e.value)
    for hint in ("127.0.0.1:30004", "powered on", "remote control", "RTDE is enabled"):
        assert hint in msg


def test_silent_host_times_out(monkeypatch):
    # A listener that accepts but never answers the RTDE handshake (a wrong device on the IP).
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    import hybrid_handeye.drivers.ur as ur

    try:
        with pytest.raises(DriverError, match="timed out"):
            ur.rtde_controller_version("127.0.0.1", timeout_s=0.3, port=port)
    finally:
        s.close()


def test_bad_settings():
    with pytest.raises(DriverError, match="robot.host"):
        URRobot({"driver": "ur"})
    with pytest.raises(DriverError, match=r"robot\.stale_timeout_s is 0(\.0)?; it must be > 0"):
        URRobot({"host": "x", "stale_timeout_s": 0})
    with pytest.raises(DriverError, match=r"robot\.host is missing.*IP address"):
        URRobot({"driver": "ur"})
    with pytest.raises(DriverError, match=r"robot\.frequency.*-1 \(the controller's rate\) or a rate in \(0, 500\]"):
        URRobot({"host": "x", "frequency": 501})
    with pytest.raises(DriverError, match=r"robot\.tcp_offset.*\[x, y, z, rx, ry, rz\] \(metres, rotation vector\)"):
        URRobot({"host": "x", "tcp_offset": [0, 0, 0.1]})
    with pytest.raises(DriverError, match=r"unknown key robot\.stale_timeout\b.*takes host, driver, frequency"):
        URRobot({"host": "x", "stale_timeout": 1})  # a typo is not silently ignored
    with pytest.raises(DriverError, match=r"robot\.driver is 'sim'"):
        URRobot({"host": "x", "driver": "sim"})
    assert URRobot({"host": "x", "frequency": -1}).settings.frequency == -1.0


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 2.0, np.pi - 1e-7, np.pi])
def test_pose_conversions_round_trip(angle):
    rng = np.random.default_rng(int(angle * 1000))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    pose = [0.1, -0.2, 0.3, *(axis * angle)]
    T = pose_to_matrix(pose)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(axis * angle).as_matrix(), atol=1e-12)
    back = pose_to_matrix(matrix_to_pose(T))
    np.testing.assert_allclose(back, T, atol=1e-12)


def test_fault_words():
    assert fault_from_bits(faults.SAFETY_BIT_NORMAL, 1) is None
    assert fault_from_bits(faults.SAFETY_BIT_PROTECTIVE_STOPPED, 3) == "protective_stop"
    assert fault_from_bits(faults.SAFETY_BIT_ROBOT_EMERGENCY_STOPPED, 7) == "emergency_stop"
    assert fault_from_bits(1 << 5, 6) == "emergency_stop"
    assert fault_from_bits(1 << 4, 5) == "safeguard_stop"
    assert fault_from_bits(0, 3) == "protective_stop"  # safety_mode alone


def test_streaming_the_simulated_ur5_through_the_real_client():
    from hybrid_handeye.drivers.sim.robot import SimRobot

    # a perfect simulated arm on both sides (no kinematic error, no reading noise): the pose through
    # the real client must then equal the simulator's to the wire format's precision
    expected = SimRobot({"driver": "sim", "sim": {"realtime": True, "kinematic_error": None,
                                                  "reading_noise": None}}).snapshot()
    with rtde_port_lock(), rs.ServerProcess(dashboard_port=free_port(), sim=True, perfect_robot=True,
                                            controller_version="3.15.7") as sp:
        with URRobot({"host": "127.0.0.1", "control": False, "dashboard_port": sp.dashboard_port}) as robot:
            s = robot.state()
            np.testing.assert_allclose(s.joints, expected.joints, atol=1e-12)
            np.testing.assert_allclose(s.T_base_tcp, expected.T_base_tcp, atol=1e-9)
            target = s.T_base_tcp.copy()
            target[2, 3] += 0.02
            sp.command("move " + " ".join(map(str, matrix_to_pose(target))) + " 0.1 0.5")
            saw_moving, deadline = False, time.monotonic() + 5
            while time.monotonic() < deadline:
                st = robot.state()
                saw_moving |= st.moving
                if not st.moving and np.abs(st.T_base_tcp[:3, 3] - target[:3, 3]).max() < 1e-6:
                    break
                time.sleep(0.01)
            assert saw_moving
            np.testing.assert_allclose(robot.state().T_base_tcp, target, atol=1e-6)


def test_clear_fault_waits_out_the_controllers_unlock_delay():
    with rtde_port_lock(), rs.ServerProcess(dashboard_port=free_port(), unlock_delay_s=0.4) as sp:
        with URRobot({"host": "127.0.0.1", "control": False, "dashboard_port": sp.dashboard_port}) as robot:
            sp.command("fault protective_stop")
            deadline = time.monotonic() + 2
            while robot.state().fault is None and time.monotonic() < deadline:
                time.sleep(0.01)
            t0 = time.monotonic()
            robot.clear_fault()
            assert time.monotonic() - t0 >= 0.3  # it had to retry until the controller allowed it
            assert robot.state().fault is None
            assert "close safety popup" in sp.command("dashboard")


def test_the_fake_control_interface_mirrors_ur_rtde():
    import importlib
    import inspect

    real = importlib.import_module("rtde_control").RTDEControlInterface
    log = ControlLog()
    fake = make_fake_rtde_control(log).RTDEControlInterface
    for name, _fn in inspect.getmembers(fake, inspect.isfunction):
        if not name.startswith("_"):
            assert hasattr(real, name), name
    assert "speed: float = 0.25, acceleration: float = 1.2" in real.moveL.__doc__
    assert "hostname: str, frequency: float" in real.__init__.__doc__


def test_a_tcp_offset_the_controller_does_not_give_falls_back_to_the_rig_file(controller, monkeypatch):
    log = ControlLog()
    log.tcp_offset_error = "RTDEControlInterface: program not running"
    use_fake_control(monkeypatch, log)
    with URRobot(_cfg(controller, tcp_offset=[0, 0, 0.2, 0, 0, 0]), control=True) as robot:
        info = robot.info()
    assert info.tcp_offset == (0.0, 0.0, 0.2, 0.0, 0.0, 0.0)
    assert info.extra["tcp_offset_from_controller"] is False

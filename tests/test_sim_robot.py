"""The simulated UR5 behind the Robot interface: timed linear moves, faults, freedrive, refusals."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hybrid_handeye.drivers.errors import DriverError, RobotFault
from hybrid_handeye.drivers.sim.robot import SimRobot, trapezoid
from hybrid_handeye.transforms import T_from_pose6

# These tests check the motion mechanics against the reported pose to 1e-9, so they ask for a
# perfect arm (no kinematic error, no reading noise); tests/test_sim_robot_error.py tests the error.
PERFECT = {"kinematic_error": None, "reading_noise": None}


@pytest.fixture
def robot():
    # 5x: fast, yet slow enough that a busy test machine does not skip past mid-move events
    with SimRobot({"sim": {"time_scale": 5, **PERFECT}}) as r:
        yield r


def _shifted(T, dx):
    T = T.copy()
    T[:3, 3] += dx
    return T


def test_trapezoid_respects_speed_and_acceleration():
    for dist, v, a in [(0.3, 0.25, 1.2), (0.01, 0.5, 1.0), (1.0, 1.0, 0.5)]:
        total, s = trapezoid(dist, v, a)
        expected = dist / v + v / a if dist > v * v / a else 2 * np.sqrt(dist / a)
        assert total == pytest.approx(expected, rel=1e-12)
        t = np.linspace(0, total, 4001)
        x = np.array([s(ti) for ti in t]) * dist
        vel = np.diff(x) / np.diff(t)
        acc = np.diff(vel) / np.diff(t)[1:]
        assert x[0] == 0 and x[-1] == pytest.approx(dist)
        assert np.all(vel >= -1e-12) and vel.max() <= v * (1 + 1e-6)
        assert np.abs(acc).max() <= a * 1.01


def test_move_takes_simulated_time_follows_a_line_and_reports_moving(robot):
    start = robot.state()
    assert not start.moving and start.fault is None
    target = _shifted(start.T_base_tcp, [0.12, -0.05, 0.06])
    speed, acc = 0.2, 0.8
    samples = []
    done = threading.Event()

    def poll():
        while not done.is_set():
            samples.append(robot.state())

    th = threading.Thread(target=poll)
    th.start()
    robot.move_to(target, speed, acc)
    done.set()
    th.join()
    end = robot.state()
    assert not end.moving
    np.testing.assert_allclose(end.T_base_tcp, target, atol=1e-9)
    L = 0.12**2 + 0.05**2 + 0.06**2
    duration, _ = trapezoid(np.sqrt(L), speed, acc)
    assert end.controller_time_s - start.controller_time_s >= duration
    moving = [s for s in samples if s.moving]
    assert len(moving) >= 3
    p0, p1 = start.T_base_tcp[:3, 3], target[:3, 3]
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    for a, b in zip(moving, moving[1:]):
        off = (a.T_base_tcp[:3, 3] - p0) - np.dot(a.T_base_tcp[:3, 3] - p0, u) * u
        assert np.linalg.norm(off) < 5e-4  # on the straight line
        np.testing.assert_allclose(a.T_base_tcp[:3, :3], start.T_base_tcp[:3, :3], atol=1e-6)
        dt = b.controller_time_s - a.controller_time_s
        if dt > 1e-3:
            assert np.linalg.norm(b.T_base_tcp[:3, 3] - a.T_base_tcp[:3, 3]) / dt <= speed * 1.02
    assert robot.commanded_targets[-1].accepted
    np.testing.assert_allclose(robot.commanded_targets[-1].T_base_tcp, target)


def test_host_and_controller_clocks(robot):
    a = robot.state()
    robot.clock.sleep(0.5)
    b = robot.state()
    assert b.controller_time_s - a.controller_time_s >= 0.5
    assert b.host_time_ns > a.host_time_ns > 1.6e18  # ns since the Unix epoch


def test_the_virtual_clock_moves_only_by_what_the_simulation_waits_for():
    assert SimRobot({}).wait_clock() is None  # the wall clock is the default
    with SimRobot({"sim": {"clock": "virtual", "time_scale": 50, **PERFECT}}) as r:
        assert r.wait_clock() is r.clock
        a = r.state()
        time.sleep(0.02)  # a simulated second of the wall clock at 50x: the virtual one stands still
        assert r.state().controller_time_s == a.controller_time_s
        r.clock.sleep(0.25)
        assert r.state().controller_time_s == a.controller_time_s + 0.25
        target = _shifted(a.T_base_tcp, [0.1, 0.0, 0.0])
        r.move_to(target, 0.25, 1.2)
        end = r.state()
        assert end.controller_time_s == pytest.approx(a.controller_time_s + 0.25 + trapezoid(0.1, 0.25, 1.2)[0],
                                                      abs=1e-12)  # exactly the move's duration
        np.testing.assert_allclose(end.T_base_tcp, target, atol=1e-9)


def test_on_the_virtual_clock_the_same_commands_give_the_same_readings_whatever_the_host_does():
    def run(pause_s: float) -> list:
        with SimRobot({"sim": {"clock": "virtual", "time_scale": 100, "seed": 4}}) as r:
            T0 = r.state().T_base_tcp
            out = []
            for k, dx in enumerate([0.05, -0.03, 0.04]):
                r.move_to(_shifted(T0, [dx, 0.01 * k, 0.0]), 0.25, 1.2)
                time.sleep(pause_s)  # host time that a wall clock would count
                out += [r.state() for _ in range(3)]
            r.move_to(T0, 0.25, 1.2, asynchronous=True)
            r.inject_fault("protective_stop", after_s=0.1)
            with pytest.raises(RobotFault):
                r.wait_until_steady()
            out.append(r.state())
            return out

    a, b = run(0.0), run(0.03)
    assert len(a) == len(b) == 10
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.T_base_tcp, y.T_base_tcp)
        np.testing.assert_array_equal(x.joints, y.joints)
        assert x.controller_time_s == y.controller_time_s
    assert not np.array_equal(a[0].T_base_tcp, a[1].T_base_tcp)  # still fresh noise per reading
    assert a[-1].fault == "protective_stop" and not np.array_equal(a[-1].joints, a[-2].joints)  # halted mid-move


def test_unreachable_and_out_of_limit_targets_are_refused_and_recorded(robot):
    q0 = robot.state().joints
    far = _shifted(robot.state().T_base_tcp, [0.0, 0.0, 2.0])
    with pytest.raises(DriverError, match="reach"):
        robot.move_to(far, 0.25, 1.2)
    with pytest.raises(DriverError, match="speed"):
        robot.move_to(_shifted(robot.state().T_base_tcp, [0.01, 0, 0]), 5.0, 1.2)
    bad = robot.state().T_base_tcp.copy()
    bad[:3, :3] *= 2
    with pytest.raises(DriverError, match="rigid"):
        robot.move_to(bad, 0.25, 1.2)
    assert [t.accepted for t in robot.commanded_targets] == [False, False, False]
    np.testing.assert_allclose(robot.state().joints, q0)
    tight = SimRobot({"joint_limits": [[-0.3, 0.3]] + [[-2 * np.pi, 2 * np.pi]] * 5})
    tight.connect()
    turn = tight.state().T_base_tcp.copy()
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    turn = np.vstack([np.hstack([Rz @ turn[:3, :3], (Rz @ turn[:3, 3])[:, None]]), [0, 0, 0, 1]])
    with pytest.raises(DriverError):
        tight.move_to(turn, 0.25, 1.2)  # needs the base joint at +90 deg


def test_protective_stop_mid_move_raises_and_clears(robot):
    start = robot.state().T_base_tcp
    target = _shifted(start, [0.2, 0.0, 0.0])
    robot.move_to(target, 0.25, 1.2, asynchronous=True)  # takes 1.01 s
    robot.inject_fault("protective_stop", after_s=0.3)
    with pytest.raises(RobotFault, match="protective stop"):
        robot.wait_until_steady()
    s = robot.state()
    assert s.fault == "protective_stop" and not s.moving
    moved = np.linalg.norm(s.T_base_tcp[:3, 3] - start[:3, 3])
    assert 0.01 < moved < 0.15  # halted part way
    with pytest.raises(RobotFault):
        robot.move_to(target, 0.25, 1.2)
    robot.clear_fault()
    assert robot.fault() is None
    robot.move_to(target, 0.25, 1.2)
    np.testing.assert_allclose(robot.state().T_base_tcp, target, atol=1e-9)


def test_disconnect_raises_until_reconnect(robot):
    robot.inject_disconnect()
    with pytest.raises(RobotFault, match="connection"):
        robot.state()
    with pytest.raises(RobotFault):
        robot.move_to(robot.snapshot().T_base_tcp, 0.25, 1.2)
    assert robot.snapshot().fault is None  # the arm itself is fine
    robot.reconnect()
    assert robot.is_steady()


def test_disconnect_mid_move_halts_the_move(robot):
    start = robot.state().T_base_tcp
    robot.move_to(_shifted(start, [0.0, 0.2, 0.0]), 0.25, 1.2, asynchronous=True)
    robot.inject_disconnect(after_s=0.2)
    with pytest.raises(RobotFault, match="connection"):
        robot.wait_until_steady()
    robot.reconnect()
    assert not robot.state().moving


def test_stop_interrupts_an_asynchronous_move(robot):
    start = robot.state().T_base_tcp
    robot.move_to(_shifted(start, [0.0, 0.0, -0.2]), 0.1, 0.5, asynchronous=True)
    assert robot.state().moving
    with pytest.raises(DriverError, match="already moving"):
        robot.move_to(start, 0.1, 0.5)
    robot.clock.sleep(0.5)
    robot.stop()
    s = robot.state()
    assert not s.moving and s.fault is None
    assert 0.0 < start[2, 3] - s.T_base_tcp[2, 3] < 0.2


def test_freedrive_only_the_operator_moves_the_arm(robot):
    T = robot.state().T_base_tcp
    with pytest.raises(DriverError, match="freedrive"):
        robot.drag_to(_shifted(T, [0.05, 0, 0]))
    robot.set_freedrive(True)
    with pytest.raises(DriverError, match="freedrive"):
        robot.move_to(_shifted(T, [0.05, 0, 0]), 0.25, 1.2)
    robot.drag_to(_shifted(T, [0.05, 0, 0]))
    robot.set_freedrive(False)
    np.testing.assert_allclose(robot.state().T_base_tcp, _shifted(T, [0.05, 0, 0]), atol=1e-9)


def test_state_needs_a_connection_and_bad_settings_are_named():
    r = SimRobot({})
    with pytest.raises(DriverError, match="connect"):
        r.state()
    with pytest.raises(DriverError, match="time_scale"):
        SimRobot({"sim": {"time_scale": -1}})
    with pytest.raises(DriverError, match="start_joints"):
        SimRobot({"sim": {"start_joints": [0, 0, 0]}})
    assert SimRobot({"sim": {"realtime": True}}).clock.time_scale == 1.0
    with pytest.raises(DriverError, match=r"robot\.sim\.clock"):
        SimRobot({"sim": {"clock": "fast"}})
    with pytest.raises(DriverError, match=r"unknown key robot\.host; the robot section takes driver"):
        SimRobot({"driver": "sim", "host": "192.168.1.10"})  # a real robot's key on the simulated one
    with pytest.raises(DriverError, match=r"robot\.sim\.max_speed must be a finite number, got '3'"):
        SimRobot({"sim": {"max_speed": "3"}})
    with pytest.raises(DriverError, match=r"robot\.sim\.start_joints.*inside the joint limits"):
        SimRobot({"joint_limits": [[-1, 1]] * 6})  # the default start pose leaves these limits
    r2 = SimRobot({"tcp_offset": [0, 0, 0.1, 0, 0, 0], "sim": {"time_scale": 40, "max_joint_speed": 1}})
    assert r2.clock.time_scale == 40.0 and r2.max_joint_speed == 1.0 and r2.settings.sim.seed == 0
    np.testing.assert_allclose(r2.kin.tcp_offset, [0, 0, 0.1, 0, 0, 0])
    assert r.info().model == "UR5"


def test_joint_speed_limit_refuses_fast_moves_and_accepts_slow_ones():
    with SimRobot({"sim": {"time_scale": 50, "max_joint_speed": 0.2, **PERFECT}}) as r:
        T = _shifted(r.state().T_base_tcp, [0.1, 0.0, 0.0])
        with pytest.raises(DriverError, match="rad/s"):
            r.move_to(T, 0.25, 1.2)
        r.move_to(T, 0.02, 1.2)
        np.testing.assert_allclose(r.state().T_base_tcp, T, atol=1e-9)


def test_rtde_values_mirror_the_state_for_a_loopback_server(robot):
    from hybrid_handeye.drivers.sim.faults import FAULTS
    from hybrid_handeye.transforms import T_from_pose6

    start = robot.state().T_base_tcp
    robot.move_to(_shifted(start, [0.0, 0.2, 0.0]), 0.1, 0.5, asynchronous=True)
    robot.clock.sleep(0.5)  # cruising at 0.1 m/s along +y
    v = robot.rtde_values()
    # compare at the instant the values were taken (the machine may be busy between two reads)
    np.testing.assert_allclose(T_from_pose6(v["actual_TCP_pose"]), robot.T_base_tcp_at(v["timestamp"]), atol=1e-9)
    np.testing.assert_allclose(v["actual_TCP_speed"][:3], [0.0, 0.1, 0.0], atol=3e-3)  # joint-interpolated line
    assert len(v["actual_q"]) == 6 and np.max(np.abs(v["actual_qd"])) > 0
    robot.inject_fault("protective_stop")
    v = robot.rtde_values()
    assert v["safety_mode"] == FAULTS["protective_stop"]["safety_mode"]
    assert v["actual_TCP_speed"] == [0.0] * 6


def test_a_frozen_move_stands_where_it_was_at_its_instant_however_late_it_is_looked_at():
    """The emulator's 'after N COMMAND' holds the N-th move still this far into it: exactly there
    (applied as the arm's time passes it), not where a late thread happens to look."""
    cfg = {"sim": {"clock": "virtual", "time_scale": 1000, **PERFECT}}
    with SimRobot(cfg) as frozen, SimRobot(cfg) as free:
        T = _shifted(frozen.T_base_tcp_at(), [0.0, 0.2, 0.0])
        frozen.freeze_move(2, 0.4)
        for r in (frozen, free):
            r.move_to(r.T_base_tcp_at(), 0.1, 0.5)  # move 1: nowhere (frozen only on the 2nd)
            r.move_to(T, 0.1, 0.5, asynchronous=True)
        t0 = frozen.commanded_targets[1].controller_time_s
        assert free.commanded_targets[1].controller_time_s == t0  # the same virtual instants
        frozen.clock.sleep(5.0)  # past the freeze and past where the move would have ended
        free.clock.sleep(0.4)
        q = free.joints_at()
        assert np.abs(free.T_base_tcp_at()[:3, 3] - free.commanded_targets[0].T_base_tcp[:3, 3]).max() > 5e-3
        np.testing.assert_allclose(frozen.joints_at(), q, atol=1e-6)  # stands where it was 0.4 s in
        assert frozen.is_moving() and np.max(np.abs(frozen.joint_velocities())) < 1e-6  # the move not over
        frozen.unfreeze()
        frozen.wait_until_steady()
        np.testing.assert_allclose(frozen.T_base_tcp_at(), T, atol=1e-6)  # then it goes on to the target


def test_rtde_values_are_the_state_of_the_latest_2ms_cycle(robot):
    T = _shifted(robot.T_base_tcp_at(), [0.0, 0.1, 0.0])
    robot.move_to(T, 0.1, 0.5, asynchronous=True)
    robot.clock.sleep(0.3)
    for _ in range(3):
        v = robot.rtde_values()
        k = v["timestamp"] / 0.002
        assert abs(k - round(k)) < 1e-6 and v["timestamp"] <= robot.clock.now()  # on the grid, not ahead
        np.testing.assert_allclose(T_from_pose6(v["actual_TCP_pose"]), robot.T_base_tcp_at(v["timestamp"]),
                                   atol=1e-9)

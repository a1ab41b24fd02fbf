"""The loopback RTDE server: the real ur_rtde client against it (in a child process, because
ur_rtde's constructors hold the GIL), and the wire format checked with a raw socket client."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from hybrid_handeye.drivers.sim import controller as rs
from hybrid_handeye.drivers.sim import faults
from hybrid_handeye.drivers.sim.controller import protocol as wire

from tests.fakes.rtde import free_port, rtde_port_lock, wait_until


@pytest.fixture
def server_v5():
    with rtde_port_lock():
        sp = rs.ServerProcess(dashboard_port=free_port(), controller_version="5.11.1.108318").start()
        try:
            yield sp
        finally:
            sp.stop()


def _wait(pred, timeout_s=3.0):
    return wait_until(pred, timeout_s)


def test_real_client_streams_the_source_state_at_500_hz_for_e_series(server_v5):
    import rtde_receive

    pose = [0.123, -0.456, 0.789, 0.1, -2.0, 0.3]
    q = [0.5, -1.2, 1.1, -0.7, 1.57, -3.0]
    server_v5.command("pose " + " ".join(map(str, pose)))
    server_v5.command("q " + " ".join(map(str, q)))
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
    try:
        assert r.isConnected()
        assert _wait(lambda: r.getActualQ() == pytest.approx(q, abs=1e-12))
        assert r.getActualTCPPose() == pytest.approx(pose, abs=1e-12)
        assert r.getTargetTCPPose() == pytest.approx(pose, abs=1e-12)
        t0 = r.getTimestamp()
        assert _wait(lambda: r.getTimestamp() > t0 + 0.02)
        assert r.getRobotMode() == faults.ROBOT_MODE_RUNNING
        assert r.getSafetyMode() == faults.SAFETY_MODE_NORMAL
        assert r.getJointMode() == [255] * 6
        assert not r.isProtectiveStopped() and not r.isEmergencyStopped()
        stats = dict(kv.split("=") for kv in server_v5.command("stats").split())
        assert float(stats["frequency"]) == 500.0  # ur_rtde asks 500 Hz of an e-Series
        assert int(stats["outputs"]) > 50  # the whole default list, none NOT_FOUND
    finally:
        r.disconnect()


def test_protective_and_emergency_stop_bits_reach_the_client(server_v5):
    import rtde_receive

    r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
    try:
        server_v5.command("fault protective_stop")
        assert _wait(r.isProtectiveStopped)
        assert r.getSafetyMode() == faults.SAFETY_MODE_PROTECTIVE_STOP
        assert r.getSafetyStatusBits() & faults.SAFETY_BIT_PROTECTIVE_STOPPED
        server_v5.command("fault emergency_stop")
        assert _wait(r.isEmergencyStopped)
        assert not r.isProtectiveStopped()
        server_v5.command("clear")
        assert _wait(lambda: r.getSafetyStatusBits() == faults.SAFETY_BIT_NORMAL)
    finally:
        server_v5.command("clear")
        r.disconnect()


def test_dropped_connection_is_seen_by_the_client_and_reconnect_recovers(server_v5):
    import rtde_receive

    r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
    try:
        server_v5.command("drop")
        assert _wait(lambda: not r.isConnected())
        stale = r.getTimestamp()
        time.sleep(0.05)
        assert r.getTimestamp() == stale  # ur_rtde keeps returning the cached packet
        assert r.reconnect()
        assert _wait(lambda: r.getTimestamp() > stale)
    finally:
        r.disconnect()


def test_cb3_controller_streams_at_125_hz():
    import rtde_receive

    with rtde_port_lock(), rs.ServerProcess(dashboard_port=None, controller_version="3.15.7") as sp:
        r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
        try:
            t0 = r.getTimestamp()
            assert _wait(lambda: r.getTimestamp() > t0)
            stats = dict(kv.split("=") for kv in sp.command("stats").split())
            assert float(stats["frequency"]) == 125.0
        finally:
            r.disconnect()


# -- raw protocol, in-process (no ur_rtde involved) --------------------------------------------

class RawClient:
    def __init__(self, port):
        # generous: a busy CI machine may take a while to schedule the server thread; a hang still fails
        self.s = socket.create_connection(("127.0.0.1", port), timeout=10.0)

    def send(self, msg_type, body=b""):
        self.s.sendall(struct.pack(">HB", 3 + len(body), msg_type) + body)

    def recv(self):
        head = self._exact(3)
        size, msg_type = struct.unpack(">HB", head)
        return msg_type, self._exact(size - 3)

    def _exact(self, n):
        out = b""
        while len(out) < n:
            chunk = self.s.recv(n - len(out))
            if not chunk:
                raise EOFError
            out += chunk
        return out

    def setup(self, names, frequency=125.0):
        self.send(wire.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", frequency) + ",".join(names).encode())
        t, body = self.recv()
        assert t == wire.CONTROL_PACKAGE_SETUP_OUTPUTS
        return body[0], body[1:].decode().split(",")


@pytest.fixture
def inproc():
    port = free_port()
    src = {"actual_q": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], "actual_digital_input_bits": 2**40 + 5,
           "joint_mode": [253, 254, 255, 255, 255, 255], "timestamp": 12.5, "runtime_state": 2}
    server = rs.RTDEServer(state_source=lambda: dict(src), port=port, dashboard_port=free_port(),
                           controller_version=(3, 15, 7, 0)).start()
    client = RawClient(port)
    try:
        yield server, client, src
    finally:
        client.s.close()
        server.stop()


def test_handshake_version_and_documented_types(inproc):
    server, c, _ = inproc
    c.send(wire.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    assert c.recv() == (wire.REQUEST_PROTOCOL_VERSION, b"\x01")
    c.send(wire.GET_URCONTROL_VERSION)
    t, body = c.recv()
    assert struct.unpack(">IIII", body) == (3, 15, 7, 0)
    recipe, types = c.setup(["timestamp", "actual_q", "joint_mode", "actual_digital_input_bits",
                             "runtime_state", "robot_mode", "payload_cog", "output_bit_register_70"])
    assert recipe == 1
    assert types == ["DOUBLE", "VECTOR6D", "VECTOR6INT32", "UINT64", "UINT32", "INT32", "VECTOR3D", "BOOL"]
    recipe, types = c.setup(["timestamp", "no_such_variable"])
    assert recipe == 0 and types == ["DOUBLE", "NOT_FOUND"]


def test_data_packages_carry_the_source_values_in_recipe_order(inproc):
    server, c, src = inproc
    names = ["actual_digital_input_bits", "timestamp", "joint_mode", "actual_q", "runtime_state", "safety_status_bits"]
    _, types = c.setup(names)
    c.send(wire.CONTROL_PACKAGE_START)
    assert c.recv() == (wire.CONTROL_PACKAGE_START, b"\x01")
    t, body = c.recv()
    assert t == wire.DATA_PACKAGE and body[0] == 1
    values = wire.unpack_fields(types, body[1:])
    assert values == [2**40 + 5, 12.5, [253, 254, 255, 255, 255, 255], pytest.approx(src["actual_q"]), 2,
                      faults.SAFETY_BIT_NORMAL]
    assert len(body) == 1 + 8 + 8 + 24 + 48 + 4 + 4
    server.set_fault("protective_stop")
    for _ in range(20):  # packages already queued may predate the fault
        _, body = c.recv()
        if wire.unpack_fields(types, body[1:])[5] == faults.SAFETY_BIT_PROTECTIVE_STOPPED:
            break
    else:
        pytest.fail("the protective stop never reached the stream")


def test_pause_stops_the_stream_and_resume_restarts_it(inproc):
    server, c, _ = inproc
    c.setup(["timestamp"])
    c.send(wire.CONTROL_PACKAGE_START)
    c.recv()
    c.recv()
    server.pause_streaming()
    time.sleep(0.1)
    c.s.settimeout(0.2)
    drained = 0
    with pytest.raises(TimeoutError):
        while True:
            c.recv()
            drained += 1
            assert drained < 30, "still streaming while paused"
    server.resume_streaming()
    c.s.settimeout(2.0)
    assert c.recv()[0] == wire.DATA_PACKAGE


def test_client_pause_and_input_recipes(inproc):
    server, c, _ = inproc
    c.send(wire.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_24,input_double_register_3")
    t, body = c.recv()
    assert t == wire.CONTROL_PACKAGE_SETUP_INPUTS and body[0] == 1
    assert body[1:].decode() == "INT32,DOUBLE"
    c.send(wire.DATA_PACKAGE, struct.pack(">Bid", 1, -7, 2.5))
    c.send(wire.CONTROL_PACKAGE_PAUSE)
    assert c.recv() == (wire.CONTROL_PACKAGE_PAUSE, b"\x01")
    assert server.inputs == {"input_int_register_24": -7, "input_double_register_3": 2.5}


def test_dropped_connection_closes_the_socket(inproc):
    server, c, _ = inproc
    c.setup(["timestamp"])
    server.drop_connections()
    with pytest.raises((EOFError, ConnectionResetError)):
        for _ in range(1000):
            c.recv()


def test_dashboard_answers_model_version_and_unlocks_a_protective_stop(inproc):
    server, _, _ = inproc
    from hybrid_handeye.drivers.ur import dashboard_query

    replies = dashboard_query("127.0.0.1", ["get robot model", "PolyscopeVersion", "bogus"], server.dashboard_port)
    assert replies["get robot model"] == "UR5"
    assert replies["PolyscopeVersion"].startswith("URSoftware 3.15.7")
    assert replies["bogus"].startswith("could not understand")
    server.unlock_delay_s = 0.3  # a controller's is 5 s (the default)
    server.set_fault("protective_stop")
    assert dashboard_query("127.0.0.1", ["unlock protective stop"], server.dashboard_port)[
        "unlock protective stop"].startswith("Cannot unlock protective stop until 5s after occurrence")
    assert server.fault == "protective_stop"
    time.sleep(0.35)
    assert "Protective stop releasing" in dashboard_query(
        "127.0.0.1", ["unlock protective stop"], server.dashboard_port)["unlock protective stop"]
    assert server.fault is None


@pytest.mark.parametrize("version, known, refused", [
    ((5, 4, 3, 0), ["safetystatus", "safetymode", "PolyscopeVersion"],
     ["get robot model", "get serial number", "is in remote control"]),
    ((5, 6, 0, 0), ["get robot model", "get serial number", "is in remote control", "safetystatus"], []),
    ((5, 3, 0, 0), ["safetymode", "robotmode"], ["safetystatus", "get robot model"]),
    ((3, 11, 0, 0), ["safetymode", "PolyscopeVersion"], ["get robot model", "get serial number", "safetystatus"]),
    ((3, 15, 7, 0), ["get robot model", "get serial number"], ["safetystatus", "is in remote control"]),
])
def test_the_dashboard_answers_what_its_version_has(version, known, refused):
    from hybrid_handeye.drivers.sim.controller import dashboard

    server = rs.RTDEServer(controller_version=version)  # not started: the replies only
    for cmd in known:
        assert not dashboard.reply(server, cmd).startswith("could not understand"), (version, cmd)
    for cmd in refused:
        assert dashboard.reply(server, cmd) == f"could not understand: '{cmd}'", (version, cmd)


def test_server_binds_loopback_only_and_stops_cleanly():
    port = free_port()
    server = rs.RTDEServer(port=port, dashboard_port=None).start()
    try:
        assert server._listeners[0].getsockname()[0] == "127.0.0.1"
    finally:
        server.stop()
    assert not [t for t in server._threads if t.is_alive()]
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=1.0)


def test_pack_value_rejects_wrong_vector_length():
    with pytest.raises(ValueError):
        wire.pack_value("VECTOR6D", [1.0, 2.0])
    assert struct.unpack(">3d", wire.pack_value("VECTOR3D", [1, 2, math.pi])) == (1.0, 2.0, math.pi)


def _draw(type_name, rng):
    """A value of an RTDE type as sources give them: Python or numpy numbers, lists or arrays, a
    float or bool where an integer goes, an int where a double goes, or None (the neutral value)."""
    fmt = wire.TYPE_FORMATS[type_name]
    n, code = (int(fmt[:-1]), fmt[-1]) if len(fmt) > 1 else (1, fmt)
    if rng.random() < 0.1:
        return None
    if code == "d":
        vals = [rng.normal(0, 10) if rng.random() < 0.8 else int(rng.integers(-5, 5)) for _ in range(n)]
    elif code == "?":
        vals = [bool(rng.integers(2)) if rng.random() < 0.7 else int(rng.integers(3)) for _ in range(n)]
    else:
        hi = {"B": 255, "i": 2**31 - 1, "I": 2**32 - 1, "Q": 2**64 - 1}[code]
        lo = -(2**31) if code == "i" else 0
        vals = [int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if code == "Q" else np.int64))
                for _ in range(n)]
        kind = rng.random()
        if kind < 0.2:
            vals = [float(v % 1000) + 0.7 for v in vals]  # a float where an integer goes: truncated
        elif kind < 0.3:
            vals = [bool(v % 2) for v in vals]
    if n == 1:
        return vals[0]
    return np.array(vals) if rng.random() < 0.3 else vals


def test_an_output_recipes_one_struct_packs_the_bytes_field_by_field_packing_does():
    """Every output type, and a recipe of every output variable, packed in the recipe's one
    precompiled struct gives the field-by-field packing's bytes, byte for byte."""
    rng = np.random.default_rng(5)
    each_type = {f"field_{t}": t for t in wire.TYPE_FORMATS}  # VECTOR6UINT32 too, which no output has
    recipes = [{n: t} for n, t in each_type.items()] + [each_type, wire.OUTPUT_TYPES]
    for recipe_types in recipes:
        names, types = list(recipe_types), list(recipe_types.values())
        recipe = wire.OutputRecipe(names, types)
        for _ in range(40):
            values = {n: _draw(t, rng) for n, t in zip(names, types)}
            if rng.random() < 0.2:
                values.pop(names[0])  # a variable the state does not give: its neutral value
            expected = wire.pack_fields(types, [values.get(n) for n in names])
            assert recipe.pack(values) == expected
            assert struct.unpack_from(">HBB", expected) == (len(expected), wire.DATA_PACKAGE, 1)
            decoded = wire.unpack_fields(types, expected[4:])
            assert len(decoded) == len(names)


def test_an_output_recipe_refuses_what_field_by_field_packing_refuses():
    recipe = wire.OutputRecipe(["actual_q", "payload_cog"], ["VECTOR6D", "VECTOR3D"])
    with pytest.raises(ValueError):  # 7 + 2 values: the right count, the wrong vectors
        recipe.pack({"actual_q": [0.0] * 7, "payload_cog": [0.0] * 2})
    with pytest.raises(struct.error):
        wire.OutputRecipe(["robot_mode"], ["INT32"]).pack({"robot_mode": 2**31})


def test_the_stream_reads_the_values_once_a_cycle_for_every_client_and_recipe():
    calls = []

    def source():
        calls.append(1)
        return {"timestamp": 0.002 * len(calls), "actual_q": [0.1 * len(calls)] * 6}

    server = rs.RTDEServer(state_source=source, controller_version=(5, 11, 1, 0))  # not started
    cycle = [7]
    server.cycle = lambda now=None: cycle[0]
    receive = wire.OutputRecipe(["timestamp", "actual_q"], ["DOUBLE", "VECTOR6D"])
    control = wire.OutputRecipe(["timestamp", "robot_mode"], ["DOUBLE", "INT32"])
    first, stamp = server.cycle_package(receive)
    assert server.cycle_package(receive) == (first, stamp)  # the other client of the cycle
    other, other_stamp = server.cycle_package(control)
    assert len(calls) == 1 and other_stamp == stamp == 0.002
    assert wire.unpack_fields(["DOUBLE", "INT32"], other[4:]) == [0.002, faults.ROBOT_MODE_RUNNING]
    cycle[0] = 8
    nxt, stamp = server.cycle_package(receive)
    assert len(calls) == 2 and stamp == 0.004
    assert wire.unpack_fields(["DOUBLE", "VECTOR6D"], nxt[4:]) == [0.004, pytest.approx([0.2] * 6)]


def test_a_streams_slots_are_on_the_controllers_cycle_grid():
    server = rs.RTDEServer(controller_version=(3, 15, 7, 0))  # a CB3: 8 ms cycles
    k = server.cycle()
    start = server.cycle_start(k)
    assert start <= time.monotonic() and server.cycle(start + 0.004) == k
    assert server.cycle_start(k + 1) - start == pytest.approx(0.008)
    assert server.cycle(server.cycle_start(k + 3)) == k + 3


def test_real_client_sees_a_state_source_consistent_with_its_timestamps():
    import rtde_receive

    from tests.fakes.rtde import wave_at

    with rtde_port_lock(), rs.ServerProcess(dashboard_port=None, controller_version="3.15.7",
                                            source="tests.fakes.rtde:wave_source") as sp:
        assert sp.command("stats")
        r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
        try:
            checked, deadline = 0, time.monotonic() + 3.0
            while checked < 5 and time.monotonic() < deadline:
                t1, q, pose, t2 = r.getTimestamp(), r.getActualQ(), r.getActualTCPPose(), r.getTimestamp()
                if t1 == t2 and t1 > 0:  # no package arrived between the reads
                    q_exp, pose_exp = wave_at(t1)
                    assert q == pytest.approx(q_exp, abs=1e-12)
                    assert pose == pytest.approx(pose_exp, abs=1e-12)
                    checked += 1
                time.sleep(0.03)
            assert checked == 5
        finally:
            r.disconnect()


def test_robot_state_source_streams_a_robot_through_the_wire():
    from hybrid_handeye.drivers.sim.robot import SimRobot
    from hybrid_handeye.drivers.ur import matrix_to_pose

    # without reading noise: the test compares a reading through the wire with one taken directly
    robot = SimRobot({"driver": "sim", "sim": {"realtime": True, "reading_noise": None}})
    port = free_port()
    server = rs.RTDEServer(state_source=rs.robot_state_source(robot), port=port, dashboard_port=free_port())
    server.unlock_delay_s = 0.0  # unlocked as soon as asked (the 5 s refusal: the dashboard test)
    server.start()
    try:
        c = RawClient(port)
        _, types = c.setup(["timestamp", "actual_q", "actual_TCP_pose", "safety_status_bits"])
        c.send(wire.CONTROL_PACKAGE_START)
        c.recv()
        ts, q, pose, bits = wire.unpack_fields(types, c.recv()[1][1:])
        snap = robot.snapshot()
        assert q == pytest.approx(list(snap.joints), abs=1e-12)
        assert pose == pytest.approx(matrix_to_pose(snap.T_base_tcp), abs=1e-9)
        assert 0 <= snap.controller_time_s - ts < 1.0 and bits == faults.SAFETY_BIT_NORMAL
        robot.inject_fault("protective_stop")
        for _ in range(50):
            if wire.unpack_fields(types, c.recv()[1][1:])[3] == faults.SAFETY_BIT_PROTECTIVE_STOPPED:
                break
        else:
            pytest.fail("the robot's protective stop never reached the stream")
        from hybrid_handeye.drivers.ur import dashboard_query

        dashboard_query("127.0.0.1", ["unlock protective stop"], server.dashboard_port)
        assert robot.snapshot().fault is None
        c.s.close()
    finally:
        server.stop()


def test_robot_state_source_maps_a_plain_robot():
    """A Robot without rtde_values(): pose as a rotation vector, joint speeds by difference,
    faults onto the safety words."""
    import numpy as np
    from hybrid_handeye.drivers.base import RobotState

    class Plain:
        def __init__(self):
            self.t, self.q, self.fault = 1.0, np.zeros(6), None

        def state(self):
            T = np.eye(4)
            T[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]  # 180 deg about x
            T[:3, 3] = [0.1, 0.2, 0.3]
            return RobotState(T_base_tcp=T, joints=self.q.copy(), controller_time_s=self.t, host_time_ns=0,
                              fault=self.fault)

        def move_to(self, *a):
            pass

    robot = Plain()
    src = rs.robot_state_source(robot)
    v = src()
    assert v["actual_TCP_pose"][:3] == pytest.approx([0.1, 0.2, 0.3])
    assert np.abs(v["actual_TCP_pose"][3:]) == pytest.approx([math.pi, 0, 0], abs=1e-12)
    assert v["actual_qd"] == [0.0] * 6 and "safety_mode" not in v
    robot.t, robot.q, robot.fault = 1.5, np.full(6, 0.1), "emergency_stop"
    v = src()
    assert v["actual_qd"] == pytest.approx([0.2] * 6)
    assert v["safety_status_bits"] == faults.FAULTS["emergency_stop"]["safety_status_bits"]
    assert src.robot is robot


def test_a_late_stream_skips_the_slots_it_missed_instead_of_sending_them_in_a_burst():
    from hybrid_handeye.drivers.sim.controller.rtde_session import _next_slot

    assert _next_slot(1.000, 0.002, 1.0005) == pytest.approx(1.002)  # on time: the next slot
    late = _next_slot(1.000, 0.002, 1.0131)  # woke 13 ms late: the next slot after now, on the grid
    assert late == pytest.approx(1.014) and late > 1.0131


def test_a_closed_clients_registers_are_free_at_once_though_its_thread_has_not_noticed():
    """A controller frees a closed connection's input registers at once: ur_rtde's reconnect after a
    timeout must not be answered IN_USE by its former self, while a live client's stay held."""
    from hybrid_handeye.drivers.sim.controller.rtde_session import RTDESession

    server = rs.RTDEServer(controller_version=(5, 11, 1, 0))  # not started: no session threads
    a, a_peer = socket.socketpair()
    b, b_peer = socket.socketpair()
    try:
        first, second = RTDESession(server, a), RTDESession(server, b)
        names = ["input_int_register_0", "input_double_register_0"]
        assert server.claim_inputs(first.owner, names, holder=first) == []
        assert server.claim_inputs(second.owner, names, holder=second) == names  # held by a live client
        a_peer.sendall(b"\x00")  # data waiting is not a close
        assert server.claim_inputs(second.owner, names, holder=second) == names
        assert not first.peer_closed()
        assert a.recv(1) == b"\x00"  # what the session's thread reads in its loop
        a_peer.close()  # the first client is gone; its session thread would notice only later
        assert first.peer_closed()
        assert server.claim_inputs(second.owner, names, holder=second) == []
        assert server.held_registers == {n: second.owner for n in names}
    finally:
        for s in (a, b, b_peer):
            s.close()

"""The loopback controller's dashboard server (UR's text protocol on port 29999, one line per
command): model, serial and version queries, robot and safety modes, power on/off and brake
release, the program's state and ``stop``, remote control, closing popups, and unlocking a
protective stop (refused within ``unlock_delay_s`` of the stop, as a real controller refuses
within 5 s). A command the controller's version does not have yet is not understood, as on a
controller (``get robot model`` and ``get serial number`` from 3.12 / 5.6, ``safetystatus`` from 5.4,
``is in remote control`` from 5.6: :data:`drivers.ur_identity.SINCE`); and one command a real
controller does not have, ``sim hand_guide`` (the simulated
operator's hand on an arm in teach mode, :mod:`drivers.sim.emulated`)."""

from __future__ import annotations

import select
import socket
import time
from typing import TYPE_CHECKING

from hybrid_handeye.drivers.sim.controller.rtde_session import MAX_LOOP_WAIT_S
from hybrid_handeye.drivers.sim.emulated import HAND_COMMAND
from hybrid_handeye.drivers.sim.faults import ROBOT_MODE_POWER_OFF, ROBOT_MODES
from hybrid_handeye.drivers.ur_identity import dashboard_knows

if TYPE_CHECKING:
    from hybrid_handeye.drivers.sim.controller.server import RTDEServer

GREETING = b"Connected: Universal Robots Dashboard Server\n"


def serve(server: RTDEServer, conn: socket.socket) -> None:
    """Answer one dashboard connection line by line until it quits, the server stops or
    ``drop_connections()`` ends it."""
    buf = b""
    generation = server.generation
    try:
        conn.sendall(GREETING)
        while server.serving(generation):
            readable, _, _ = select.select([conn], [], [], MAX_LOOP_WAIT_S)
            if not readable:
                continue
            chunk = conn.recv(4096)
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                cmd = line.decode("utf-8", "replace").strip()
                server.record_dashboard_command(cmd)
                conn.sendall(reply(server, cmd).encode() + b"\n")
                if cmd == "quit":
                    return
    except OSError:
        return
    finally:
        conn.close()


def reply(server: RTDEServer, cmd: str) -> str:
    """The controller's answer to one dashboard command."""
    major, minor, bugfix, build = server.controller_version
    if not dashboard_knows(cmd, server.controller_version):
        return f"could not understand: '{cmd}'"
    if cmd == "PolyscopeVersion":
        return f"URSoftware {major}.{minor}.{bugfix}.{build} (loopback)"
    if cmd == "get robot model":
        return server.robot_model
    if cmd == "get serial number":
        return server.serial_number
    if cmd == "robotmode":
        return f"Robotmode: {ROBOT_MODES.get(server.robot_mode, server.robot_mode)}"
    power = _power(server, cmd)
    if power:
        return power
    if cmd in ("programState", "running", "stop", "get loaded program"):
        return _program(server, cmd)
    fault = server.fault or server.source_fault()
    if cmd == "safetystatus" or cmd == "safetymode":
        name = {None: "NORMAL", "protective_stop": "PROTECTIVE_STOP", "recovery": "RECOVERY",
                "emergency_stop": "ROBOT_EMERGENCY_STOP"}.get(fault, "FAULT")
        return f"{'Safetystatus' if cmd == 'safetystatus' else 'Safetymode'}: {name}"
    if cmd == "is in remote control":
        return "true"
    if cmd == "unlock protective stop":
        wait_s = server.unlock_delay_s * server.delay_scale
        if fault == "protective_stop" and time.monotonic() - server.fault_since >= wait_s:
            server.set_fault(None)
            return "Protective stop releasing"
        return ("Cannot unlock protective stop until 5s after occurrence. "
                "Always inspect cause of protective stop before unlocking")
    if cmd == "close safety popup" or cmd == "close popup":
        return "closing safety popup" if "safety" in cmd else "closing popup"
    if cmd == "quit":
        return "Disconnected"
    if cmd.startswith(HAND_COMMAND + " "):
        return _hand_guide(server, cmd[len(HAND_COMMAND):].split())
    return f"could not understand: '{cmd}'"


def _hand_guide(server: RTDEServer, words: list[str]) -> str:
    """The emulator-only ``sim hand_guide x y z rx ry rz``: the simulated operator's hand moves the
    arm to a TCP pose, which only an arm in teach mode lets it do (``drivers.sim.emulated``).
    Answers ``hand_guide: ok q1 .. q6`` or ``hand_guide: refused (why)``."""
    import math

    from hybrid_handeye import transforms as tf
    from hybrid_handeye.drivers.errors import DriverError

    robot = server.robot
    try:
        values = [float(w) for w in words]
    except ValueError:
        values = []
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        return "hand_guide: refused (give six numbers: x y z rx ry rz)"
    if robot is None or not hasattr(robot, "drag_to"):
        return "hand_guide: refused (no simulated arm: start the controller with --sim)"
    try:
        q = robot.drag_to(tf.T_from_pose6(values))
    except DriverError as exc:
        return f"hand_guide: refused ({exc})"
    return "hand_guide: ok " + " ".join(f"{v:.12g}" for v in q)


def _power(server: RTDEServer, cmd: str) -> str:
    """``power on`` (POWER_OFF -> POWER_ON -> BOOTING -> IDLE), ``brake release`` (powering on
    first if off, then BACKDRIVE -> RUNNING), ``power off``: :class:`.modes.RobotModes`."""
    if cmd == "power on":
        server.modes.power_on()
        return "Powering on"
    if cmd == "brake release":
        server.modes.brake_release()
        return "Brake releasing"
    if cmd == "power off":
        server.set_robot_mode(ROBOT_MODE_POWER_OFF)
        return "Powering off"
    return ""


def _program(server: RTDEServer, cmd: str) -> str:
    running = server.program_running()
    if cmd == "programState":
        return f"{'PLAYING' if running else 'STOPPED'} {'rtde_control' if server.program else '<unnamed>'}"
    if cmd == "running":
        return f"Program running: {'true' if running else 'false'}"
    if cmd == "get loaded program":
        return "Loaded program: <unnamed>" if server.program else "No program loaded"
    server.stop_program("stopped from the dashboard")
    return "Stopped"

"""``python -m hybrid_handeye.drivers.sim.controller``: the loopback UR controller on 127.0.0.1,
controlled through stdin (see ``--help`` and :mod:`drivers.sim.controller`)."""

from __future__ import annotations

import argparse
import math
import select
import sys
import threading
import time

from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.sim.controller.protocol import DASHBOARD_PORT, RTDE_PORT
from hybrid_handeye.drivers.sim.controller.server import HOST, SCRIPT_PORTS, ArmedCommand, RTDEServer
from hybrid_handeye.drivers.sim.controller.sources import controller_model, robot_state_source
from hybrid_handeye.drivers.sim.faults import ROBOT_MODE_POWER_OFF


def _parse_version(text: str) -> tuple[int, int, int, int]:
    parts = [int(p) for p in text.split(".")]
    if not 1 <= len(parts) <= 4:
        raise argparse.ArgumentTypeError(f"controller version {text!r}: use MAJOR.MINOR.BUGFIX.BUILD")
    return tuple(parts + [0] * (4 - len(parts)))


def _control(server: RTDEServer, line: str) -> str:
    words = line.split()
    if not words:
        return "ok"
    cmd, args = words[0], words[1:]
    if cmd == "pause":
        server.pause_streaming()
    elif cmd == "resume":
        server.resume_streaming()
    elif cmd == "drop":
        server.drop_connections()
    elif cmd == "fault":
        server.set_fault(args[0] if args else "protective_stop")
    elif cmd == "clear":
        server.set_fault(None)
    elif cmd == "power":  # the pendant's buttons: power on and brake release take their time
        if not args or args[0] not in ("off", "on", "release"):
            return "error: power off|on|release"
        {"off": lambda: server.set_robot_mode(ROBOT_MODE_POWER_OFF), "on": server.modes.power_on,
         "release": server.modes.brake_release}[args[0]]()
    elif cmd == "slider":  # the pendant's speed slider, 0.01-1
        server.set_speed_fraction(float(args[0]))
    elif cmd == "refuse":  # the arm's N-th target ends the program with a runtime error
        server.refuse_at = int(args[0])
    elif cmd == "hold":  # an input register held by a fieldbus unit (EtherNet/IP, PROFINET, MODBUS)
        if not args or server.claim_inputs("EtherNet/IP", args):
            return "error: hold REGISTER... (free ones)"
    elif cmd == "script_stop":  # the pendant's stop button
        server.stop_program("stopped from the pendant")
    elif cmd == "program":
        program = server.program
        state = "none" if program is None else ("running" if program.running else f"ended={program.ended!r}")
        done = ",".join(program.commands[-20:]) if program else ""
        return f"ok state={state} commands={done} log={server.program_log[-1:] or ''}"
    elif cmd in ("pose", "q"):
        values = [float(a) for a in args]
        if len(values) != 6:
            return f"error: {cmd} needs 6 numbers"
        server.static_state.set(**{"actual_TCP_pose" if cmd == "pose" else "actual_q": values})
    elif cmd == "move":
        robot = getattr(server.state_source, "robot", None)
        values = [float(a) for a in args]
        if robot is None or len(values) not in (6, 8):
            return "error: move x y z rx ry rz [speed acceleration] needs a robot source (--sim)"
        if not all(math.isfinite(v) for v in values):
            return "error: move needs finite numbers"
        speed, acc = values[6:] or [0.1, 0.5]
        target = tf.T_from_pose6(values[:6])
        try:
            robot.move_to(target, speed, acc, asynchronous=True)
        except TypeError:
            robot.move_to(target, speed, acc)
    elif cmd == "targets":  # every move the arm was sent: accepted (1/0) x y z rx ry rz speed acceleration
        robot = getattr(server.state_source, "robot", None)
        sent = list(getattr(robot, "commanded_targets", []))
        return "ok " + ";".join(" ".join([str(int(c.accepted))] + [f"{v:.9g}" for v in tf.pose6_from_T(c.T_base_tcp)]
                                         + [f"{c.speed:.9g}", f"{c.acceleration:.9g}"]) for c in sent)
    elif cmd == "after":  # after N COMMAND...: COMMAND in the middle of the arm's N-th move (_after)
        robot = getattr(server.state_source, "robot", None)
        if (not hasattr(robot, "freeze_move") or len(args) < 2 or not args[0].isdigit()
                or args[1] in ("after", "quit")):
            return "error: after N COMMAND... needs a robot source (--sim / --rig), a count and a command"
        armed = server.arm(int(args[0]), " ".join(args[1:]), AFTER_UNDER_WAY_S)  # that move will stand still
        threading.Thread(target=_after, args=(server, robot, armed), daemon=True).start()
    elif cmd == "modes":  # the robot modes the arm has been in: "since_s:mode" (monotonic s), oldest first
        return "ok " + " ".join(f"{t:.4f}:{m}" for t, m in server.modes.history())
    elif cmd == "stats":
        return (f"ok sent={server.packages_sent} frequency={server.requested_frequency} "
                f"outputs={len(server.requested_outputs)}")
    elif cmd == "dashboard":
        return "ok " + "|".join(server.dashboard_commands)
    else:
        return f"error: unknown command {cmd!r}"
    return "ok"


AFTER_WAIT_S = 300.0  # an armed 'after' gives up when the arm has not been sent that many targets by then
AFTER_UNDER_WAY_S = 0.3  # ... and the arm stands still this long (its clock) into that move until it is done


def _after(server: RTDEServer, robot, armed: ArmedCommand) -> None:
    """Carry out ``armed.line`` in the middle of the arm's move to its ``armed.n``-th target,
    however late this thread or the stream run on a loaded machine: the arm stands still
    AFTER_UNDER_WAY_S into the move until the clients have seen it there and the control client's
    moveL has returned (:meth:`RTDEServer.ready`); a dropped link lets it go on (a drop does not
    stop an arm), a fault stops it there. Bounded by AFTER_WAIT_S."""
    deadline = time.monotonic() + AFTER_WAIT_S
    try:
        while not server.ready(armed):
            if time.monotonic() > deadline:
                return
            time.sleep(0.002)
        if armed.line.split()[0] == "drop":
            robot.unfreeze()
        _control(server, armed.line)
    except (ValueError, IndexError, DriverError):
        pass
    finally:
        robot.unfreeze()


# a simulated UR5 without kinematic error or reading noise: it reports exactly the pose it was sent to
PERFECT_ROBOT = {"kinematic_error": None, "reading_noise": None}


def load_rig(path: str) -> dict:
    """A rig file as a plain mapping (``DriverError`` naming the file when it cannot be read)."""
    from hybrid_handeye.input_file import read_text
    from hybrid_handeye.yaml_text import load_mapping

    text = read_text(path, f"rig file {path}", "Give the path of a rig YAML file (see examples/sim_rig.yaml).",
                     DriverError)
    return load_mapping(text, f"rig file {path}", DriverError, "'board', 'robot' and 'cameras' sections")


def rig_arm(path: str, raw: dict):
    """The emulated arm of the rig file ``path`` (its mapping ``raw``), every problem of the file
    named in one :class:`DriverError`, each key given twice and each setting with its line."""
    from hybrid_handeye.drivers.factory import emulator_robot
    from hybrid_handeye.settings import gather, problems_of, raise_all
    from hybrid_handeye.yaml_text import duplicate_keys, locate_all

    where = f"rig file {path}"
    with open(path, encoding="utf-8") as f:
        text = f.read()
    duplicates = [DriverError(d) for d in duplicate_keys(text, where)]
    try:
        return gather({"duplicate keys": lambda: raise_all(duplicates, where, DriverError),
                       "arm": lambda: emulator_robot(raw, where)}, where, DriverError, (DriverError,))["arm"]
    except DriverError as exc:
        raise_all([DriverError(p) for p in locate_all(problems_of(exc), where, text)], where, DriverError)
        raise


def _load_source(spec: str | None, sim: bool, perfect: bool = False, rig: str | None = None):
    if rig:  # the rig's emulated arm, started where its simulated cameras expect it
        robot = rig_arm(rig, load_rig(rig))
        robot.connect()
        return robot_state_source(robot)
    if sim:
        from hybrid_handeye.drivers.sim.robot import SimRobot

        robot = SimRobot({"driver": "sim", "sim": {"realtime": True, **(PERFECT_ROBOT if perfect else {})}})
        robot.connect()
        return robot_state_source(robot)
    if not spec:
        return None
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"--source {spec!r}: use MODULE:CALLABLE")
    import importlib

    obj = getattr(importlib.import_module(module_name), attr)()
    if hasattr(obj, "snapshot") or (hasattr(obj, "state") and hasattr(obj, "move_to")):
        if hasattr(obj, "connect"):
            obj.connect()
        return robot_state_source(obj)
    if not callable(obj):
        raise ValueError(f"--source {spec!r} returned {type(obj).__name__}, not a state source or a Robot")
    return obj


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hybrid_handeye.drivers.sim.controller",
                                description="Loopback UR controller (RTDE + dashboard) on 127.0.0.1.")
    p.add_argument("--host", default=HOST, help="loopback address to listen on (127.x.y.z)")
    p.add_argument("--port", type=int, default=RTDE_PORT, help="RTDE port (ur_rtde always uses 30004)")
    p.add_argument("--script-ports", action="store_true",
                   help=f"take programs on ports {', '.join(map(str, SCRIPT_PORTS))} (ur_rtde's control interface)")
    p.add_argument("--dashboard-port", type=int, default=DASHBOARD_PORT)
    p.add_argument("--no-dashboard", action="store_true")
    p.add_argument("--controller-version", type=_parse_version, default=(5, 11, 1, 108318),
                   help="reported version; major <= 3 streams at 125 Hz, else 500 Hz")
    p.add_argument("--stdin-control", action="store_true",
                   help="machine mode: answer each stdin command with 'ok ...' (for ServerProcess)")
    p.add_argument("--bind-retry", type=float, default=0.0, metavar="S",
                   help="retry a port in use for up to S seconds")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until quit/EOF)")
    p.add_argument("--source", metavar="MODULE:CALLABLE",
                   help="stream CALLABLE() instead of the static state: a state_source (-> dict) or a Robot")
    p.add_argument("--sim", action="store_true", help="stream the simulated UR5 in real time (command 'move')")
    p.add_argument("--perfect-robot", action="store_true",
                   help="with --sim: no kinematic error and no reading noise (the default is a UR5-typical arm)")
    p.add_argument("--rig", metavar="RIG",
                   help="stream the simulated UR5 of this rig file's robot.sim, started where its simulated "
                        "cameras expect it (drivers.sim.emulated)")
    p.add_argument("--unlock-delay", type=float, default=5.0, metavar="S",
                   help="refuse 'unlock protective stop' for S seconds after the stop (a real UR: 5)")
    p.add_argument("--delay-scale", type=float, default=1.0, metavar="K",
                   help="scale the controller's delays (power on, brake release, the unlock delay) by K; "
                        "1 is a controller's pace, tests use less")
    p.add_argument("--lenient", action="store_true",
                   help="the simulated arm's own turn limits and a dead stop instead of a controller's moveL "
                        "v/a for the turn and stopL's deceleration")
    p.add_argument("--priority", action="store_true",
                   help="ask the OS for a controller's scheduling priority (nice -10, when allowed)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.priority:
        from hybrid_handeye.drivers.sim.controller.process import controller_priority

        print(f"loopback controller: {controller_priority()}", file=sys.stderr, flush=True)
    if args.rig and (args.perfect_robot or args.source):
        print("--rig takes the arm from the rig file: give its error as robot.sim.kinematic_error / reading_noise "
              "(null for a perfect arm) instead of --perfect-robot or --source", file=sys.stderr)
        return 2
    try:
        source = _load_source(args.source, args.sim, args.perfect_robot, args.rig)
    except (ImportError, AttributeError, ValueError, DriverError) as exc:
        print(f"cannot load the state source: {exc}", file=sys.stderr)
        return 2
    try:
        server = RTDEServer(state_source=source, port=args.port, controller_version=args.controller_version,
                            dashboard_port=None if args.no_dashboard else args.dashboard_port, host=args.host,
                            script_ports=SCRIPT_PORTS if args.script_ports else (),
                            robot_model=controller_model(source, args.controller_version),
                            delay_scale=args.delay_scale, strict=not args.lenient)
    except ValueError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    server.unlock_delay_s = args.unlock_delay
    try:
        server.start(bind_retry_s=args.bind_retry)
    except OSError as exc:
        print(f"cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    print("ready" if args.stdin_control else
          f"loopback UR controller on {args.host}:{args.port} (dashboard {server.dashboard_port}); "
          "commands: pause, resume, drop, fault [protective_stop|emergency_stop|recovery], clear, "
          "power off|on|release, slider F, refuse N, hold REGISTER, script_stop, program, "
          "pose x y z rx ry rz, q q1..q6, move x y z rx ry rz [v a] (--sim), targets, after N COMMAND, modes, stats, "
          "quit", flush=True)
    _serve_stdin(server, args.duration)
    if args.stdin_control:
        print("ok", flush=True)
    return 0


def _serve_stdin(server, duration: float) -> None:
    """Answer the commands on stdin until quit, end of input, Ctrl-C or ``duration`` seconds (0:
    no limit); then stop the server."""
    deadline = time.monotonic() + duration if duration > 0 else None
    try:
        while deadline is None or time.monotonic() < deadline:
            wait = 0.5 if deadline is None else max(0.0, min(0.5, deadline - time.monotonic()))
            readable, _, _ = select.select([sys.stdin], [], [], wait)
            if not readable:
                continue
            line = sys.stdin.readline()
            if not line or line.strip() == "quit":
                break
            try:
                reply = _control(server, line.strip())
            except (ValueError, IndexError, DriverError) as exc:
                reply = f"error: {exc}"
            print(reply, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


if __name__ == "__main__":
    sys.exit(main())

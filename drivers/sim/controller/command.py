"""``handeye sim-robot``: the emulated UR controller in the foreground, until Ctrl-C.

It listens on a loopback address only (UR's fixed ports: RTDE 30004, dashboard 29999, script
ports 30001-30003) and drives the simulated UR5 in real time, so a rig file with
``robot: {driver: ur, host: 127.0.0.1}`` runs the real ur_rtde client against it.

``--rig RIG``: the arm is that rig's ``robot.sim`` (seed, kinematic error, ...), started where
the rig's simulated cameras expect it, and it listens on the rig's ``robot.host``; then
``handeye acquire --rig RIG --move`` (or ``--freedrive``) in another terminal records a session
of the emulated arm seen by the simulated cameras (:mod:`drivers.sim.emulated`)."""

from __future__ import annotations

import argparse
import time

from hybrid_handeye.drivers.errors import DriverError


def _version(text: str) -> tuple[int, int, int, int]:
    try:
        parts = [int(p) for p in text.split(".")]
    except ValueError:
        parts = []
    if not 1 <= len(parts) <= 4 or min(parts) < 0:
        raise DriverError(f"--version {text!r} is not a controller version; give MAJOR.MINOR, e.g. 5.11 "
                          "(e-Series) or 3.15 (CB3).")
    return tuple(parts + [0] * (4 - len(parts)))


def add_arguments(parser) -> None:
    parser.add_argument("--host", default=None,
                        help="loopback address to listen on (127.x.y.z; default: the rig's robot.host, else 127.0.0.1)")
    parser.add_argument("--rig", metavar="RIG", default=None,
                        help="emulate the arm of this rig file (robot.sim), started where its simulated cameras "
                             "see the first board pose")
    parser.add_argument("--version", default=None, metavar="X.Y",
                        help="controller version to report: 5.x streams at 500 Hz, 3.x (CB3) at 125 Hz "
                             "(default: the arm's, 3.15 for a CB3 arm such as the UR5, 5.11 for an e-Series, 5.15 "
                             "for a UR20 or UR30)")
    parser.add_argument("--duration", type=float, default=0.0, help=argparse.SUPPRESS)


def run(args) -> int:
    from hybrid_handeye.drivers.sim.controller.protocol import DASHBOARD_PORT, RTDE_PORT
    from hybrid_handeye.drivers.sim.controller.server import SCRIPT_PORTS, RTDEServer
    from hybrid_handeye.drivers.sim.controller.sources import controller_model, robot_state_source
    from hybrid_handeye.drivers.sim.robot import SimRobot

    rig = None
    if args.rig:
        from hybrid_handeye.drivers.sim.controller.__main__ import load_rig

        rig = load_rig(args.rig)
    host = args.host or str(((rig or {}).get("robot") or {}).get("host") or "127.0.0.1")
    if not host.startswith("127."):
        raise DriverError(f"--host {host!r}: the emulated controller listens on a loopback address only "
                          "(127.x.y.z, e.g. 127.0.0.1), so nothing outside this machine can reach it.")
    if args.version is not None:
        version = _version(args.version)  # a bad one is refused before the arm is built
    if rig is not None:
        from hybrid_handeye.drivers.sim.controller.__main__ import rig_arm

        robot = rig_arm(args.rig, rig)
    else:
        robot = SimRobot({"driver": "sim", "sim": {"realtime": True}})
    if args.version is None:
        from hybrid_handeye.ur_arms import controller_identity

        version = _version(controller_identity(robot.arm)[1])
    source = robot_state_source(robot)
    try:
        model = controller_model(source, version)
    except ValueError as exc:
        raise DriverError(f"--version {args.version}: {exc}.") from None
    robot.connect()
    from hybrid_handeye.drivers.sim.controller.process import controller_priority

    scheduled = controller_priority()  # before the server's threads start: they inherit it
    server = RTDEServer(state_source=source, controller_version=version, host=host, script_ports=SCRIPT_PORTS,
                        robot_model=model)
    try:
        server.start(bind_retry_s=1.0)
    except OSError as exc:
        raise DriverError(f"cannot listen on {host} (ports {RTDE_PORT}, {DASHBOARD_PORT}, "
                          f"{', '.join(map(str, SCRIPT_PORTS))}): {exc}. Another controller or emulator "
                          "holds them; stop it, or use another address such as --host 127.0.0.2.") from None
    if rig is not None:
        print(f"emulated UR controller {'.'.join(map(str, version))} on {host}: the {robot.arm} of {args.rig}; run\n"
              f"  handeye acquire --rig {args.rig} --out REC.mcap --move\n(running {scheduled})\nCtrl-C to stop.",
              flush=True)
    else:
        print(f"emulated UR controller {'.'.join(map(str, version))} (simulated {robot.arm}) on {host}; "
              f"point a rig file at it with\n  robot: {{driver: ur, host: {host}}}\n(running {scheduled})\n"
              "Ctrl-C to stop.", flush=True)
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        robot.close()
    print("emulated UR controller stopped.", flush=True)
    return 0

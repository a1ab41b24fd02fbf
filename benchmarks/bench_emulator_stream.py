"""How well the emulated UR controller keeps its RTDE rate (issue 19's "a stream that keeps
125/500 Hz timing on a loaded 2-core machine"): the emulator in its own process with the simulated
UR5 moving back and forth, the two clients a session has (ur_rtde's receive and control
interfaces, through the UR driver), for ``--seconds``. Printed: the packages the emulator sent per second against the
rate asked (2 x 500 Hz on a 5.x controller, 2 x 125 Hz on a 3.x), the receive side's gaps between
distinct packages and how far its freshest package lags the host clock (the staleness a session's
driver sees), and the machine's load average. A report, not a test: exits 0.

    .venv/bin/python benchmarks/bench_emulator_stream.py               # 5.11 (500 Hz), 15 s
    .venv/bin/python benchmarks/bench_emulator_stream.py --version 3.15.8 --seconds 10
    .venv/bin/python benchmarks/bench_emulator_stream.py --busy 2 --runs 2 --bare [--priority]   # the issue's load
    .venv/bin/python benchmarks/bench_emulator_stream.py --package-cost   # one package's Python cost
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def measure(version: str, seconds: float, tree: str | None = None, priority: bool = False) -> dict:
    """One run; ``tree``: a folder holding an earlier ``hybrid_handeye`` whose emulator runs instead."""
    import threading

    from hybrid_handeye.drivers.ur import URRobot

    from tests.fakes.rtde import emulated_controller

    env = os.environ.get("PYTHONPATH")
    if tree:  # the emulator's child process imports the earlier tree (it comes first on its path)
        os.environ["PYTHONPATH"] = tree + (os.pathsep + env if env else "")
    try:
        sp_context = emulated_controller(controller_version=version, priority=priority)
        sp = sp_context.__enter__()
    finally:
        if env is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = env
    with contextlib.ExitStack() as stack:
        stack.push(sp_context)
        # the session's driver: ur_rtde's receive interface here, its control interface in a child process
        robot = URRobot({"driver": "ur", "host": sp.host, "stall_timeout_s": 30.0})
        robot.connect()
        done = threading.Event()

        def back_and_forth():  # the arm moving, as in a session: what costs the emulator most
            T0 = robot.state().T_base_tcp
            leg = 0
            while not done.is_set():
                leg += 1
                T = T0.copy()
                T[0, 3] += 0.05 * (leg % 2)
                robot.move_to(T, 0.1, 0.5)

        mover = threading.Thread(target=back_and_forth, daemon=True)
        try:
            sent0, t0 = _sent(sp), time.monotonic()
            mover.start()
            stamps, seen, last = [], [], None
            while time.monotonic() < t0 + seconds:
                st = robot.state()
                if st.controller_time_s != last:
                    stamps.append(st.controller_time_s)
                    seen.append(time.monotonic())
                    last = st.controller_time_s
                time.sleep(0.004)  # a session reads the state about this often
            sent = (_sent(sp) - sent0) / (time.monotonic() - t0)
        finally:
            done.set()
            mover.join(30)
            robot.close()
    stamps, seen = np.array(stamps), np.array(seen)
    lag = (seen - seen[0]) - (stamps - stamps[0])
    lag -= lag.min()
    gaps = np.diff(stamps)
    return {"sent": sent, "asked": 2 * (125.0 if int(version.split(".")[0]) <= 3 else 500.0),
            "gap_p99_ms": 1e3 * np.percentile(gaps, 99), "gap_max_ms": 1e3 * gaps.max(),
            "lag_p99_ms": 1e3 * np.percentile(lag, 99), "lag_max_ms": 1e3 * lag.max()}


# ur_rtde 1.6.5's default receive recipe as it asks a 5.x controller (the names the emulator received)
UR_RTDE_RECIPE = (
    "timestamp target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_current "
    "joint_control_output actual_TCP_pose actual_TCP_speed actual_TCP_force target_TCP_pose target_TCP_speed "
    "actual_digital_input_bits joint_temperatures actual_execution_time robot_mode joint_mode safety_mode "
    "actual_tool_accelerometer speed_scaling target_speed_fraction actual_momentum actual_main_voltage "
    "actual_robot_voltage actual_robot_current actual_joint_voltage actual_digital_output_bits runtime_state "
    "standard_analog_input0 standard_analog_input1 standard_analog_output0 standard_analog_output1 "
    "robot_status_bits safety_status_bits ft_raw_wrench payload payload_cog payload_inertia "
    "output_int_register_2 " + " ".join(f"output_int_register_{i}" for i in range(12, 20)) + " "
    + " ".join(f"output_double_register_{i}" for i in range(12, 20))).split()


def package_cost(n: int = 10000, repeats: int = 5) -> dict[str, float]:
    """The emulator's Python cost of one data package (us, best of ``repeats`` x ``n``) with
    ur_rtde's default receive recipe and the simulated arm moving (``--sim``), sent into a socket
    a child process drains: field by field as before (the values built and every field packed for
    each package) against today's (:meth:`RTDEServer.cycle_package`: the first client of a cycle,
    and the second, which finds the cycle's package made)."""
    import socket

    from hybrid_handeye.drivers.sim.controller import protocol as wire
    from hybrid_handeye.drivers.sim.controller.server import RTDEServer
    from hybrid_handeye.drivers.sim.controller.sources import robot_state_source
    from hybrid_handeye.drivers.sim.robot import SimRobot

    robot = SimRobot({"driver": "sim", "sim": {"realtime": True}})
    robot.connect()
    server = RTDEServer(state_source=robot_state_source(robot), dashboard_port=None)
    types = [wire.OUTPUT_TYPES[name] for name in UR_RTDE_RECIPE]
    recipe = wire.OutputRecipe(UR_RTDE_RECIPE, types)
    T = robot.state().T_base_tcp.copy()
    T[0, 3] += 0.2
    robot.move_to(T, 0.01, 0.5, asynchronous=True)  # moving for the whole measurement
    ours, theirs = socket.socketpair()
    drain = subprocess.Popen(["cat"], stdin=theirs, stdout=subprocess.DEVNULL)
    theirs.close()

    def field_by_field():
        values = server.current_values()
        ours.sendall(wire.pack_fields(types, [values.get(name) for name in UR_RTDE_RECIPE]))

    def first_client():
        server._cycle = (-1, {}, 0.0, {})  # a new cycle for every package
        ours.sendall(server.cycle_package(recipe)[0])

    def second_client():
        ours.sendall(server.cycle_package(recipe)[0])

    ways = {"field by field": field_by_field, "first client of a cycle": first_client,
            "second client of the cycle": second_client}
    best = dict.fromkeys(ways, float("inf"))
    try:
        for _ in range(repeats):  # interleaved: the machine's load falls on each alike
            for name, way in ways.items():
                t0 = time.perf_counter()
                for _ in range(n):
                    way()
                best[name] = min(best[name], 1e6 * (time.perf_counter() - t0) / n)
    finally:
        ours.close()
        drain.wait(10)
    return best


def bare_rate(seconds: float, priority: bool, clients: int = 2, frequency: float = 500.0) -> float:
    """What the machine lets any stream reach: a process of its own doing nothing but sending a
    precomputed package to each of ``clients`` loopback TCP connections (a child process drains
    each), a thread per connection as the emulator has, on the same cycle grid, late slots skipped
    as the emulator does, at the same priority. Returns the packages sent per second; the
    emulator's rate over this is what its own code costs."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=_send_on_the_grid, args=(theirs, seconds, priority, clients, frequency))
    proc.start()
    try:
        return float(ours.recv())
    finally:
        proc.join(30)


def _send_on_the_grid(pipe, seconds: float, priority: bool, clients: int, frequency: float) -> None:
    import socket
    import threading

    from hybrid_handeye.drivers.sim.controller.process import controller_priority
    from hybrid_handeye.drivers.sim.controller.rtde_session import _next_slot

    if priority:
        controller_priority()  # this thread and those it starts
    listener = socket.create_server(("127.0.0.1", 0))  # TCP on loopback, as the emulator's clients
    pairs = []
    for _ in range(clients):
        client = socket.create_connection(listener.getsockname())
        conn, _ = listener.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        pairs.append((conn, client))
    listener.close()
    drains = [subprocess.Popen(["cat"], stdin=b, stdout=subprocess.DEVNULL) for _, b in pairs]
    package, period, sent = bytes(700), 1.0 / frequency, [0] * clients
    t0 = time.monotonic()

    def stream(i: int) -> None:
        slot = t0
        while slot < t0 + seconds:
            time.sleep(max(0.0, slot - time.monotonic()))
            pairs[i][0].sendall(package)
            sent[i] += 1
            slot = _next_slot(slot, period, time.monotonic())

    threads = [threading.Thread(target=stream, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    pipe.send(sum(sent) / (time.monotonic() - t0))
    for a, b in pairs:
        a.close()
        b.close()
    for d in drains:
        d.wait(10)


def _sent(sp) -> int:
    return int(sp.command("stats").split()[0].split("=", 1)[1])


def _peer_tree(rev: str, into: str) -> str:
    """The emulator of git revision ``rev`` (this checkout's history), unpacked under ``into``."""
    root = Path(__file__).resolve().parents[1]
    archive = subprocess.run(["git", "-C", str(root), "archive", rev, "--prefix=hybrid_handeye/"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", into], input=archive, check=True)
    return into


def _row(name: str, r: dict) -> str:
    return (f"  {name:<10} {r['sent']:7.0f} /s of {r['asked']:.0f} ({r['sent'] / r['asked']:.2f})   gap p99 "
            f"{r['gap_p99_ms']:6.1f} max {r['gap_max_ms']:6.1f} ms   lag p99 {r['lag_p99_ms']:6.1f} max "
            f"{r['lag_max_ms']:6.1f} ms   load {r['load']:.1f}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--version", default="5.11.1.108318")
    p.add_argument("--seconds", type=float, default=15.0)
    p.add_argument("--peer", metavar="REV", help="alternate runs with the emulator of this git revision")
    p.add_argument("--runs", type=int, default=1, help="runs of each (alternating with --peer)")
    p.add_argument("--priority", action="store_true",
                   help="the emulator at a controller's priority, as sim-robot runs it (nice -10 if allowed); "
                        "a --peer too if it knows the option")
    p.add_argument("--bare", action="store_true",
                   help="after each run, a bare sender in its own process on the same grid and priority: "
                        "what this machine lets any stream reach")
    p.add_argument("--busy", type=int, default=0,
                   help="CPU-bound busy processes (issue 19's load: one per core) during the runs, killed by PID")
    p.add_argument("--package-cost", action="store_true",
                   help="only the Python cost of one data package, at this machine's load (no stream run)")
    args = p.parse_args()
    if args.package_cost:
        load = os.getloadavg()[0]
        cost = package_cost()
        print(f"one data package, ur_rtde's default recipe ({len(UR_RTDE_RECIPE)} fields), load {load:.1f}:")
        for name, us in cost.items():
            print(f"  {name:<28} {us:7.1f} us  ({us / cost['field by field']:.2f}x)")
        return 0
    from benchmarks.bench_emulated_session import busy_processes

    busy = busy_processes(args.busy)
    try:
        return _runs(args)
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()


def _runs(args) -> int:
    print(f"emulated controller {args.version}, {args.seconds:g} s a run, {os.cpu_count()} cores, "
          f"{args.busy} busy processes{', sim-robot priority' if args.priority else ''}")
    print("  (the driver's stale_timeout_s is 500 ms and ur_rtde drops a link after a 2.5 s gap; "
          "a longer stall is waited out)")
    results: dict[str, list[dict]] = {"now": [], "peer": []}
    with tempfile.TemporaryDirectory() as tmp:
        tree = _peer_tree(args.peer, tmp) if args.peer else None
        # a peer that can ask for the priority (since 2026-12-25) runs at it too; an older one cannot
        peer_priority = bool(tree) and "controller_priority" in (
            Path(tree) / "hybrid_handeye/drivers/sim/controller/process.py").read_text()
        for _ in range(args.runs):
            for name, where in (("peer", tree), ("now", None)) if tree else (("now", None),):
                load = os.getloadavg()[0]
                label = name if name == "now" else args.peer[:8]
                try:
                    r = measure(args.version, args.seconds, where, args.priority and (name == "now" or peer_priority))
                except Exception as exc:  # noqa: BLE001 - a run the loaded machine broke is a result too
                    print(f"  {label:<10} failed at load {load:.1f}: {str(exc)[:150]}", flush=True)
                    continue
                r["load"] = load
                results[name].append(r)
                print(_row(label, r), flush=True)
                if args.bare and name == "now":
                    bare = bare_rate(args.seconds, args.priority, frequency=r["asked"] / 2)
                    print(f"  {'bare':<10} {bare:7.0f} /s of {r['asked']:.0f} ({bare / r['asked']:.2f})   a bare "
                          f"sender in its own process; the emulator reached {r['sent'] / bare:.2f}x of it   "
                          f"load {os.getloadavg()[0]:.1f}", flush=True)
    if tree and results["now"] and results["peer"]:
        med = {k: {m: float(np.median([r[m] for r in v])) for m in v[0]} for k, v in results.items()}
        print(f"  medians now / {args.peer[:8]}: packages {med['now']['sent'] / med['peer']['sent']:.2f}x, "
              f"gap max {med['now']['gap_max_ms'] / med['peer']['gap_max_ms']:.2f}x, "
              f"lag max {med['now']['lag_max_ms'] / med['peer']['lag_max_ms']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())

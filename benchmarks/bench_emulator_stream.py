"""How well the emulated UR controller keeps its RTDE rate (issue 19's "a stream that keeps
125/500 Hz timing on a loaded 2-core machine"): the emulator in its own process with the simulated
UR5 moving back and forth, the two clients a session has (ur_rtde's receive and control
interfaces, through the UR driver), for ``--seconds``. Printed: the packages the emulator sent per second against the
rate asked (2 x 500 Hz on a 5.x controller, 2 x 125 Hz on a 3.x), the receive side's gaps between
distinct packages and how far its freshest package lags the host clock (the staleness a session's
driver sees), and the machine's load average. A report, not a test: exits 0.

    .venv/bin/python benchmarks/bench_emulator_stream.py               # 5.11 (500 Hz), 15 s
    .venv/bin/python benchmarks/bench_emulator_stream.py --version 3.15.8 --seconds 10
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def measure(version: str, seconds: float) -> dict:
    import threading

    from hybrid_handeye.drivers.ur import URRobot

    from tests.fakes.rtde import emulated_controller

    with emulated_controller(controller_version=version) as sp:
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


def _sent(sp) -> int:
    return int(sp.command("stats").split()[0].split("=", 1)[1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--version", default="5.11.1.108318")
    p.add_argument("--seconds", type=float, default=15.0)
    args = p.parse_args()
    load = os.getloadavg()[0]
    r = measure(args.version, args.seconds)
    print(f"emulated controller {args.version}, {args.seconds:g} s, load average {load:.1f} on {os.cpu_count()} cores")
    print(f"  packages sent        {r['sent']:7.0f} /s of {r['asked']:.0f} asked  ({r['sent'] / r['asked']:.2f})")
    print(f"  receive: gap p99     {r['gap_p99_ms']:7.1f} ms   max {r['gap_max_ms']:.1f} ms")
    print(f"  receive: lag p99     {r['lag_p99_ms']:7.1f} ms   max {r['lag_max_ms']:.1f} ms"
          "  (the driver's stale_timeout_s is 500 ms; a longer stall is waited out)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

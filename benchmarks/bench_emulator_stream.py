"""How well the emulated UR controller keeps its RTDE rate (issue 19's "a stream that keeps
125/500 Hz timing on a loaded 2-core machine"): the emulator in its own process with the simulated
UR5 moving back and forth, the two clients a session has (ur_rtde's receive and control
interfaces), for ``--seconds``. Printed: the packages the emulator sent per second against the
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
    import rtde_control
    import rtde_receive

    from tests.fakes.rtde import emulated_controller

    with emulated_controller(controller_version=version) as sp:
        control = rtde_control.RTDEControlInterface(sp.host)
        receive = rtde_receive.RTDEReceiveInterface(sp.host)
        try:
            pose = list(receive.getActualTCPPose())
            sent0, t0 = _sent(sp), time.monotonic()
            stamps, seen, last, leg, sent_at = [], [], None, 0, 0.0  # leg: moves sent
            while time.monotonic() < t0 + seconds:
                still = max(abs(v) for v in receive.getActualQd()) < 1e-3
                if still and time.monotonic() > sent_at + 0.3:  # back and forth along x, as a session moves
                    leg += 1
                    target = list(pose)
                    target[0] += 0.05 * (leg % 2)
                    control.moveL(target, 0.1, 0.5, True)
                    sent_at = time.monotonic()
                ts = receive.getTimestamp()
                if ts != last:
                    stamps.append(ts)
                    seen.append(time.monotonic())
                    last = ts
                time.sleep(0.001)
            sent = (_sent(sp) - sent0) / (time.monotonic() - t0)
        finally:
            control.stopScript()
            control.disconnect()
            receive.disconnect()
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

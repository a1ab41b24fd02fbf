"""Refused moves with and without the path check (issue 19): the guided session on the simulated
rigs, each run twice in the same process: once as before (moves checked at their end poses only:
the session's path checker switched off) and once as now (every move's path checked before the
plan is accepted, :mod:`acquire.path_check`).

    .venv/bin/python benchmarks/bench_path_check.py [--rig examples/sim_rig.yaml] [--groups 5]

Per run: the moves sent, those the checker refuses (for the run without it: checked as they are
sent, not stopped), the moves the simulated controller refused (a path near a singularity, a joint
too fast: skip events), the moves the planner replaced, and the peak joint speed and smallest
singularity distances over the moves sent. The same rig, seeds and virtual clock in both runs.
A report, not a test: it always exits 0.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from hybrid_handeye.acquire import session as session_mod
from hybrid_handeye.acquire.limiter import MotionLimiter
from hybrid_handeye.recordings.rig import load_rig, parse_rig


def run(raw: dict, checked: bool, out: Path) -> dict:
    stats = {"sent": 0, "refused_by_checker": 0, "peak_qd": 0.0, "wrist": 1.0, "elbow": 1.0, "shoulder": np.inf,
             "reasons": []}
    session = session_mod.Session(parse_rig(raw), out, progress=lambda line: None, move=True)
    original_checker = session_mod.Session._path_checker
    observer = {}

    def path_checker(self, robot):
        checker = original_checker(self, robot)
        observer["checker"] = checker
        if not checked:
            self.limiter.paths = None
            return None
        return checker

    original_move = MotionLimiter.move_to

    def move_to(self, T, speed=None, acceleration=None):
        checker = observer.get("checker")
        if checker is not None:
            st = self.robot.state()
            board = getattr(self.paths, "obstacles", None)
            v = (checker.with_obstacles(board) if board else checker).check(st.joints, T, st.T_base_tcp)
            stats["sent"] += 1
            if not v.ok:
                stats["refused_by_checker"] += 1
                stats["reasons"].append(v.reason)
            else:
                stats["peak_qd"] = max(stats["peak_qd"], v.peak_joint_speed_rad_s)
                stats["wrist"] = min(stats["wrist"], v.min_wrist_sin)
                stats["elbow"] = min(stats["elbow"], v.min_elbow_sin)
                stats["shoulder"] = min(stats["shoulder"], v.min_shoulder_m)
        return original_move(self, T, speed, acceleration)

    session_mod.Session._path_checker = path_checker
    MotionLimiter.move_to = move_to
    t0 = time.perf_counter()
    try:
        summary = session.run()
    finally:
        session_mod.Session._path_checker = original_checker
        MotionLimiter.move_to = original_move
    stats["seconds"] = time.perf_counter() - t0
    stats["skipped"] = summary.events.get("skip", 0)
    stats["replaced"] = len(summary.path_rejected)
    stats["samples"] = summary.samples
    stats["groups"] = summary.groups_completed
    return stats


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="examples/sim_rig.yaml")
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--far-side", action="store_true", help="the fixed camera across the cell, looking back")
    args = ap.parse_args()
    raw = dict(load_rig(args.rig).raw)
    raw["robot"] = dict(raw["robot"])
    raw["robot"]["sim"] = {**(raw["robot"].get("sim") or {}), "clock": "virtual", "time_scale": 1000}
    raw["plan"] = {**(raw.get("plan") or {}), "groups": args.groups}
    if args.far_side:
        from hybrid_handeye.drivers.sim.example import _look_at

        raw["cameras"] = {k: dict(v) for k, v in raw["cameras"].items()}
        raw["cameras"]["fixed"]["true_pose"] = _look_at([-1.4, 0.3, 0.8], [-0.45, 0.0, 0.1])
    raw["capture"] = {**(raw.get("capture") or {}), "settle_s": 0.0}
    print(f"{args.rig}{' (fixed camera across the cell)' if args.far_side else ''}, {args.groups} groups")
    print(f"{'run':<22} {'sent':>5} {'refused by check':>17} {'refused by robot':>17} {'replaced':>9} "
          f"{'peak rad/s':>10} {'min|s5|':>8} {'min|s3|':>8} {'shoulder m':>10} {'s':>6}")
    with tempfile.TemporaryDirectory() as d:
        for checked in (False, True):
            s = run(raw, checked, Path(d) / f"run{int(checked)}.mcap")
            name = "path check (now)" if checked else "end poses only (before)"
            print(f"{name:<22} {s['sent']:>5} {s['refused_by_checker']:>17} {s['skipped']:>17} {s['replaced']:>9} "
                  f"{s['peak_qd']:>10.2f} {s['wrist']:>8.3f} {s['elbow']:>8.3f} {s['shoulder']:>10.3f} "
                  f"{s['seconds']:>6.1f}")
            for why in sorted(set(s["reasons"]))[:5]:
                print(f"    refused: {why}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

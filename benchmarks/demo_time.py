"""Wall time of what people wait for: ``handeye demo`` end to end, and a second ``handeye
calibrate`` of the same input against the first (issue 22's targets: the demo <= 15 s idle and
<= 30 s with one other CPU-bound process per core; the second calibrate <= 10 % of the first).

    .venv/bin/python benchmarks/demo_time.py                       # both, idle and loaded, 3 runs each
    .venv/bin/python benchmarks/demo_time.py --only demo --runs 5 --conditions idle
    .venv/bin/python benchmarks/demo_time.py --only resolve --input DIR_OR_MCAP

Each run is the command line itself in a fresh process (``python -m hybrid_handeye.acquire.cli``:
start-up and imports included, what a user waits for), in a new temporary folder. The demo runs
at its defaults (5 board poses x 10 moves, seed 0); its stage times are the demo's own ``time:``
line, and the calibration it writes is checked to be the same in every run. The re-solve takes
a fresh copy of the input (default: the shipped real UR5 set) and a fresh user cache directory
per run, calibrates it once (detection and solve from scratch) and again (both caches warm), and
checks that both write the same calibration. Conditions: ``idle`` (nothing added; the machine's
load average is printed, as it may be shared, and the CPU seconds the command's processes used,
what the wall time tends to on an idle machine) and ``loaded`` (one ``while True: pass`` process
per core beside it, ended after the condition). Medians over the runs. Always exits 0 (a
report, not a test).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INPUT = ROOT / "recordings" / "samples" / "ur5_wrist_chessboard"
DEMO_BUDGET_S = {"idle": 15.0, "loaded": 30.0}
RESOLVE_TARGET = 0.10
CLI = [sys.executable, "-m", "hybrid_handeye.acquire.cli"]


def _run(args: list[str], env: dict) -> tuple[float, float, str]:
    """``(wall s, CPU s of the command and its processes (user + system), stdout)``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(CLI + args, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} exited {p.returncode}:\n{p.stderr[-2000:]}")
    return dt, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), p.stdout


def _calibration_digest(out: Path) -> str:
    """The calibration's numbers: calibration.yaml without the lines that name the run (input path, seconds)."""
    lines = [ln for ln in (out / "calibration.yaml").read_text().splitlines()
             if not re.match(r"\s*(input|seconds):", ln)]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()[:16]


def demo_runs(runs: int, env: dict) -> dict:
    walls, cpus, stages, digests, table = [], [], [], set(), []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "demo"
            wall, cpu, text = _run(["demo", "--out", str(out)], env)
            digests.add(_calibration_digest(out))
        walls.append(wall)
        cpus.append(cpu)
        m = re.search(r"time: ([\d.]+) s \(acquisition ([\d.]+) s, solve and report ([\d.]+) s\)", text)
        stages.append(tuple(float(v) for v in m.groups()) if m else (float("nan"),) * 3)
        table = [ln for ln in text.splitlines() if re.match(r"\s+(wrist|fixed)\s+(wrist|fixed)\s", ln)]
    return {"wall": walls, "cpu": cpus, "stages": stages, "digests": digests, "errors": table}


def resolve_runs(runs: int, env: dict, source: Path) -> dict:
    first, second, cpu, same = [], [], [], []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            data = d / source.name
            if source.is_dir():
                shutil.copytree(source, data, ignore=shutil.ignore_patterns(".handeye-cache"))
            else:
                shutil.copy2(source, data)
            run_env = {**env, "XDG_CACHE_HOME": str(d / "user-cache")}
            t1, c1, _ = _run(["calibrate", str(data), "--out", str(d / "first")], run_env)
            t2, c2, _ = _run(["calibrate", str(data), "--out", str(d / "second")], run_env)
            first.append(t1)
            second.append(t2)
            cpu.append((c1, c2))
            same.append(_calibration_digest(d / "first") == _calibration_digest(d / "second"))
    return {"first": first, "second": second, "cpu": cpu, "same": same}


def _busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait()


def _med(xs) -> float:
    return statistics.median(xs)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="runs per measurement (default 3; medians)")
    p.add_argument("--only", choices=("demo", "resolve"), default=None, help="one of the two measurements")
    p.add_argument("--conditions", nargs="+", choices=("idle", "loaded"), default=["idle", "loaded"])
    p.add_argument("--input", type=Path, default=DEFAULT_INPUT,
                   help="the re-solve's input: a capture folder or .mcap (default: the shipped UR5 set)")
    a = p.parse_args()
    env = {k: v for k, v in os.environ.items() if k != "XDG_CACHE_HOME"}
    cores = os.cpu_count() or 1
    rows = []
    for cond in a.conditions:
        procs = _busy(cores) if cond == "loaded" else []
        try:
            time.sleep(1.0 if procs else 0.0)
            load0 = os.getloadavg()[0]
            demo = demo_runs(a.runs, env) if a.only in (None, "demo") else None
            resolve = resolve_runs(a.runs, env, a.input) if a.only in (None, "resolve") else None
            load1 = os.getloadavg()[0]
        finally:
            _stop(procs)
        rows.append((cond, load0, load1, demo, resolve))
    print(f"{cores} cores; loaded = one 'while True: pass' process per core beside each run; "
          f"medians of {a.runs} runs; load average (1 min) at the start and the end of each condition")
    if a.only in (None, "demo"):
        print("\nhandeye demo (5 x 10, seed 0), wall seconds of the command")
        print(f"{'condition':<10} {'load':>11} {'median s':>9} {'runs s':>22} {'cpu s':>6} {'acq s':>6} {'solve s':>8} "
              f"{'budget s':>9} {'/ budget':>9} verdict  same numbers")
        for cond, l0, l1, demo, _ in rows:
            w, st, budget = demo["wall"], demo["stages"], DEMO_BUDGET_S[cond]
            verdict = "PASS" if _med(w) <= budget else "FAIL"
            print(f"{cond:<10} {l0:>5.1f}-{l1:<5.1f} {_med(w):>9.1f} {' '.join(f'{x:.1f}' for x in w):>22} "
                  f"{_med(demo['cpu']):>6.1f} {_med([s[1] for s in st]):>6.1f} {_med([s[2] for s in st]):>8.1f} "
                  f"{budget:>9.0f} "
                  f"{_med(w) / budget:>9.2f} {verdict:<8} {'yes' if len(demo['digests']) == 1 else 'NO'}")
        print("calibration digest(s):", ", ".join(sorted(set().union(*(r[3]["digests"] for r in rows)))))
        for line in rows[-1][3]["errors"]:
            print(line)
    if a.only in (None, "resolve"):
        print(f"\nhandeye calibrate {a.input.name}: first (no caches) and second run, wall seconds")
        print(f"{'condition':<10} {'load':>11} {'first s':>8} {'second s':>9} {'runs first / second s':>36} "
              f"{'cpu first / second s':>21} {'second / first':>15} verdict  same result")
        for cond, l0, l1, _, res in rows:
            f, s = res["first"], res["second"]
            ratio = _med(s) / _med(f)
            runs = " ".join(f"{x:.1f}/{y:.1f}" for x, y in zip(f, s))
            cpu = f"{_med([c[0] for c in res['cpu']]):.1f} / {_med([c[1] for c in res['cpu']]):.2f}"
            print(f"{cond:<10} {l0:>5.1f}-{l1:<5.1f} {_med(f):>8.1f} {_med(s):>9.2f} {runs:>36} {cpu:>21} "
                  f"{ratio:>14.1%} {'PASS' if ratio <= RESOLVE_TARGET else 'FAIL':<8} "
                  f"{'yes' if all(res['same']) else 'NO'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

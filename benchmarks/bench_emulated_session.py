"""Issue 19's target: an emulated ``handeye acquire --move`` session of 5 x 10 moves through the
real ur_rtde clients, on the example emulated rig or the "far side" layout, optionally under the
issue's load (one CPU-bound busy process per core, started here and killed by their PIDs).

    .venv/bin/python benchmarks/bench_emulated_session.py [--layout example|far-side] [--ordinary]
        [--busy 2] [--groups 5] [--enter-after 6] [--keep DIR]

The emulated controller runs in its own process (``tests.fakes.rtde.emulated_controller``: a free
loopback address, the controller's own delays: power on, brakes, the 5 s unlock delay) with the
scheduling priority ``handeye sim-robot`` asks for (nice -10), or the ordinary one with
``--ordinary``. The session runs here, as ``handeye acquire --move`` would, its operator pressing
Enter ``--enter-after`` seconds after each prompt. Far side: the fixed camera 1080p (f 1000 px) at
[-1.1, 0.3, 0.8] m looking at [-0.3, 0, 0.1], a 10 x 7 ChArUco of 25 mm squares
(``tests/support/layouts.py``).

Prints: wall time, load, samples (and groups), moves the controller refused, moves sent twice in a
row (the same target again), faults (none is injected: every one is false), pose skips, the path
check's replacements, then the recording's solve (``calibrate_path``, default options): per
camera the error against the simulation's truth and the reported 1-sigma (sqrt of the covariance
trace) for translation and rotation. A report, not a test: it exits 0 unless the session failed.
"""

from __future__ import annotations

import argparse
import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the repository root: tests.fakes

from hybrid_handeye import transforms as tf  # noqa: E402
from hybrid_handeye.recordings.rig import parse_rig  # noqa: E402

from tests.support.layouts import emulated_rig  # noqa: E402


class Terminal:
    """The operator at the terminal: Enter ``after_s`` seconds after each read (a prompt)."""

    def __init__(self, after_s: float):
        self.after_s = after_s
        self.prompts = 0
        self.stop: queue.Queue[str] = queue.Queue()

    def isatty(self) -> bool:
        return True

    def readline(self) -> str:
        self.prompts += 1
        try:
            return self.stop.get(timeout=self.after_s)
        except queue.Empty:
            return "\n"


# CPU-bound in Python like ``while True: pass``, and it ends once the benchmark that started it
# is gone (a benchmark killed before its own clean-up must not leave the load running)
BUSY_LOOP = "import os\np = os.getppid()\nwhile os.getppid() == p:\n    for _ in range(200000):\n        pass\n"


def busy_processes(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(n)]


def targets(sp) -> list[tuple[bool, np.ndarray]]:
    reply = sp.command("targets", timeout_s=120.0)
    out = []
    for item in filter(None, reply.split(";")):
        v = [float(x) for x in item.split()]
        out.append((bool(v[0]), tf.T_from_pose6(v[1:7])))
    return out


def solve(out: Path, truth: dict, where: Path) -> list[str]:
    from hybrid_handeye.calibrate import pipeline
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    result = pipeline.calibrate_path(out, where / "cal", options=SolveOptions())
    lines = []
    for name, cam in result.cameras.items():
        rot, trans = tf.pose_error(np.asarray(cam.T_mount, float), truth[name])
        et, er = trans * 1e3, np.degrees(rot)
        st, sr = cam.sigma_translation_mm, cam.sigma_rotation_deg
        lines.append(f"{name}: error / 1-sigma {et:.2f} / {st:.2f} mm ({et / st:.2f}x), "
                     f"{er:.3f} / {sr:.3f} deg ({er / sr:.2f}x)")
    return lines


def run(args, where: Path) -> int:
    from hybrid_handeye.acquire.session import Session

    from tests.fakes.rtde import emulated_controller

    raw = emulated_rig(args.layout, args.groups)
    rig_file = where / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(raw))
    lines: list[str] = []
    t_start = time.monotonic()

    def progress(line: str) -> None:
        lines.append(line)
        if args.verbose:
            print(f"[{time.monotonic() - t_start:7.1f}] {line}", flush=True)

    terminal = Terminal(args.enter_after)
    load0 = os.getloadavg()[0]
    with emulated_controller(rig=str(rig_file), perfect_robot=False, delay_scale=1.0,
                             priority=not args.ordinary, timeout_s=120.0) as sp:
        raw["robot"] = {**raw["robot"], "host": sp.host}
        out = where / "session.mcap"
        session = Session(parse_rig(raw), out, progress=progress, move=True)
        real_stdin, sys.stdin = sys.stdin, terminal
        t0 = time.monotonic()
        failed = None
        try:
            session.run()
        except BaseException as exc:  # noqa: BLE001 - reported with what the session said
            failed = exc
        finally:
            sys.stdin = real_stdin
        seconds = time.monotonic() - t0
        sent = targets(sp)
    load1 = os.getloadavg()[0]
    s = session.summary
    refused = sum(not ok for ok, _ in sent)
    twice = sum(np.allclose(a[1], b[1], atol=1e-9) for a, b in zip(sent, sent[1:]))
    groups = {}
    for sample in session.samples:
        groups[int(sample.group)] = groups.get(int(sample.group), 0) + 1
    print(f"layout {args.layout}, controller {'ordinary priority' if args.ordinary else 'nice -10 (sim-robot)'}, "
          f"{args.busy} busy processes, load {load0:.1f} -> {load1:.1f}")
    print(f"time {seconds / 60:.0f}:{seconds % 60:02.0f}  samples {s.samples} (per group {groups})  "
          f"moves sent {len(sent)}  refused by the controller {refused}  sent twice in a row {twice}")
    print(f"faults {s.events.get('fault', 0)} (none injected: all false)  resumes {s.events.get('resume', 0)}  "
          f"skips {s.events.get('skip', 0)}  prompts {terminal.prompts}  path check replaced/dropped "
          f"{len(s.path_rejected)}")
    for line in lines:
        if any(w in line for w in ("fault", "pausing", "repeated", "path check refused", "skip", "plan:")):
            print(f"    {line}")
    if failed is not None:
        print(f"session failed: {failed!r}")
        return 1
    truth = {n: np.asarray(T, float) for n, T in s.truth.items()}
    for line in solve(out, truth, where):
        print(line)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layout", choices=("example", "far-side"), default="example")
    ap.add_argument("--ordinary", action="store_true", help="the controller at the ordinary priority")
    ap.add_argument("--busy", type=int, default=0, help="CPU-bound busy processes during the session")
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--enter-after", type=float, default=6.0, help="seconds before the operator presses Enter")
    ap.add_argument("--keep", type=Path, help="keep the rig, recording and solve in this folder")
    ap.add_argument("--verbose", action="store_true", help="print the session's lines as they come")
    args = ap.parse_args()
    busy = busy_processes(args.busy)
    try:
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            return run(args, args.keep)
        with tempfile.TemporaryDirectory() as d:
            return run(args, Path(d))
    finally:
        for p in busy:
            p.kill()
            p.wait()


if __name__ == "__main__":
    sys.exit(main())

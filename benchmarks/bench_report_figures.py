"""The report's figures: today's (the charts as SVG text the browser draws, calibrate.report_figures
with calibrate.report_svg; the worst views as JPEG) against the earlier matplotlib figures (the
peer: calibrate/report_figures.py of commit a461e75, read with git), run alternately in one
process on the shipped simulated recording's report data; prints medians and ratios.

    .venv/bin/python benchmarks/bench_report_figures.py [--runs 5]

Target (issue 22): the figures in a fraction of the earlier time, the same content drawn (the
rig's 3D view is now two 2D views, from above and from the side). The peer's matplotlib import
is measured apart (paid once per report).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PEER_COMMIT = "a461e75"


def _peer():
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{PEER_COMMIT}:calibrate/report_figures.py"],
                         capture_output=True, text=True, check=True).stdout
    mod = types.ModuleType("peer_report_figures")
    exec(compile(src, "peer_report_figures.py", "exec"), mod.__dict__)
    return mod


def _draw(figs, data, rig: str) -> list:
    from hybrid_handeye.calibrate.report_data import worst_views

    c = data.convergence
    out = [figs.residuals_per_view(data), figs.residual_distribution(data), figs.groups(data),
           figs.convergence(list(c.costs), c.round_iterations), getattr(figs, rig)(data)]
    return out + [figs.draw_view(v, data.image_sizes.get(v.camera)) for v in worst_views(data)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    from hybrid_handeye.calibrate import pipeline, report
    from hybrid_handeye.calibrate import report_figures as today
    from hybrid_handeye.calibrate.dataset import load_dataset
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    path = ROOT / "recordings" / "samples" / "sim_2x10.mcap"
    ds = load_dataset(path, SolveOptions().load)
    data = report.prepare(pipeline.solve_image_level(ds), ds)
    peer = _peer()
    t = time.perf_counter()
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401  (the peer's import, once)

    t_import = time.perf_counter() - t
    runs = {"today (SVG charts)": (today, "rig"), f"peer (matplotlib, {PEER_COMMIT})": (peer, "rig_3d")}
    times = {k: [] for k in runs}
    charts = {k: [] for k in runs}
    for _ in range(args.runs):
        for name, (figs, rig) in runs.items():
            t = time.perf_counter()
            drawn = _draw(figs, data, rig)
            times[name].append(time.perf_counter() - t)
            t = time.perf_counter()
            _draw_charts = [figs.residuals_per_view(data), figs.residual_distribution(data), figs.groups(data),
                            figs.convergence(list(data.convergence.costs), data.convergence.round_iterations),
                            getattr(figs, rig)(data)]
            charts[name].append(time.perf_counter() - t)
            assert all(drawn) and all(_draw_charts), name
    med = {k: statistics.median(v) for k, v in times.items()}
    cmed = {k: statistics.median(v) for k, v in charts.items()}
    peer_name = list(runs)[1]
    print(f"report figures of {path.name} ({len(drawn)} figures: 5 charts, {len(drawn) - 5} worst views), median "
          f"of {args.runs} runs, load {os.getloadavg()[0]:.1f}; the peer's matplotlib import {t_import:.2f} s (once)")
    print("| figures | all (s) | ratio to peer | the 5 charts (s) | ratio to peer |")
    print("|---|---|---|---|---|")
    for k in runs:
        print(f"| {k} | {med[k]:.3f} | {med[k] / med[peer_name]:.3f} | {cmed[k]:.3f} | "
              f"{cmed[k] / cmed[peer_name]:.3f} |")
    whole = med[list(runs)[0]] / (med[peer_name] + t_import)
    print(f"{'PASS' if whole < 0.25 else 'FAIL'}: today's figures take {whole:.2f}x the peer's with its import")


if __name__ == "__main__":
    main()

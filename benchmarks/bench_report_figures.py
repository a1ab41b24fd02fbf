"""The report's figures: their drawing time with fixed margins (calibrate.report_figures, today)
against the same figures laid out by matplotlib's tight_layout (the earlier code, the peer), run
alternately in one process on the shipped simulated recording; prints the medians and the ratio.

    .venv/bin/python benchmarks/bench_report_figures.py [--runs 5]

Target (issue 22): the figures in a fraction of the earlier time, the same figures drawn. The
matplotlib import (paid once per report, measured apart) is in neither column.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _figures(figs, data) -> list:
    from hybrid_handeye.calibrate.report_data import worst_views

    c = data.convergence
    out = [figs.residuals_per_view(data), figs.residual_distribution(data), figs.groups(data),
           figs.convergence(list(c.costs), c.round_iterations), figs.rig_3d(data)]
    return out + [figs.draw_view(v, data.image_sizes.get(v.camera)) for v in worst_views(data)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    from hybrid_handeye.calibrate import pipeline, report
    from hybrid_handeye.calibrate import report_figures as figs
    from hybrid_handeye.calibrate.dataset import load_dataset
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    path = ROOT / "recordings" / "samples" / "sim_2x10.mcap"
    ds = load_dataset(path, SolveOptions().load)
    data = report.prepare(pipeline.solve_image_level(ds), ds)
    t = time.perf_counter()
    from matplotlib.figure import Figure  # noqa: F401  (the import, once)

    t_import = time.perf_counter() - t
    fixed = figs._margins

    def tight(fig, **_):
        fig.tight_layout()

    times = {"fixed margins": [], "tight_layout (peer)": []}
    for _ in range(args.runs):
        for name, margins in (("fixed margins", fixed), ("tight_layout (peer)", tight)):
            figs._margins = margins
            t = time.perf_counter()
            drawn = _figures(figs, data)
            times[name].append(time.perf_counter() - t)
            assert all(drawn), name
    figs._margins = fixed
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"report figures of {path.name} ({len(drawn)} figures), median of {args.runs} runs, "
          f"load {os.getloadavg()[0]:.1f}; matplotlib import {t_import:.2f} s (once)")
    print("| layout | median s | ratio to peer |")
    print("|---|---|---|")
    for k, v in med.items():
        print(f"| {k} | {v:.3f} | {v / med['tight_layout (peer)']:.2f} |")
    ratio = med["fixed margins"] / med["tight_layout (peer)"]
    print(f"{'PASS' if ratio < 0.75 else 'FAIL'}: fixed margins take {ratio:.2f}x the peer's time")


if __name__ == "__main__":
    main()

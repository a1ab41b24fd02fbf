"""``handeye study``: the seed paper's simulation (Section IV), every method against the
Cramer-Rao bound.

Per trial: Table I's true X and Y, ``G`` board poses x ``per_group`` UR5 moves
(``calibrate.simulate``), the same robot poses for every noise level, Table II's noise on B and
C. For ``n = per_group, 2 per_group, ..., G per_group`` the first ``n`` samples are solved by
every method (the paper's accumulating "number of data sets" axis; ``paper`` starts from Table
I's initial values X0, Y0) and compared with the truth by the paper's Eq. 29-30 (rotation angle
of R_cal R_true^-1, |t_cal - t_true|). The RMS over trials of each error is printed next to the
Cramer-Rao bound for the same data (``calibrate.crb``) with each method's ratio to it, written
to ``DIR/study.csv`` and plotted in the style of the paper's Fig. 2 (``DIR/study_<level>.png``:
rows rotation / translation, columns X / Y, the bound as a dashed reference line).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.methods import resolve

LEVELS = ("high", "medium", "low")
METHODS = ("ml", "paper", "two-step", "closed-form")  # calibrate.methods.POSE_METHODS; auto is ml
QUANTITIES = ("rot_X", "t_X", "rot_Y", "t_Y")
# Human units per quantity (rotation in degrees, translation in millimetres) and labels.
UNITS = {"rot_X": ("deg", 180.0 / math.pi), "t_X": ("mm", 1e3), "rot_Y": ("deg", 180.0 / math.pi),
         "t_Y": ("mm", 1e3)}
LABELS = {"rot_X": "rot X", "t_X": "t X", "rot_Y": "rot Y", "t_Y": "t Y"}
BOUND = "CRB"
CSV_COLUMNS = (["noise", "samples", "method", "trials", "failures"]
               + [f"{q}_{UNITS[q][0]}" for q in QUANTITIES] + [f"ratio_{q}" for q in QUANTITIES]
               + ["median_time_ms"])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--noise", nargs="+", default=list(LEVELS), metavar="LEVEL",
                        help="Table II noise levels to run: high medium low (default: all three)")
    parser.add_argument("--trials", type=int, default=20,
                        help="simulated data sets per noise level (default 20; the paper-scale run is 50)")
    parser.add_argument("--groups", type=int, default=6, metavar="G",
                        help="board poses per data set: errors at 1..G groups of samples (default 6)")
    parser.add_argument("--per-group", type=int, default=10, metavar="K",
                        help="arm moves per board pose (default 10, as in the paper)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), metavar="M",
                        help="solvers to compare: " + " ".join(METHODS) + " (default: all)")
    parser.add_argument("--known-noise", action="store_true",
                        help="give the solvers the true noise sigmas (default: they estimate them)")
    parser.add_argument("--out", default="handeye-study", metavar="DIR",
                        help="where study.csv and the study_<level>.png plots go (default ./handeye-study)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


@dataclass
class _Acc:
    """Squared errors of one (noise, samples, method) cell over trials."""

    sq: dict = field(default_factory=lambda: {q: [] for q in QUANTITIES})
    times: list = field(default_factory=list)
    failures: int = 0
    trials: int = 0


def _check_args(args) -> None:
    bad = [n for n in args.noise if n not in LEVELS]
    if bad:
        raise CalibrationInputError(f"--noise {' '.join(bad)}: unknown noise level; use any of "
                                    f"{' '.join(LEVELS)} (the paper's Table II).")
    bad = [m for m in args.methods if resolve(m, images=False) not in METHODS]
    if bad:
        raise CalibrationInputError(f"--methods {' '.join(bad)}: unknown method; use any of {' '.join(METHODS)}.")
    if not 1 <= args.trials <= 100000:
        raise CalibrationInputError(f"--trials {args.trials}: give a number of trials from 1 up (e.g. 50).")
    if not 1 <= args.groups <= 1000:
        raise CalibrationInputError(f"--groups {args.groups}: give the number of board poses, 1 or more "
                                    "(the paper plots up to 10).")
    if not 3 <= args.per_group <= 1000:
        raise CalibrationInputError(f"--per-group {args.per_group}: each board pose needs at least 3 arm moves "
                                    "(the paper uses 10).")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CalibrationInputError(f"--out {out}: exists and is not a directory; give a directory for study.csv "
                                    "and the plots.")


def run_study(levels=LEVELS, trials: int = 20, groups: int = 6, methods=METHODS, seed: int = 0,
              per_group: int = 10, known_noise: bool = False, progress=None) -> list[dict]:
    """The study's numbers: one row per (noise level, sample count, method or ``CRB``) with the
    RMS over trials of each error (human units: deg, mm), the ratio to the bound, the number of
    failed solves (excluded from the RMS) and the median solve time."""
    import numpy as np
    from hybrid_handeye import transforms as tf
    from hybrid_handeye.calibrate import crb, simulate
    from hybrid_handeye.calibrate.posedata import PoseData
    from hybrid_handeye.calibrate.solvers import solve

    X0, Y0 = simulate.paper_initial_guess()
    counts = [per_group * k for k in range(1, groups + 1)]
    acc = {(lv, n, m): _Acc() for lv in levels for n in counts for m in (*methods, BOUND)}
    master = np.random.default_rng(seed)
    for trial in range(trials):
        trial_rng = np.random.default_rng(master.integers(2**63))
        sim = simulate.simulate_paper(groups, per_group=per_group, noise=None, rng=trial_rng)
        for lv in levels:
            deg, mm = simulate.NOISE_LEVELS[lv]
            nm = simulate.paper_noise_model(lv)
            noise_rng = np.random.default_rng(trial_rng.integers(2**63))
            B = simulate.add_paper_noise(sim.B_true, deg, mm, noise_rng)
            C = simulate.add_paper_noise(sim.C_true, deg, mm, noise_rng)
            data = PoseData(A=sim.data.A, B=B, C=C, groups=sim.data.groups)
            for n in counts:
                b = crb.cramer_rao_bound(data.A[:n], data.groups[:n], sim.X, sim.Y, sim.T_base_board, nm)
                cell = acc[(lv, n, BOUND)]
                cell.trials += 1
                for q in QUANTITIES:
                    cell.sq[q].append(getattr(b, q) ** 2)
                sub = data.first(n)
                for m in methods:
                    cell = acc[(lv, n, m)]
                    cell.trials += 1
                    t0 = time.perf_counter()
                    try:
                        sol = solve(sub, m, initial_guess=(X0, Y0) if m == "paper" else None,
                                    noise=nm if known_noise else None)
                    except (CalibrationInputError, np.linalg.LinAlgError):
                        cell.failures += 1  # counted and excluded from the RMS
                        continue
                    cell.times.append(time.perf_counter() - t0)
                    rx, tx = tf.pose_error(sol.X, sim.X)
                    ry, ty = tf.pose_error(sol.Y, sim.Y)
                    errs = {"rot_X": rx, "t_X": tx, "rot_Y": ry, "t_Y": ty}
                    if not all(np.isfinite(v) for v in errs.values()):
                        cell.failures += 1
                        continue
                    for q in QUANTITIES:
                        cell.sq[q].append(errs[q] ** 2)
        if progress is not None:
            progress(trial + 1, trials)
    rows = []
    for lv in levels:
        for n in counts:
            ref = {q: math.sqrt(float(np.mean(acc[(lv, n, BOUND)].sq[q]))) for q in QUANTITIES}
            for m in (BOUND, *methods):
                cell = acc[(lv, n, m)]
                row = {"noise": lv, "samples": n, "method": m, "trials": cell.trials, "failures": cell.failures}
                for q in QUANTITIES:
                    v = math.sqrt(float(np.mean(cell.sq[q]))) if cell.sq[q] else math.nan
                    row[f"{q}_{UNITS[q][0]}"] = v * UNITS[q][1]
                    row[f"ratio_{q}"] = v / ref[q] if ref[q] > 0 else math.nan
                row["median_time_ms"] = float(np.median(cell.times)) * 1e3 if cell.times else math.nan
                rows.append(row)
    return rows


def sampling_range(trials: int, dof: int = 3, level: float = 0.95) -> tuple[float, float]:
    """Where an efficient estimator's RMS over ``trials`` trials falls relative to the bound,
    ``level`` of the time, for a ``dof``-dimensional Gaussian error with isotropic covariance (an
    approximation: anisotropic errors spread a little more)."""
    from scipy.stats import chi2

    k = dof * int(trials)
    a = (1.0 - level) / 2.0
    return math.sqrt(chi2.ppf(a, k) / k), math.sqrt(chi2.ppf(1.0 - a, k) / k)


def format_table(rows: list[dict], trials: int | None = None) -> str:
    """The printed table: per noise level and sample count, each method's RMS errors and ratios
    to the Cramer-Rao bound."""
    from hybrid_handeye.calibrate import simulate

    width = max([len(BOUND)] + [len(r["method"]) for r in rows])
    head = (f"{'samples':>7}  {'method':<{width}}  " + "  ".join(f"{LABELS[q] + ' [' + UNITS[q][0] + ']':>12}"
                                                          for q in QUANTITIES)
            + "   " + "  ".join(f"{'/CRB ' + LABELS[q]:>11}" for q in QUANTITIES) + "  fail")
    out = []
    for lv in dict.fromkeys(r["noise"] for r in rows):
        deg, mm = simulate.NOISE_LEVELS[lv]
        n_trials = trials if trials is not None else max(r["trials"] for r in rows if r["noise"] == lv)
        lo, hi = sampling_range(n_trials)
        out.append(f"noise {lv}: {deg:g} deg per Euler angle, {mm:g} mm per axis; RMS over {n_trials} trials "
                   f"(an efficient estimator lands within {lo:.2f}-{hi:.2f} x CRB 95 % of the time)")
        out.append(head)
        last = None
        for r in rows:
            if r["noise"] != lv:
                continue
            if last is not None and r["samples"] != last:
                out.append("")
            last = r["samples"]
            vals = "  ".join(f"{r[f'{q}_{UNITS[q][0]}']:12.4f}" for q in QUANTITIES)
            ratios = ("   " + "  ".join(f"{r[f'ratio_{q}']:11.3f}" for q in QUANTITIES)) if r["method"] != BOUND \
                else "   " + " " * (13 * len(QUANTITIES) - 2)
            fail = f"  {r['failures']:4d}" if r["method"] != BOUND else ""
            out.append(f"{r['samples']:7d}  {r['method']:<{width}}  {vals}{ratios}{fail}".rstrip())
        out.append("")
    return "\n".join(out)


def write_csv(rows: list[dict], path: Path) -> Path:
    import csv

    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.9g}" if isinstance(r[k], float) else r[k]) for k in CSV_COLUMNS})
    return path


def plot(rows: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per noise level in the style of the paper's Fig. 2: a 2x2 grid (rows rotation /
    translation errors, columns X / Y), error against the number of samples for every method, the
    Cramer-Rao bound as a dashed black line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from hybrid_handeye.calibrate import simulate
    from matplotlib.ticker import FuncFormatter

    out_dir = Path(out_dir)
    paths = []
    methods = list(dict.fromkeys(r["method"] for r in rows if r["method"] != BOUND))
    styles = {"ml": ("tab:green", "o", "-"), "paper": ("tab:red", "s", "-"), "two-step": ("tab:blue", "^", "--"),
              "closed-form": ("tab:orange", "d", ":")}
    grid = (("rot_X", "rot_Y"), ("t_X", "t_Y"))
    for lv in dict.fromkeys(r["noise"] for r in rows):
        trials = max(r["trials"] for r in rows if r["noise"] == lv)
        lo, hi = sampling_range(trials)
        fig, axes = plt.subplots(2, 2, figsize=(10, 7.5), sharex=True)
        for i, line in enumerate(grid):
            for j, q in enumerate(line):
                ax = axes[i][j]
                col = f"{q}_{UNITS[q][0]}"
                for m in methods:
                    pts = [(r["samples"], r[col]) for r in rows if r["noise"] == lv and r["method"] == m]
                    color, marker, ls = styles.get(m, (None, "x", "-"))
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], color=color, marker=marker, linestyle=ls,
                            label=m, markersize=4)
                pts = [(r["samples"], r[col]) for r in rows if r["noise"] == lv and r["method"] == BOUND]
                xs, ys = [p[0] for p in pts], [p[1] for p in pts]
                ax.plot(xs, ys, color="black", linestyle="--", linewidth=1.5, label="Cramér–Rao bound")
                ax.fill_between(xs, [y * lo for y in ys], [y * hi for y in ys], color="grey", alpha=0.2,
                                linewidth=0, label=f"95 % range of an efficient RMS over {trials} trials")
                ax.set_yscale("log")
                plain = FuncFormatter(lambda v, _pos: f"{v:g}")
                ax.yaxis.set_major_formatter(plain)
                ax.yaxis.set_minor_formatter(plain)
                ax.tick_params(axis="y", which="minor", labelsize=7)
                ax.grid(True, which="both", alpha=0.3)
                what = "rotation" if q.startswith("rot") else "translation"
                ax.set_ylabel(f"RMS {what} error of {q[-1]} [{UNITS[q][0]}]")
                if i == 1:
                    ax.set_xlabel("number of samples (arm moves, all board poses)")
        deg, mm = simulate.NOISE_LEVELS[lv]
        fig.suptitle(f"AXB = YC, {lv} noise ({deg:g} deg, {mm:g} mm), RMS over {trials} trials")
        axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"study_{lv}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def run(args) -> int:
    _check_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def progress(done, total):
        if sys.stderr.isatty():
            print(f"\rtrial {done}/{total}", end="" if done < total else "\n", file=sys.stderr, flush=True)

    rows = run_study(levels=args.noise, trials=args.trials, groups=args.groups,
                     methods=[resolve(m, images=False) for m in args.methods],
                     seed=args.seed, per_group=args.per_group, known_noise=args.known_noise, progress=progress)
    print(format_table(rows, args.trials))
    csv_path = write_csv(rows, out / "study.csv")
    pngs = plot(rows, out)
    print(f"wrote {csv_path} and {', '.join(str(p) for p in pngs)} ({time.perf_counter() - t0:.1f} s)")
    return 0

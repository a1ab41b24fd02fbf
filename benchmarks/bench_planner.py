"""The information planner against the geometric one on simulated sessions.

Each run is a whole simulated session (examples/sim_rig.yaml's rig on the virtual clock: rendered
images, detection, PnP, the live estimate; the arm with its factory calibration and kinematic
error on, the defaults), ``--groups`` board placements x ``--moves`` arm moves, once with
``plan.strategy: geometric`` and once with ``information``, on the same seed (the same arm error
draw and the same simulated operator). Three layouts: the example cell; ``high``: the fixed camera
higher, looking down more steeply at the same work area; ``side``: the fixed camera looking at it
from the side (the -x side of the base) and the wrist camera mounted further off the flange,
tilted. A run the simulated operator or the session refuses (no board pose the cameras and
the arm share) is reported and skipped. After each placement the
live estimate (what the session shows: pose-level maximum likelihood with the arm's kinematic
share in its 1-sigma) gives the worst of the cameras' translation and rotation 1-sigma and the
worst true error against the simulated truth.

Printed per layout and seed: the worst 1-sigma (mm / deg) and worst true error (mm / deg) after
every placement for both strategies; the placements the information plan needs to reach the
geometric plan's final 1-sigma (translation and rotation both; target <= 2/3 of ``--groups``);
the final ratios information / geometric of the worst 1-sigma and the true error (target <= 0.75);
the information planner's time per decision (one greedy pick among the candidates); the
information run's validation moves (plan.validation_moves, 3 unless ``--info-plan`` says): their corners' RMS prediction
error against what the 1-sigma predicts (target ratio 0.5-2); the arm's kinematic share alone
(``floor``: what the live 1-sigma keeps however many placements follow) over the geometric plan's
final worst 1-sigma, the lowest 1-sigma ratio the information plan could reach at its own floor. The
summary rows give the same over all seeds (ratios: geometric mean; errors: RMS over seeds).

    .venv/bin/python benchmarks/bench_planner.py [--seeds 0 1] [--layouts example high side]
                     [--groups 5] [--moves 10] [--candidates 40] [--info-plan KEY=VALUE ...]

``--info-plan`` sets plan keys of the information run only (``suggest_board=true``, ``min_gain=0.02``,
``max_angle_deg=40``): the levers of issue 23 measured against the same geometric runs.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire import info_planner
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.acquire.live.observer import SessionObserver
from hybrid_handeye.acquire.session import run_session
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.recordings.rig import parse_rig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.support

ROOT = Path(__file__).resolve().parents[1]


def _look(eye, target, up=(0.0, 0.0, 1.0)) -> list:
    from tests.support.synthetic import look_at

    return look_at(np.asarray(eye, float), np.asarray(target, float), up).tolist()


def layout(name: str, seed: int, strategy: str, groups: int, moves: int, candidates: int,
           info_plan: dict | None = None) -> dict:
    raw = yaml.safe_load((ROOT / "examples" / "sim_rig.yaml").read_text())
    raw["robot"]["sim"].update(clock="virtual", seed=int(seed))
    raw["plan"] = dict(raw.get("plan") or {}, groups=groups, moves_per_group=moves, strategy=strategy,
                       candidates=candidates, seed=int(seed), validation_moves=3 if strategy == "information" else 0)
    if strategy == "information":
        raw["plan"].update(info_plan or {})
    target = [-0.38, -0.10, 0.05]  # where the example's fixed camera looks (the work area)
    if name == "high":
        raw["cameras"]["fixed"]["true_pose"] = _look([-0.45, 0.55, 0.85], target)
    elif name == "side":
        raw["cameras"]["fixed"]["true_pose"] = _look([-0.85, -0.25, 0.6], target)
        T = np.asarray(raw["cameras"]["wrist"]["true_pose"], float)
        raw["cameras"]["wrist"]["true_pose"] = (T @ tf.make_T(tf.exp_so3(np.radians([8.0, -6.0, 0.0])),
                                                              [0.02, 0.01, 0.02])).tolist()
    elif name != "example":
        raise SystemExit(f"unknown layout {name!r}")
    return raw


class Recorder(SessionObserver):
    def __init__(self, truth: dict):
        self.truth = truth
        # per placement: sigma mm, deg, error mm, deg, and the arm's kinematic share alone (the largest
        # over the cameras, mm: the floor more data do not shrink)
        self.rows: list[tuple[float, float, float, float, float]] = []

    def estimated(self, estimates, groups_completed):
        s_mm = s_deg = e_mm = e_deg = floor = np.nan
        ok = [e for e in estimates if e.sigma_X is not None and e.sigma_Y is not None]
        if ok and len(ok) == len(estimates):
            s_mm = max(max(e.sigma_X[1], e.sigma_Y[1]) for e in ok)
            s_deg = max(max(e.sigma_X[0], e.sigma_Y[0]) for e in ok)
            errs = [tf.pose_error(T, self.truth[n]) for e in ok for n, T in ((e.wrist, e.X), (e.fixed, e.Y))]
            e_mm = max(t for _, t in errs) * 1e3
            e_deg = max(np.degrees(r) for r, _ in errs)
            floor = max((f for e in ok for f in e.arm_floor_mm.values()), default=0.0)
        self.rows.append((s_mm, s_deg, e_mm, e_deg, floor))


def run(raw: dict, tmp: Path, keep: Path | None = None, offline: bool = False):
    """``(rows, wall s, the session's summary, the offline solve's row or None)``."""
    rig = parse_rig(copy.deepcopy(raw))
    truth = {n: np.asarray(c.true_pose, float) for n, c in rig.cameras.items()}
    rec = Recorder(truth)
    out = tmp / f"run{time.monotonic_ns()}.mcap" if keep is None else keep
    out.unlink(missing_ok=True)
    t0 = time.perf_counter()
    summary = run_session(rig, out, progress=lambda line: None, observer=rec)
    wall = time.perf_counter() - t0
    solved = offline_solve(out, truth, tmp) if offline else None
    if keep is None:
        out.unlink(missing_ok=True)
    return np.array(rec.rows), wall, summary, solved


def offline_solve(recording: Path, truth: dict, tmp: Path) -> np.ndarray:
    """``handeye calibrate``'s default solve of ``recording`` (the validation moves left out, as
    always): the worst of the cameras' translation and rotation 1-sigma and true error (mm, deg;
    the kinematics-corrected mount where the solve corrected them, which is what the rig's
    ``true_pose`` is: the deployed transform goes with the controller's table instead)."""
    import shutil

    from hybrid_handeye.calibrate.pipeline import calibrate_path
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    out = tmp / f"solve{time.monotonic_ns()}"
    try:
        res = calibrate_path(recording, out, options=SolveOptions(report=False, solve_cache=False))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    cams = [n for n in truth if n in res.cameras]
    errs = [tf.pose_error(res.cameras[n].T_mount, truth[n]) for n in cams]  # the physical mount, as true_pose
    return np.array([max(res.cameras[n].sigma_translation_mm for n in cams),
                     max(res.cameras[n].sigma_rotation_deg for n in cams),
                     max(t for _, t in errs) * 1e3, max(np.degrees(r) for r, _ in errs)])


def first_reaching(rows: np.ndarray, mm: float, deg: float) -> float:
    hit = np.flatnonzero((rows[:, 0] <= mm * (1 + 1e-9)) & (rows[:, 1] <= deg * (1 + 1e-9)))
    return float(hit[0] + 1) if len(hit) else np.inf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--layouts", nargs="+", default=["example", "high", "side"])
    ap.add_argument("--groups", type=int, default=5)
    ap.add_argument("--moves", type=int, default=10)
    ap.add_argument("--candidates", type=int, default=40)
    ap.add_argument("--info-plan", nargs="*", default=[], metavar="KEY=VALUE",
                    help="plan settings of the information run only (e.g. suggest_board=true min_gain=0.02)")
    ap.add_argument("--tmp", default="/tmp/bench_planner")
    ap.add_argument("--reuse-geometric", action="store_true",
                    help="keep the geometric runs' rows in --tmp and reuse them (the lever runs' common peer)")
    ap.add_argument("--offline", action="store_true",
                    help="also solve each session's recording as handeye calibrate does by default and compare "
                         "that result's worst 1-sigma and true error (runs the geometric sessions again)")
    ap.add_argument("--keep", action="store_true",
                    help="keep the information runs' recordings in --tmp as LAYOUT-SEED.mcap (validation offline)")
    args = ap.parse_args()
    info_plan = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in args.info_plan)}
    tmp = Path(args.tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    timing: list[tuple[float, int]] = []
    inner = info_planner.choose_moves

    def timed(design, W, candidates, n, arm, *a, **kw):
        t0 = time.perf_counter()
        plan = inner(design, W, candidates, n, arm, *a, **kw)
        timing.append((time.perf_counter() - t0, max(len(plan.targets), 1)))
        return plan

    info_planner.choose_moves = timed
    summary, offline = [], []
    for name in args.layouts:
        for seed in args.seeds:
            res = {}
            for strategy in ("geometric", "information"):
                cached = tmp / f"geometric-{name}-{seed}-{args.groups}x{args.moves}-floor.npy"
                try:
                    if strategy == "geometric" and args.reuse_geometric and cached.exists() and not args.offline:
                        rows, wall, summary_, solved = np.load(cached), 0.0, None, None  # its rows as before
                    else:
                        keep = tmp / f"{name}-{seed}.mcap" if args.keep and strategy == "information" else None
                        rows, wall, summary_, solved = run(layout(name, seed, strategy, args.groups, args.moves,
                                                                  args.candidates, info_plan), tmp, keep, args.offline)
                except (SessionError, DriverError) as exc:
                    print(f"{name} seed {seed} {strategy}: refused ({str(exc)[:200]})", flush=True)
                    break
                if strategy == "geometric" and args.reuse_geometric:
                    np.save(cached, rows)
                res[strategy] = rows
                if solved is not None:
                    res[strategy + " offline"] = solved
                    print(f"  offline solve ({strategy}): 1-sigma {solved[0]:.3f} mm / {solved[1]:.4f} deg, "
                          f"error {solved[2]:.3f} mm / {solved[3]:.4f} deg", flush=True)
                val = None if summary_ is None else summary_.validation
                moves = "reused" if summary_ is None else (f"{summary_.samples} samples, "
                                                           f"{summary_.events.get('skip', 0)} moves skipped")
                print(f"{name} seed {seed} {strategy:11s} ({wall:.0f} s, {moves}): " + "  ".join(
                    f"g{g + 1} {r[0]:.3f}mm/{r[1]:.4f}deg err {r[2]:.3f}mm/{r[3]:.4f}deg floor {r[4]:.3f}mm"
                    for g, r in enumerate(rows)),
                    flush=True)
                if val is not None:
                    print("  validation moves (not solved with): " + "; ".join(
                        f"{c.camera} {c.views} views {c.rms_px:.2f} px / {c.rms_mm:.2f} mm, the 1-sigma predicts "
                        f"{c.predicted_rms_px or float('nan'):.2f} px (ratio {c.ratio or float('nan'):.2f})"
                        for c in val.cameras.values()), flush=True)
            if len(res) < 2 or len(res["geometric"]) < args.groups or len(res["information"]) < args.groups:
                continue
            geo, inf = res["geometric"], res["information"]
            need = first_reaching(inf, geo[-1, 0], geo[-1, 1])
            need_mm, need_deg = first_reaching(inf, geo[-1, 0], np.inf), first_reaching(inf, np.inf, geo[-1, 1])
            ratio = (inf[-1, 0] / geo[-1, 0], inf[-1, 1] / geo[-1, 1], inf[-1, 2] / geo[-1, 2], inf[-1, 3] / geo[-1, 3])
            summary.append((name, seed, need, *ratio, geo[-1], inf[-1]))
            if "information offline" in res and "geometric offline" in res:
                offline.append((res["geometric offline"], res["information offline"]))
                print("  offline solve, information / geometric: 1-sigma {:.2f} mm, {:.2f} deg; error {:.2f} mm, "
                      "{:.2f} deg".format(*(offline[-1][1] / offline[-1][0])), flush=True)
            floors = (geo[-1, 4] / geo[-1, 0], inf[-1, 4] / geo[-1, 0])
            print(f"  -> information reaches the geometric {args.groups}-placement 1-sigma after {need:g} placements "
                  f"({need / args.groups:.2f} of them; translation alone {need_mm:g}, rotation alone {need_deg:g}); "
                  f"final ratios info/geo: 1-sigma {ratio[0]:.2f} mm, "
                  f"{ratio[1]:.2f} deg; true error {ratio[2]:.2f} mm, {ratio[3]:.2f} deg; the arm's share alone over "
                  f"the geometric final 1-sigma: geometric {floors[0]:.2f}, information {floors[1]:.2f}", flush=True)
    print("\nsummary (information / geometric)")
    print(f"{'layout':8s} {'seed':>4s} {'placements':>10s} " + " ".join(
        f"{h:>7s}" for h in ("sig mm", "sig deg", "err mm", "err deg")))
    for name, seed, need, a, b, c, d, _, _ in summary:
        print(f"{name:8s} {seed:4d} {need / args.groups:10.2f} {a:7.2f} {b:7.2f} {c:7.2f} {d:7.2f}")
    if not summary:
        return
    arr = np.array([s[2:7] for s in summary], dtype=float)
    g = np.exp(np.mean(np.log(arr[:, 1:]), axis=0))
    geo_err = np.sqrt(np.mean([s[7][2:4] ** 2 for s in summary], axis=0))
    inf_err = np.sqrt(np.mean([s[8][2:4] ** 2 for s in summary], axis=0))
    print(f"{'all':8s} {len(summary):4d} {np.max(arr[:, 0]) / args.groups:10.2f} {g[0]:7.2f} {g[1]:7.2f} "
          f"{inf_err[0] / geo_err[0]:7.2f} {inf_err[1] / geo_err[1]:7.2f}   (placements: the worst run; "
          "1-sigma: geometric mean of ratios; error: ratio of RMS over runs)")
    fl = np.array([(s[7][4] / s[7][0], s[8][4] / s[7][0]) for s in summary])
    print(f"the arm's kinematic share alone over the geometric final worst 1-sigma (the information plan's 1-sigma "
          f"ratio cannot go below its own): geometric {np.exp(np.mean(np.log(fl[:, 0]))):.2f}, information "
          f"{np.exp(np.mean(np.log(fl[:, 1]))):.2f} (geometric means; information min {fl[:, 1].min():.2f}, "
          f"above 0.75 in {int(np.sum(fl[:, 1] > 0.75))} of {len(fl)})")
    if offline:
        geo_o, inf_o = (np.array([p[k] for p in offline]) for k in (0, 1))
        sig = np.exp(np.mean(np.log(inf_o[:, :2] / geo_o[:, :2]), axis=0))
        err = np.sqrt(np.mean(inf_o[:, 2:] ** 2, axis=0) / np.mean(geo_o[:, 2:] ** 2, axis=0))
        print(f"offline solve (handeye calibrate's defaults), information / geometric over {len(offline)} runs: "
              f"1-sigma {sig[0]:.2f} mm, {sig[1]:.2f} deg (geometric mean of ratios); error {err[0]:.2f} mm, "
              f"{err[1]:.2f} deg (ratio of RMS over runs)")
    if timing:
        per = np.array([t / n for t, n in timing])
        print(f"information planner: {1e3 * np.median(per):.0f} ms per decision (median over {len(per)} plans, "
              f"{args.candidates} candidates; max {1e3 * per.max():.0f} ms)")


if __name__ == "__main__":
    main()

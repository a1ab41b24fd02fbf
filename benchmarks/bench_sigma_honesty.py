"""Is the solve's 1-sigma honest on issue 19's 5 x 10 session? The same session as
``bench_emulated_session.py`` (the emulated rig's arm: its factory calibration, kinematic error
and reading noise; the example or far-side layout; the same plan and capture) run offline on the
simulated arm in-process (virtual clock, no RTDE emulator), once per seed, each solved with the
default options; the error against the simulation's truth compared with the reported 1-sigma.

    .venv/bin/python benchmarks/bench_sigma_honesty.py [--layout example|far-side] [--seeds 8]

A seed draws the arm (``robot.sim.seed``: its factory calibration and kinematic error, the
reading noise, the operator's board poses) and the cameras' noise. Per camera, for translation
and for rotation: the share of seeds whose error exceeds 1x and 2x the reported 1-sigma (the
square root of the covariance block's trace, as calibration.yaml's ``sigma``), against the share
an honest covariance gives (``P(|N(0, C)| > k sqrt(tr C))`` from each seed's own ``C``, averaged:
about 0.39 and 0.007 when isotropic); and the Mahalanobis distance ``e' C^-1 e`` against
chi-square with 3 degrees of freedom (mean 3; above 3.53 in 31.7 %, above 8.02 in 4.6 %).
A report, not a test: it exits 0.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the repository root: tests.support

from hybrid_handeye import transforms as tf  # noqa: E402
from hybrid_handeye.recordings.rig import parse_rig  # noqa: E402

from tests.support.layouts import emulated_rig, simulated  # noqa: E402

CHI2_3 = {1: 3.527, 2: 8.025}  # chi-square 3 dof at the 1- and 2-sigma probabilities (68.27 %, 95.45 %)


def session_rig(layout: str, seed: int) -> dict:
    raw = simulated(emulated_rig(layout))
    raw["robot"]["sim"] = {**raw["robot"]["sim"], "seed": seed}
    raw["cameras"] = {k: {**v, "sim": {**(v.get("sim") or {}), "seed": 100 * seed + i}}
                      for i, (k, v) in enumerate(raw["cameras"].items())}
    return raw


def one_seed(layout: str, seed: int, where: Path) -> dict:
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.calibrate import pipeline
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    raw = session_rig(layout, seed)
    out = where / f"s{seed}.mcap"
    summary = run_session(parse_rig(raw), out, progress=lambda line: None)
    result = pipeline.calibrate_path(out, where / f"cal{seed}", options=SolveOptions())
    rows = {"samples": summary.samples, "live": live_ratios(summary, raw)}
    for name, cam in result.cameras.items():
        truth = np.asarray(raw["cameras"][name]["true_pose"], float)
        T = np.asarray(cam.T_mount, float)
        C = np.asarray(cam.covariance, float)
        # t = t_est + dt, R = exp(dphi) R_est: the error the covariance describes is the truth's offset
        e = np.concatenate([truth[:3, 3] - T[:3, 3], tf.log_so3(truth[:3, :3] @ T[:3, :3].T)])
        rows[name] = (e, C, cam.T_physical is not None)
    return rows


def live_ratios(summary, raw: dict) -> dict[str, tuple[float, float]]:
    """The session's last live estimate (pose level, acquire/live_estimate.py): per camera its
    translation and rotation error over its own 1-sigma."""
    out = {}
    for est in summary.estimates:
        for name, T, sigma in ((est.wrist, est.X, est.sigma_X), (est.fixed, est.Y, est.sigma_Y)):
            if T is not None and sigma is not None:
                rot, trans = tf.pose_error(T, np.asarray(raw["cameras"][name]["true_pose"], float))
                out[name] = (trans * 1e3 / sigma[1], np.degrees(rot) / sigma[0])
    return out


def honest_share(C3: np.ndarray, k: float, rng: np.random.Generator, n: int = 200_000) -> float:
    """P(|x| > k sqrt(tr C)) for x ~ N(0, C)."""
    x = rng.multivariate_normal(np.zeros(3), C3, size=n)
    return float(np.mean(np.einsum("ij,ij->i", x, x) > k * k * np.trace(C3)))


def narrowest(e3: np.ndarray, C3: np.ndarray) -> tuple[float, float]:
    """``(1-sigma mm, error / 1-sigma)`` along the covariance's narrowest direction (with the arm's
    kinematics corrected: the one translation direction no unidentifiable DH parameter reaches)."""
    w, V = np.linalg.eigh(C3)
    sd = float(np.sqrt(max(w[0], 1e-30)))
    return sd * 1e3, float(e3 @ V[:, 0]) / sd


def summarise(runs: list[dict]) -> None:
    rng = np.random.default_rng(0)
    print(f"\n{'camera':<7} {'part':<12} {'err/sigma per seed':<52} {'>1s obs/honest':>15} {'>2s obs/honest':>15} "
          f"{'mean d2':>8} {'d2>3.53':>8} {'d2>8.02':>8}")
    for name in [k for k in runs[0] if k not in ("samples", "live")]:
        for part, sl in (("translation", slice(0, 3)), ("rotation", slice(3, 6))):
            ratios, d2, honest = [], [], {1: [], 2: []}
            for r in runs:
                e, C, _ = r[name]
                e3, C3 = e[sl], C[sl, sl]
                ratios.append(float(np.linalg.norm(e3) / np.sqrt(np.trace(C3))))
                d2.append(float(e3 @ np.linalg.solve(C3, e3)))
                for k in (1, 2):
                    honest[k].append(honest_share(C3, k, rng))
            ratios, d2 = np.array(ratios), np.array(d2)
            obs = {k: float(np.mean(ratios > k)) for k in (1, 2)}
            print(f"{name:<7} {part:<12} {' '.join(f'{x:.2f}' for x in ratios):<52} "
                  f"{obs[1]:>6.2f} / {np.mean(honest[1]):.2f}  {obs[2]:>6.2f} / {np.mean(honest[2]):.3f} "
                  f"{np.mean(d2):>8.2f} {np.mean(d2 > CHI2_3[1]):>8.2f} {np.mean(d2 > CHI2_3[2]):>8.2f}")
            print(f"{'':<20}d2 per seed: {' '.join(f'{x:.1f}' for x in d2)}")
            if part == "translation":
                narrow = [narrowest(r[name][0][sl], r[name][1][sl, sl]) for r in runs]
                z = np.array([x[1] for x in narrow])
                print(f"{'':<20}narrowest direction: 1-sigma mm {' '.join(f'{x[0]:.3f}' for x in narrow)}; "
                      f"error / it {' '.join(f'{x:+.1f}' for x in z)}; RMS {np.sqrt(np.mean(z * z)):.2f} (honest: 1)")
    for name in runs[0]["live"]:
        for i, part in enumerate(("translation", "rotation")):
            ratios = np.array([r["live"][name][i] for r in runs if name in r["live"]])
            print(f"live estimate {name} {part}: error / its 1-sigma {' '.join(f'{x:.2f}' for x in ratios)}; "
                  f"> 1x in {np.mean(ratios > 1):.2f}, > 2x in {np.mean(ratios > 2):.2f} (isotropic: 0.39, 0.007)")
    for name in [k for k in runs[0] if k not in ("samples", "live")]:
        t = [np.linalg.norm(r[name][0][:3]) * 1e3 for r in runs]
        s = [np.sqrt(np.trace(r[name][1][:3, :3])) * 1e3 for r in runs]
        print(f"{name}: translation error median {np.median(t):.2f} mm, reported 1-sigma median {np.median(s):.2f} mm; "
              f"RMS error / RMS 1-sigma {np.sqrt(np.mean(np.square(t))) / np.sqrt(np.mean(np.square(s))):.2f}; "
              f"kinematics corrected in {sum(r[name][2] for r in runs)} of {len(runs)}")


def main() -> int:
    from hybrid_handeye.acquire.errors import SessionError

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layout", choices=("example", "far-side"), default="example")
    ap.add_argument("--seeds", type=int, default=8, help="sessions that complete (seeds that do not are skipped)")
    ap.add_argument("--first", type=int, default=0, help="the first seed")
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as d:
        seed = args.first - 1
        while len(runs) < args.seeds and seed < args.first + 2 * args.seeds:
            seed += 1
            t0 = time.perf_counter()
            try:
                r = one_seed(args.layout, seed, Path(d))
            except SessionError as exc:  # said and left out: the study is of the sessions that complete
                print(f"seed {seed}: the session did not complete, left out: {str(exc)[:160]}", flush=True)
                continue
            runs.append(r)
            line = "  ".join(f"{n} {np.linalg.norm(e[:3]) * 1e3:.2f} / {np.sqrt(np.trace(C[:3, :3])) * 1e3:.2f} mm, "
                             f"{np.degrees(np.linalg.norm(e[3:])):.3f} / "
                             f"{np.degrees(np.sqrt(np.trace(C[3:, 3:]))):.3f} deg"
                             for n, (e, C, _) in ((k, v) for k, v in r.items() if k not in ("samples", "live")))
            print(f"seed {seed}: {r['samples']} samples, {time.perf_counter() - t0:.0f} s  {line}", flush=True)
    summarise(runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())

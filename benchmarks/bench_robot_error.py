"""Simulated robot error: the image-level solve with the arm's poses as observations (errors in
variables) against the pose-level maximum likelihood on the same data, and its 1-sigma against
the Monte Carlo spread.

Rig: 5 groups x 10 samples, wrist + fixed camera, 0.3 px corners (tests/support/synthetic.py); the
views are projected from the true arm poses, the reported T_base_tcp of every sample carries
random error (per axis: ``level`` mm and ``level x 0.1`` degrees). Per level, ``--trials`` draws
of pixel and robot noise on one geometry. Printed per camera: RMS error against the truth of
the image-level solve (``eiv``), of the same solve with the arm's poses exact (``exact``) and of
the pose-level ML (``--method`` auto on PnP board poses, ``ml``); the ratio eiv / ml (target
<= 1 at every level, <= 0.3 at zero); the RMS reported 1-sigma over the ML's error (``bound/ml``:
with the 1-sigma equal to the Monte Carlo spread it is the Cramer-Rao bound of the image-level
model, the lowest eiv/ml any unbiased estimator can reach on these images); the RMS reported
1-sigma / the Monte Carlo RMS error (target 0.8-1.2).

A second table: the robot's KINEMATIC error (a perturbed arm whose reported poses are nominal
forward kinematics, tests/support/synthetic.py's ``robot_error_mm``: the error is pose-dependent and
the same in every session), one arm drawn per trial. Per level and ``--kinematics`` mode (off:
the arm's poses as independent observations only; consider: the DH prior in the 1-sigma;
estimate: DH corrections solved for, with the scale of their prior estimated from the data): the
RMS error against the truth and the RMS reported 1-sigma / that error (``pooled``), and the same
ratio per trial (``per trial``: 1 / RMS over the trials of error / 1-sigma; target 0.8-1.5 with
consider and estimate; off shows the bias it misses); per level, the prior scale ``estimate``
found in each trial (the arm's kinematic error over the stated, typical UR5 accuracy). With
``--factory-calibration`` the robot's controller reports through its own calibrated table (a
draw of :data:`kinematics.UR_FACTORY_CALIBRATION` on the nominal UR5 per trial, as the
simulated robot's default; missing the nominal table by millimetres), the kinematic error being
the true arm against that table: the solve still knows only the nominal table.

Why both: ``robot_error_mm`` scales each drawn arm to the level's RMS TCP error, so the arms'
scales over the stated accuracy differ by up to 4x within a level (the scales printed). The
pooled ratio then weighs each trial by its arm's scale squared: a few arms decide it, and when
those happened to draw a small error in the parameters only the prior holds (the wrist camera's
error is mostly the last link's a6, d6, which no data see), it reads as over-coverage that is the
draw, not the 1-sigma. The per-trial ratio weighs every trial alike and is the one a right
1-sigma brings to about 1 (with a few trials of a camera whose error has ~2 degrees of freedom,
still within about +-30 %).

    .venv/bin/python benchmarks/bench_robot_error.py [--trials 8] [--levels 0 0.2 0.5 1]
                     [--kinematic-trials 6] [--kinematic-levels 0.2 0.5 1] [--factory-calibration]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import BundleOptions
from hybrid_handeye.calibrate.pipeline import solve_image_level, solve_pose_level

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.support.robot_error import perturb_tcp  # noqa: E402
from tests.support.synthetic import simulate  # noqa: E402


def run_level(level_mm: float, trials: int, seed: int) -> dict:
    acc = {k: {"wrist": [], "fixed": []} for k in ("eiv", "exact", "ml", "sig")}
    for k in range(trials):
        ds, truth = simulate(n_groups=5, per_group=10, noise_px=0.3, rng=seed, noise_rng=1000 + k)
        if level_mm > 0:
            ds, _ = perturb_tcp(ds, level_mm * 1e-3, np.radians(0.1 * level_mm), rng=2000 + k)
        eiv = solve_image_level(ds, None, BundleOptions(empirical_sigma=False))
        exact = solve_image_level(ds, None, BundleOptions(robot_error=False, empirical_sigma=False))
        ml = solve_pose_level(ds, "auto")
        for n in ("wrist", "fixed"):
            for name, res in (("eiv", eiv), ("exact", exact), ("ml", ml)):
                rot, tr = tf.pose_error(res.T(n), truth.cameras[n])
                acc[name][n].append((tr * 1e3, np.degrees(rot)))
            c = eiv.cameras[n]
            acc["sig"][n].append((c.sigma_translation_mm, c.sigma_rotation_deg))
    return {k: {n: np.sqrt(np.mean(np.square(v), axis=0)) for n, v in d.items()} for k, d in acc.items()}


KIN_MODES = ("off", "consider", "estimate")


def run_kinematic(level_mm: float, trials: int, seed: int, factory: bool = False) -> tuple[dict, list[float]]:
    """Per mode and camera the RMS errors and 1-sigmas, and the prior scales ``estimate`` found
    (``factory``: the controller reports through a factory-calibrated table)."""
    acc = {m: {"wrist": [], "fixed": []} for m in KIN_MODES}
    scales = []
    for k in range(trials):
        ds, truth = simulate(n_groups=5, per_group=10, noise_px=0.3, rng=seed, noise_rng=1000 + k,
                             robot_error_mm=level_mm, robot_rng=3000 + k,
                             factory_calibration=kinematics.UR_FACTORY_CALIBRATION if factory else None)
        for m in KIN_MODES:
            res = solve_image_level(ds, None, BundleOptions(empirical_sigma=False, kinematics=m))
            if m != "off" and res.extra["robot_kinematics"].get("model") is None:
                raise SystemExit(f"trial {k}: the solve did not take the arm's table: "
                                 f"{res.extra['robot_kinematics']}")
            for n in ("wrist", "fixed"):
                rot, tr = tf.pose_error(res.T(n), truth.cameras[n])
                c = res.cameras[n]
                acc[m][n].append((tr * 1e3, np.degrees(rot), c.sigma_translation_mm, c.sigma_rotation_deg))
            if m == "estimate":
                scales.append(res.extra["robot_kinematics"]["prior_scale"]["factor"])
    return {m: {n: _summary(v) for n, v in d.items()} for m, d in acc.items()}, scales


def _summary(rows) -> np.ndarray:
    """Per trial ``(error mm, deg, sigma mm, deg)`` -> RMS of the four, then the per-trial ratios
    1-sigma / error (1 / RMS of error / 1-sigma) in mm and deg."""
    v = np.asarray(rows, dtype=float)
    z = v[:, :2] / np.maximum(v[:, 2:], 1e-300)
    return np.r_[np.sqrt(np.mean(np.square(v), axis=0)), 1.0 / np.sqrt(np.mean(np.square(z), axis=0))]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=8)
    p.add_argument("--levels", type=float, nargs="*", default=[0.0, 0.2, 0.5, 1.0])
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--kinematic-seed", type=int, default=1)  # a geometry inside the simulated UR5's reach
    p.add_argument("--kinematic-trials", type=int, default=6)
    p.add_argument("--kinematic-levels", type=float, nargs="*", default=[0.2, 0.5, 1.0])
    p.add_argument("--factory-calibration", action="store_true",
                   help="second table: the controller reports through a factory-calibrated table, not the nominal one")
    a = p.parse_args(argv)
    if a.kinematic_levels:
        print("kinematic error mm | camera | mode | error mm / deg | sigma/error mm / deg pooled | "
              "sigma/error mm / deg per trial"
              + (" (the controller's table: factory-calibrated)" if a.factory_calibration else ""))
        for level in a.kinematic_levels:
            r, scales = run_kinematic(level, a.kinematic_trials, a.kinematic_seed, a.factory_calibration)
            for n in ("wrist", "fixed"):
                for m in KIN_MODES:
                    e = r[m][n]
                    print(f"{level:g} | {n} | {m} | {e[0]:.3f} / {e[1]:.4f} | {e[2] / e[0]:.2f} / {e[3] / e[1]:.2f} | "
                          f"{e[4]:.2f} / {e[5]:.2f}", flush=True)
            print(f"{level:g} | estimate's prior scale (x the stated accuracy) per trial: "
                  + " ".join(f"{v:.2f}" for v in scales), flush=True)
        print("targets: sigma/error per trial 0.8-1.5 with consider and estimate; estimate's error below off's\n")
    print("level mm | camera | eiv mm / deg | exact mm / deg | ml mm / deg | eiv/ml mm | eiv/ml deg | "
          "bound/ml mm | bound/ml deg | sigma/spread mm | sigma/spread deg")
    for level in a.levels:
        r = run_level(level, a.trials, a.seed)
        for n in ("wrist", "fixed"):
            e, x, m, s = r["eiv"][n], r["exact"][n], r["ml"][n], r["sig"][n]
            print(f"{level:g} | {n} | {e[0]:.3f} / {e[1]:.4f} | {x[0]:.3f} / {x[1]:.4f} | {m[0]:.3f} / {m[1]:.4f} | "
                  f"{e[0] / m[0]:.2f} | {e[1] / m[1]:.2f} | {s[0] / m[0]:.2f} | {s[1] / m[1]:.2f} | "
                  f"{s[0] / e[0]:.2f} | {s[1] / e[1]:.2f}", flush=True)
    print("targets: eiv/ml <= 1 at every level and <= 0.3 at 0; sigma/spread within 0.8-1.2\n"
          "bound/ml: the image-level model's Cramer-Rao bound (its 1-sigma, checked against the Monte Carlo\n"
          "spread in the last columns) over the ML's error: no unbiased estimator on these images gets eiv/ml\n"
          "below it, so where bound/ml > 0.3 the 0.3 target is out of reach on this rig")
    return 0


if __name__ == "__main__":
    sys.exit(main())

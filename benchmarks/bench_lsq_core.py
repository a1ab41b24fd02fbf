"""The in-house least-squares core (calibrate/lsq.py: Levenberg-Marquardt on the block-arrow
normal equations, Schur complement over the board poses) against scipy.optimize.least_squares
('trf', sparse Jacobian, ``x_scale='jac'``) and, when pyceres is installed (it is not a
dependency), Ceres (DENSE_SCHUR) on the same bundle-adjustment problem.

All start from the bundle's own initial values (PnP + closed forms) and use the same analytic
Jacobian (the peers' in a global parametrisation ``R = exp(phi) R0``, i.e. times the left
Jacobian of SO(3)), one solve without the outlier rounds. Per problem size it prints the final
cost, the error of each camera against the truth and the wall time, and the peer's as a ratio to
the in-house solve's (ratio 1: the same; ratios > 1: the peer worse). Two losses: ``linear``
(the same objective for all) and ``huber`` (the in-house loss acts
on a corner's 2-D residual norm; scipy's ``loss='huber'`` on each coordinate by itself, a different
objective, so only the errors against the truth compare; a Ceres loss acts on a whole residual
block, here all of a camera's corners of one board pose, so Ceres runs ``linear`` only).

    .venv/bin/python benchmarks/bench_lsq_core.py [--sizes 2 5 20] [--seeds 3]

Columns: ``iter / nfev``: the in-house LM's iterations / the peer's function evaluations
(scipy) or iterations (Ceres) per seed (``not converged``: scipy stopped at MAX_NFEV).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.bundle import BundleOptions
from hybrid_handeye.calibrate.bundle.initialise import initialise
from hybrid_handeye.calibrate.bundle.problem import Problem
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.support
from tests.support.synthetic import simulate  # noqa: E402

MAX_NFEV = 100  # a peer's evaluations / iterations at the most (the in-house solve needs < 20 here)
# every solver stops when an iteration lowers the cost by less than this fraction (the in-house LM's rule)
FTOL = 1e-10


def _setup(groups: int, seed: int, loss: str):
    ds, truth = simulate(n_groups=groups, per_group=10, noise_px=0.3, rng=seed)
    opts = BundleOptions(loss=loss)
    _, P = object_points(ds.board)
    usable = np.array([v.count >= opts.min_corners for v in ds.views])
    intr = {n: c.intrinsics for n, c in ds.cameras.items()}
    init = initialise(ds, opts, usable, intr, P, {}, [])
    active = usable & init.view_ok
    return ds, truth, opts, P, active, init


def _errors(state, truth) -> dict[str, tuple[float, float]]:
    return {n: tf.pose_error(T, truth.cameras[n]) for n, T in state.cams.items()}


def in_house(ds, opts, P, active, init, scale=1.0):
    t0 = time.perf_counter()
    prob = Problem(ds, opts, active, init.copy_state(), P, scale)
    info = prob.solve(opts.max_iterations)
    dt = time.perf_counter() - t0
    return prob, prob.state, prob.cost(prob.state), dt, info.iterations


def scipy_trf(ds, opts, P, active, init, scale=1.0):
    t0 = time.perf_counter()
    st0 = init.copy_state()
    prob = Problem(ds, opts, active, st0, P, scale)
    n_pose = len(prob.cam_names) + len(prob.board_keys)
    pose_off = [prob.cam_off[n] for n in prob.cam_names] + [prob.board_off[k] for k in prob.board_keys]
    rows_i, cols_i = [], []
    for rows, cols, _ in prob.blocks:
        r2 = np.stack([2 * rows, 2 * rows + 1], axis=1).reshape(-1)  # _block_jacobian's row order
        rows_i.append(np.repeat(r2, len(cols)))
        cols_i.append(np.tile(cols, len(r2)))
    rows_i, cols_i = np.concatenate(rows_i), np.concatenate(cols_i)

    def fun(x):
        return prob.residuals(prob.apply(st0, x)).reshape(-1)

    def jac(x):
        st = prob.apply(st0, x)
        _, parts = prob.jacobian(st)
        vals = [prob._block_jacobian(parts, rows, c).reshape(-1) for rows, cols, c in prob.blocks]
        J = sp.csr_matrix((np.concatenate(vals), (rows_i, cols_i)), shape=(2 * prob.M, prob.n_params))
        # d(perturbation at st) / dx: the left Jacobian of SO(3) on each pose's rotation part
        D = sp.lil_matrix((prob.n_params, prob.n_params))
        D.setdiag(1.0)
        for o in pose_off[:n_pose]:
            D[o + 3:o + 6, o + 3:o + 6] = tf.left_jacobian_so3(x[o + 3:o + 6])
        return J @ D.tocsr()

    loss = "linear" if opts.loss == "linear" else opts.loss
    res = least_squares(fun, np.zeros(prob.n_params), jac=jac, method="trf", x_scale="jac", loss=loss,
                        f_scale=scale, max_nfev=MAX_NFEV, ftol=FTOL, xtol=1e-12, gtol=1e-12)
    dt = time.perf_counter() - t0
    st = prob.apply(st0, res.x)
    return prob, st, prob.cost(st), dt, f"{res.nfev}" + ("" if res.status > 0 else " (not converged)")


def ceres(ds, opts, P, active, init, scale=1.0):
    """The same problem in Ceres (pyceres, when installed): one residual block per (camera, board)
    block of observations, a Python cost function with the analytic Jacobian, DENSE_SCHUR."""
    import pyceres

    t0 = time.perf_counter()
    st0 = init.copy_state()
    full = Problem(ds, opts, active, st0, P, scale)
    views = ds.views
    tool = opts.board_mount == "tool"
    params = {("cam", n): np.zeros(6) for n in full.cam_names}
    params.update({("board", k): np.zeros(6) for k in full.board_keys})

    class Block(pyceres.CostFunction):
        def __init__(self, sub):
            super().__init__()
            self.sub = sub
            self.set_num_residuals(2 * sub.M)
            self.set_parameter_block_sizes([6, 6])

        def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 (the name Ceres calls)
            x = np.concatenate([parameters[0], parameters[1]])
            st = self.sub.apply(self.sub_st0, x)
            if jacobians is None:
                residuals[:] = self.sub.residuals(st).reshape(-1)
                return True
            r, parts = self.sub.jacobian(st)
            residuals[:] = r.reshape(-1)
            for k, o in enumerate((0, 6)):
                J = np.concatenate([parts[k][:, :, :3],
                                    parts[k][:, :, 3:] @ tf.left_jacobian_so3(x[o + 3:o + 6])], axis=2)
                if jacobians[k] is not None:
                    jacobians[k][:] = J.reshape(-1)
            return True

    problem = pyceres.Problem()
    keep = []
    for n in full.cam_names:
        for k in full.board_keys:
            sel = np.array([a and v.camera == n and (tool or v.group == k) for v, a in zip(views, active)])
            if not sel.any():
                continue
            sub = Problem(ds, opts, sel, st0, P, scale)
            cost = Block(sub)
            cost.sub_st0 = st0
            keep.append(cost)
            problem.add_residual_block(cost, None, [params[("cam", n)], params[("board", k)]])
    so = pyceres.SolverOptions()
    so.linear_solver_type = pyceres.LinearSolverType.DENSE_SCHUR
    so.max_num_iterations = MAX_NFEV
    so.num_threads = 1
    so.function_tolerance = FTOL
    so.parameter_tolerance = 1e-12
    so.gradient_tolerance = 1e-12
    so.minimizer_progress_to_stdout = False
    summary = pyceres.SolverSummary()
    pyceres.solve(so, problem, summary)
    dt = time.perf_counter() - t0
    x = np.zeros(full.n_params)
    for n in full.cam_names:
        x[full.cam_off[n]:full.cam_off[n] + 6] = params[("cam", n)]
    for k in full.board_keys:
        x[full.board_off[k]:full.board_off[k] + 6] = params[("board", k)]
    st = full.apply(st0, x)
    return full, st, full.cost(st), dt, f"{summary.num_successful_steps + summary.num_unsuccessful_steps}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[2, 5], help="groups of 10 views (default 2 5)")
    p.add_argument("--seeds", type=int, default=3)
    a = p.parse_args(argv)
    hdr = ("peer", "loss", "groups", "cost in-house", "cost ratio", "t err ratio", "r err ratio", "in-house s",
           "peer s",
           "time ratio", "iter / nfev")
    rows = []
    try:
        import pyceres  # noqa: F401
        peers = [("scipy trf", scipy_trf), ("ceres", ceres)]
    except ImportError:
        print("(pyceres is not installed: no Ceres rows)")
        peers = [("scipy trf", scipy_trf)]
    for loss, (peer, run) in [(loss, pr) for loss in ("linear", "huber") for pr in peers]:
        if peer == "ceres" and loss != "linear":
            continue  # a Ceres loss acts on a whole residual block (here: many corners), not on one corner
        for g in a.sizes:
            acc = {"cost": [], "c_ratio": [], "t": [], "r": [], "th": [], "ts": [], "it": []}
            for seed in range(a.seeds):
                ds, truth, opts, P, active, init = _setup(g, 300 + seed, loss)
                _, st_h, c_h, t_h, it_h = in_house(ds, opts, P, active, init)
                _, st_s, c_s, t_s, it_s = run(ds, opts, P, active, init)
                e_h, e_s = _errors(st_h, truth), _errors(st_s, truth)
                acc["cost"].append(c_h)
                acc["c_ratio"].append(c_s / c_h)
                for n in e_h:
                    acc["r"].append((e_s[n][0], e_h[n][0]))
                    acc["t"].append((e_s[n][1], e_h[n][1]))
                acc["th"].append(t_h)
                acc["ts"].append(t_s)
                acc["it"].append(f"{it_h}/{it_s}")

            def rms_ratio(pairs):
                s, h = np.array(pairs).T
                return float(np.sqrt(np.mean(s ** 2) / np.mean(h ** 2)))

            th, ts = float(np.median(acc["th"])), float(np.median(acc["ts"]))
            rows.append((peer, loss, g, f"{np.median(acc['cost']):.4f}", f"{np.max(acc['c_ratio']):.8f}",
                         f"{rms_ratio(acc['t']):.4f}", f"{rms_ratio(acc['r']):.4f}", f"{th:.3f}", f"{ts:.3f}",
                         f"{ts / th:.2f}", " ".join(acc["it"])))
    print(f"\nin-house LM + Schur vs scipy least_squares trf (sparse, x_scale='jac') and Ceres; wrist + fixed camera, "
          f"groups x 10 views, 0.3 px noise, {a.seeds} seeds; ratios peer / in-house (cost: worst seed; "
          "errors: RMS over seeds and cameras; time: medians)")
    widths = [max(len(str(x)) for x in col) for col in zip(hdr, *rows)]
    for r in (hdr, tuple("-" * w for w in widths), *rows):
        print("  " + "  ".join(str(x).ljust(w) for x, w in zip(r, widths)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

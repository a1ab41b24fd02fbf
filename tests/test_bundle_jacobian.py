"""The bundle adjuster's analytic Jacobian (which also gives the covariance) against central
differences of its residuals, for every kind of unknown, with a 14-coefficient camera model."""

import numpy as np
import pytest
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.bundle import BundleOptions
from hybrid_handeye.calibrate.bundle.noise import NoiseLevels
from hybrid_handeye.calibrate.bundle.problem import Problem
from hybrid_handeye.calibrate.bundle.state import State
from hybrid_handeye.recordings.rig import CameraIntrinsics

from tests.support.synthetic import default_intrinsics, simulate


@pytest.mark.parametrize("eiv", [False, True], ids=["exact-arm", "arm-as-observation"])
@pytest.mark.parametrize("rig", [dict(wrist=1, fixed=1), dict(wrist=0, fixed=1, board_mount="tool")],
                         ids=["static", "tool"])
def test_analytic_jacobian_matches_finite_differences(rig, eiv):
    base = default_intrinsics()
    dist = np.array([-0.1, 0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005, 0.001, -0.001, 0.002, 0.0005,
                     0.01, -0.02])
    intr = CameraIntrinsics(size=base.size, K=base.K, dist=dist)
    ds, truth = simulate(n_groups=2, per_group=2, noise_px=0.5, rng=2, intrinsics=intr, **rig)
    ds.views = ds.views[:4]
    mount = rig.get("board_mount", "static")
    opts = BundleOptions(board_mount=mount, refine_intrinsics=True)
    boards = {"tool": truth.T_tcp_board} if mount == "tool" else dict(truth.T_base_board)
    st = State(dict(truth.cameras), boards, {n: c.intrinsics for n, c in ds.cameras.items()})
    _, P = object_points(ds.board)
    noise = NoiseLevels(0.5, 1e-3, 1e-3) if eiv else None
    prob = Problem(ds, opts, np.ones(len(ds.views), dtype=bool), st, P, noise=noise)
    rng = np.random.default_rng(3)
    for s, T in st.tcp.items():  # true arm poses off the reported ones (errors in variables)
        st.tcp[s] = T @ np.block([[np.eye(3), rng.normal(scale=0.01, size=(3, 1))], [np.zeros((1, 3)), 1.0]])
    assert len(st.tcp) == (len({v.sample for v in ds.views}) if eiv else 0)
    _, parts = prob.jacobian(st)
    J = np.zeros((2 * prob.M, prob.n_params))
    for rows, cols, c in prob.blocks:
        blk = prob._block_jacobian(parts, rows, c).reshape(len(rows), 2, -1)
        for k, row in enumerate(rows):
            J[2 * row:2 * row + 2, cols] = blk[k]
    num = np.zeros_like(J)
    for j in range(prob.n_params):
        h = 1e-6
        dx = np.zeros(prob.n_params)
        dx[j] = h
        num[:, j] = (prob.residuals(prob.apply(st, dx)) - prob.residuals(prob.apply(st, -dx))).reshape(-1) / (2 * h)
    scale = np.maximum(np.abs(num).max(axis=0), 1e-9)
    assert np.max(np.abs(J - num) / scale) < 1e-4
    assert prob.n_params == 6 * len(prob.cam_names) + 9 * len(prob.cam_names) + 6 * len(prob.board_keys) \
        + 6 * len(st.tcp)

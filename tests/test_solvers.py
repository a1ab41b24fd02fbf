"""Pose-level AXB = YC solvers: exactness, the paper's convergence, ML accuracy and uncertainty."""

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate import simulate as S
from hybrid_handeye.calibrate.solvers import METHODS, NoiseModel, solve, to_result


def _errors(sol, sim):
    ex, ey = tf.pose_error(sol.X, sim.X), tf.pose_error(sol.Y, sim.Y)
    return np.array([ex[0], ex[1], ey[0], ey[1]])


@pytest.fixture(scope="module")
def clean():
    return S.simulate_paper(5, noise=None, rng=11)


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_data_is_recovered_exactly(clean, method):
    guess = S.paper_initial_guess() if method == "paper" else None
    sol = solve(clean.data, method=method, initial_guess=guess)
    assert np.all(_errors(sol, clean) < 1e-9), _errors(sol, clean)
    assert sol.method == method and sol.samples_used == 50 and sol.warnings == []


def test_noise_free_single_group_solves_with_a_warning():
    sim = S.simulate_paper(1, noise=None, rng=5)
    for method in METHODS:
        sol = solve(sim.data, method=method)
        assert np.all(_errors(sol, sim) < 1e-9), (method, _errors(sol, sim))
        assert any("one board pose" in w for w in sol.warnings)


def test_paper_converges_from_table_one_guess():
    sim = S.simulate_paper(5, noise="medium", rng=4)
    X0, Y0 = S.paper_initial_guess()
    sol = solve(sim.data, method="paper", initial_guess=(X0, Y0))
    steps = [it["dr_norm_rad"] for it in sol.iterations]
    assert sol.converged and len(steps) >= 3
    assert steps[0] > 0.1  # Table I's guess is ~20 degrees off
    assert steps[-1] < 1e-10
    assert all(b < a for a, b in zip(steps[:-2], steps[1:-1]))  # monotone until the floor
    e = _errors(sol, sim)
    assert np.degrees(e[0]) < 0.2 and e[1] < 3e-3 and np.degrees(e[2]) < 0.2 and e[3] < 3e-3


def test_paper_from_a_bad_guess_reports_non_convergence():
    sim = S.simulate_paper(3, noise="medium", rng=4)
    X0, Y0 = S.paper_initial_guess()
    sol = solve(sim.data, method="paper", initial_guess=(X0, Y0), max_iterations=2)
    assert not sol.converged and any("not converged" in w for w in sol.warnings)


def test_auto_error_is_consistent_with_its_covariance():
    """Over several noisy trials the normalised squared error (6-dof chi-square per camera)
    averages ~6 when the reported covariance is right; a covariance 2x too small or too large
    fails the bounds."""
    chi = []
    for k in range(8):
        sim = S.simulate_paper(5, noise="high", rng=200 + k)
        sol = solve(sim.data)
        assert sol.covariance.shape == (12, 12)
        assert np.all(np.linalg.eigvalsh(sol.covariance) > 0)
        for T_est, T_true, o in ((sol.X, sim.X, 0), (sol.Y, sim.Y, 6)):
            d = np.concatenate([T_true[:3, 3] - T_est[:3, 3], tf.log_so3(T_true[:3, :3] @ T_est[:3, :3].T)])
            c2 = float(d @ np.linalg.solve(sol.covariance[o:o + 6, o:o + 6], d))
            assert c2 < 40.0  # a single 6-dof draw beyond ~5 sigma
            chi.append(c2)
    assert 3.0 < np.mean(chi) < 10.0, np.mean(chi)  # expectation 6; 16 draws
    # The estimated sensor noise matches the simulated one (0.2 deg per Euler angle, 2 mm).
    n = sol.noise
    assert 0.12 < np.degrees(n.sigma_rot_B) < 0.3 and 1.6e-3 < n.sigma_t_B < 2.4e-3
    assert 0.12 < np.degrees(n.sigma_rot_C) < 0.3 and 1.6e-3 < n.sigma_t_C < 2.4e-3
    assert sol.T_base_board.shape == (5, 4, 4)
    assert np.all([tf.pose_error(W, Wt)[1] < 5e-3 for W, Wt in zip(sol.T_base_board, sim.T_base_board)])


def test_auto_beats_paper_on_average():
    """40 fixed-seed trials at the paper's medium noise (8 geometries x 5 noise draws).

    Statistic: the RMS over trials of the four errors, each scaled by its Cramer-Rao size
    (0.045 deg, 0.52 mm, 0.047 deg, 0.60 mm), auto over paper. Over 25 independent seed sets of
    20 trials it was 0.85 +- 0.05 (max 0.95), so with 40 trials < 1 holds with overwhelming
    probability; each quantity alone stays below 1.15."""
    X0, Y0 = S.paper_initial_guess()
    scale = np.array([np.radians(0.045), 0.52e-3, np.radians(0.047), 0.60e-3])
    from hybrid_handeye.calibrate.posedata import PoseData

    ea, ep = [], []
    rng = np.random.default_rng(500)
    for k in range(8):  # 8 geometries x 5 noise draws
        sim = S.simulate_paper(5, noise=None, rng=500 + k)
        deg, mm = S.NOISE_LEVELS["medium"]
        for _ in range(5):
            d = PoseData(sim.data.A, S.add_paper_noise(sim.B_true, deg, mm, rng),
                         S.add_paper_noise(sim.C_true, deg, mm, rng), sim.data.groups)
            ea.append(_errors(solve(d), sim) / scale)
            ep.append(_errors(solve(d, method="paper", initial_guess=(X0, Y0)), sim) / scale)
    ea, ep = np.array(ea), np.array(ep)
    combined = np.sqrt(np.mean(np.sum(ea**2, axis=1)) / np.mean(np.sum(ep**2, axis=1)))
    assert combined < 1.0, combined
    per = np.sqrt(np.mean(ea**2, axis=0) / np.mean(ep**2, axis=0))
    assert np.all(per < 1.15), per


def test_known_euler_noise_model_and_given_sigmas():
    sim = S.simulate_paper(5, noise="high", rng=9)
    model = S.paper_noise_model("high")
    sol = solve(sim.data, noise=model)
    assert sol.noise == model
    e = _errors(sol, sim)
    sx, sy = sol.sigma("X"), sol.sigma("Y")
    assert np.degrees(e[0]) < 4 * sx[0] and e[1] * 1e3 < 4 * sx[1]
    assert np.degrees(e[2]) < 4 * sy[0] and e[3] * 1e3 < 4 * sy[1]
    # Sigmas 3x and 6x too large (no measurement reaches the robust threshold): the same estimate,
    # standard deviations in the ratio 2.
    def scaled(f):
        return NoiseModel(model.sigma_rot_B * f, model.sigma_t_B * f, model.sigma_rot_C * f, model.sigma_t_C * f,
                          euler_seq=model.euler_seq)

    s3, s6 = solve(sim.data, noise=scaled(3)), solve(sim.data, noise=scaled(6))
    assert np.allclose(s3.X, s6.X, atol=1e-9) and np.allclose(s3.Y, s6.Y, atol=1e-9)
    assert np.allclose(np.sqrt(np.diag(s6.covariance)), 2 * np.sqrt(np.diag(s3.covariance)), rtol=1e-6)
    assert np.allclose(s3.X, sol.X, atol=1e-4)
    # An isotropic model (no Euler structure) with the right size is nearly as good.
    iso = NoiseModel(model.sigma_rot_B, model.sigma_t_B, model.sigma_rot_C, model.sigma_t_C)
    e_iso = _errors(solve(sim.data, noise=iso), sim)
    assert np.degrees(e_iso[0]) < 4 * sx[0] and e_iso[3] * 1e3 < 4 * sy[1]


def test_robust_loss_resists_an_outlier():
    sim = S.simulate_paper(5, noise="medium", rng=21)
    d = sim.data
    B = d.B.copy()
    B[17] = tf.make_T(tf.exp_so3([0.0, 0.2, 0.0]), [0.03, 0.0, 0.0]) @ B[17]  # 11 degrees, 3 cm off
    from hybrid_handeye.calibrate.posedata import PoseData

    bad = PoseData(d.A, B, d.C, d.groups)
    sol = solve(bad)
    ref = solve(d)
    assert 17 in sol.outliers and any("down-weighted" in w for w in sol.warnings)
    e, e0 = _errors(sol, sim), _errors(ref, sim)
    assert np.degrees(e[0]) < np.degrees(e0[0]) + 0.03 and e[1] < e0[1] + 0.5e-3
    cf = _errors(solve(bad, method="closed-form"), sim)
    assert cf[1] > e[1]  # the unweighted closed form is pulled by the outlier


def test_two_step_opencv_methods(clean):
    for hm in ("park", "horaud", "daniilidis", "andreff"):
        sol = solve(clean.data, method="two-step", handeye_method=hm)
        assert np.all(_errors(sol, clean) < 1e-9), hm


def test_to_result_carries_sigma_and_logs(clean, tmp_path):
    from hybrid_handeye.calibrate.result import read_calibration_yaml, write_calibration_yaml

    sim = S.simulate_paper(3, noise="medium", rng=3)
    sol = solve(sim.data)
    res = to_result(sol)
    assert set(res.cameras) == {"wrist", "fixed"}
    assert res.cameras["wrist"].parent == "tcp" and res.cameras["fixed"].parent == "base"
    assert np.isclose(res.cameras["wrist"].sigma_rotation_deg, sol.sigma("X")[0])
    path = write_calibration_yaml(res, tmp_path)
    back = read_calibration_yaml(path)
    assert np.allclose(back.T("wrist"), sol.X) and np.allclose(back.T("fixed"), sol.Y)
    assert back.method == "ml" and back.samples_used == 30


def test_arm_rotating_only_between_groups_is_solvable_but_not_by_two_step():
    """Inside each group the arm only translates; across groups its rotation changes. A X = Y C B^-1
    still fixes X and Y (only the two-step baseline, which needs rotation inside a group, fails)."""
    from hybrid_handeye.calibrate.errors import DegenerateDataError
    from hybrid_handeye.calibrate.posedata import PoseData

    sim = S.simulate_paper(4, noise=None, rng=6)
    g = sim.data.groups
    A = sim.data.A.copy()
    for j in range(4):
        A[g == j, :3, :3] = A[np.flatnonzero(g == j)[0], :3, :3]
    W = sim.T_base_board[g]
    data = PoseData(A, tf.inv_T(sim.X)[None] @ tf.inv_T(A) @ W, tf.inv_T(sim.Y)[None] @ W, g)
    for method in ("auto", "closed-form", "paper"):
        sol = solve(data, method=method)
        assert np.all(_errors(sol, sim) < 1e-9), (method, _errors(sol, sim))
    with pytest.raises(DegenerateDataError, match="inside a group"):
        solve(data, method="two-step")


def test_group_labels_need_not_be_contiguous():
    from hybrid_handeye.calibrate.posedata import PoseData

    sim = S.simulate_paper(3, noise="low", rng=31)
    d = sim.data
    labels = np.array([7, 2, 40])[d.groups]
    sol = solve(PoseData(d.A, d.B, d.C, labels))
    assert list(sol.group_labels) == [2, 7, 40]
    for lab, T in zip(sol.group_labels, sol.T_base_board):
        true = sim.T_base_board[{7: 0, 2: 1, 40: 2}[int(lab)]]
        assert tf.pose_error(T, true)[1] < 1e-3


def test_cramer_rao_bound_matches_the_reported_covariance_with_known_noise():
    from hybrid_handeye.calibrate.solvers.ml import cramer_rao_covariance

    sim = S.simulate_paper(5, noise="medium", rng=41)
    model = S.paper_noise_model("medium")
    bound = cramer_rao_covariance(sim.data, sim.X, sim.Y, sim.T_base_board, model)
    sol = solve(sim.data, noise=model)
    # Evaluated at the estimate rather than the truth, the information barely changes.
    assert np.allclose(np.diag(sol.covariance), np.diag(bound), rtol=0.05)


def test_weak_data_warnings():
    from hybrid_handeye.calibrate.posedata import PoseData

    sim = S.simulate_paper(4, noise=None, rng=13)
    d = sim.data
    keep = np.concatenate([np.flatnonzero(d.groups < 3), [np.flatnonzero(d.groups == 3)[0]]])
    sol = solve(d.subset(keep))
    assert any("single sample" in w and "[3]" in w for w in sol.warnings)
    assert np.all(_errors(sol, sim) < 1e-9)
    few = solve(PoseData(d.A[:6], d.B[:6], d.C[:6], d.groups[:6]))
    assert any("few samples (6)" in w for w in few.warnings)


def test_weakly_determined_result_is_flagged():
    sim = S.simulate_paper(1, per_group=5, noise=(1.0, 10.0), rng=3)
    sol = solve(sim.data)
    assert any("weakly determined" in w for w in sol.warnings), sol.warnings
    good = solve(S.simulate_paper(5, noise="medium", rng=3).data)
    assert not any("weakly determined" in w for w in good.warnings)

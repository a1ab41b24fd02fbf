"""The reported 1-sigma inflated to the jackknife's where it is significantly larger than the
model's: the chi-square test's false-alarm rate, and a simulated arm whose error is
pose-dependent (shared by the samples of a workspace region) where the model's sigma is too
small and the inflated one covers the error against the truth."""

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import bundle_adjust
from hybrid_handeye.calibrate.bundle.empirical import ALPHA, inflate, inflation_factors

from tests.support.robot_error import offset_tcp_per_group
from tests.support.synthetic import simulate


def _draws(S_true, K, n, rng):
    """``n`` jackknife-like covariances: Wishart(K - 1, S_true) / (K - 1)."""
    z = rng.standard_normal((n, K - 1, 6)) @ np.linalg.cholesky(S_true).T
    return np.einsum("nki,nkj->nij", z, z) / (K - 1)


def _block_diag(lam):
    S = np.zeros((6, 6))
    S[:3, :3] = np.diag(lam)
    S[3:, 3:] = np.diag(lam)
    return S


def test_inflation_test_fires_at_its_false_alarm_rate_and_estimates_the_factor():
    rng = np.random.default_rng(0)
    K = 8
    # one dominant direction: about K - 1 degrees of freedom, not 3 (K - 1) (Satterthwaite)
    S = _block_diag([1.0, 1e-4, 1e-4])
    fired = [inflation_factors(J, S, K)["translation"]["factor"] > 1 for J in _draws(S, K, 1500, rng)]
    # binomial 1-sigma at 1500 draws: 0.006
    assert abs(np.mean(fired) - ALPHA) < 0.025, np.mean(fired)
    # the model 4x too small in variance: mostly detected, the factor the trace ratio (about 4)
    out = [inflation_factors(J, S, K) for J in _draws(4 * S, K, 400, rng)]
    t = np.array([o["translation"]["factor"] for o in out])
    assert np.mean(t > 1) > 0.75
    assert 3.4 < np.mean([o["translation"]["ratio"] for o in out]) < 4.6
    assert np.all((t == 1) | (t == [o["translation"]["ratio"] for o in out]))
    # inflate scales each block's variance by its factor and keeps the cross terms consistent
    C = _draws(_block_diag([1.0, 0.5, 0.2]), 20, 1, rng)[0]
    f = {"translation": {"factor": 4.0}, "rotation": {"factor": 1.0}}
    Ci = inflate(C, f)
    assert np.allclose(Ci[:3, :3], 4 * C[:3, :3]) and np.allclose(Ci[3:, 3:], C[3:, 3:])
    assert np.allclose(Ci[:3, 3:], 2 * C[:3, 3:])


def _sig(c):
    return np.sqrt(np.trace(c[:3, :3])), np.sqrt(np.trace(c[3:, 3:]))


@pytest.fixture(scope="module")
def correlated_arm():
    """Three wrist-camera rigs (6 groups x 8 samples) whose arm reports every sample of a group with
    the same tool-frame error (0.5 mm, 0.05 deg per axis): the model takes them as independent."""
    out = []
    for seed in range(3):
        ds, truth = simulate(fixed=0, n_groups=6, per_group=8, noise_px=0.3, rng=seed)
        ds = offset_tcp_per_group(ds, 0.5e-3, np.radians(0.05), rng=seed + 100)
        out.append((bundle_adjust(ds, check_intrinsics=False), truth, ds))
    return out


def test_inflated_sigma_covers_a_pose_dependent_arm_error(correlated_arm):
    z_model, z_rep = [], []
    for res, truth, ds in correlated_arm:
        rot, tr = tf.pose_error(res.cameras["wrist"], truth.cameras["wrist"])
        m, c = _sig(res.model_covariance["wrist"]), _sig(res.covariance["wrist"])
        z_model += [tr / m[0], rot / m[1]]
        z_rep += [tr / c[0], rot / c[1]]
        f = res.sigma_inflation["wrist"]
        # where the test fired the reported block is the jackknife's (trace), elsewhere the model's
        cal = res.to_calibration_result(ds)
        emp, extra = res.empirical_sigma["wrist"], cal.cameras["wrist"].extra
        for (name, fb), sig_rep, sig_model, sig_emp in zip(
                f.items(), c, m, (emp["translation_mm"] * 1e-3, np.radians(emp["rotation_deg"]))):
            assert np.isclose(sig_rep, sig_emp if fb["factor"] > 1 else sig_model, rtol=1e-6), (name, fb)
        assert np.isclose(extra["sigma_model"]["translation_mm"], m[0] * 1e3)
        # calibration.yaml's one factor per quantity is the reported 1-sigma over the model's; the test's
        # variance factor (on the part of the model a jackknife sees) is kept beside it
        for q, k in (("translation", 0), ("rotation", 1)):
            assert np.isclose(extra["sigma_inflation"][q]["factor"], c[k] / m[k], rtol=1e-9)
            assert extra["sigma_inflation"][q]["test"]["variance_factor"] == f[q]["factor"]
        if any(fb["factor"] > 1 for fb in f.values()):
            assert any("inflated" in w and "pose-dependent" in w and "sigma_model" in w for w in res.warnings)
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    # the model's sigma misses the correlated error (an honest sigma gives an RMS of about 1) ...
    assert rms(z_model) > 2.2, z_model
    # ... the inflated one covers it (no inflation, or half the factor, fails this; the trace check
    # above pins the factor itself)
    assert 0.6 < rms(z_rep) < 1.7, z_rep


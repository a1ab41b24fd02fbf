"""The scale of the kinematic prior estimated from the data (calibrate/bundle/kinematic_scale.py):
the variance component in a linear Gaussian model, then in the image-level solve against
simulated arms whose stated accuracy is wrong by about 3x either way."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import bundle_adjust
from hybrid_handeye.calibrate.bundle import kinematic_scale as ks
from hybrid_handeye.calibrate.bundle.kinematic import KinematicAccuracy, arm_model

from tests.support.synthetic import simulate

# ------------------------------------------------------------------------------- a linear Gaussian model
M, N_GAUGE = 24, 8
SIG0 = np.repeat([2e-4, 2e-4, np.radians(0.01), np.radians(0.02)], 6)


def _linear_model(seed: int = 0) -> np.ndarray:
    """The data's information on 24 corrections: 8 gauge directions (none), the rest from a
    third of the stated prior's up to 100x it, in random directions."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(M, M)))
    lam = np.r_[np.zeros(N_GAUGE), np.geomspace(0.3, 100.0, M - N_GAUGE)]
    return (Q @ np.diag(lam) @ Q.T) / np.outer(SIG0, SIG0)


def _fixed_point(info: np.ndarray, k_true: float, rng, rounds: int = 80) -> float:
    """Draw corrections from the prior ``k_true`` x the stated and data on them, then iterate the
    estimate with the posterior mean, as the solve's rounds do."""
    w, V = np.linalg.eigh(info)
    d_true = k_true * SIG0 * rng.normal(size=M)
    b = info @ d_true + V @ (np.sqrt(np.maximum(w, 0.0)) * rng.normal(size=M))  # the normal equations' side
    k = 1.0
    for _ in range(rounds):
        sigma = k * SIG0
        d = np.linalg.solve(info + np.diag(1.0 / sigma ** 2), b)
        new = float(np.clip(ks.scale_basis(d, sigma, info, k).k, *ks.SCALE_BOUNDS))
        if abs(new - k) < 1e-7 * k:
            break
        k = new
    return k


@pytest.mark.parametrize("k_true", [3.0, 1.0])
def test_variance_component_is_unbiased_and_ignores_the_gauge(k_true):
    info, rng = _linear_model(), np.random.default_rng(int(k_true * 10))
    k2 = np.array([_fixed_point(info, k_true, rng) for _ in range(150)]) ** 2 / k_true ** 2
    # E k^2 = k_true^2; the mean of 150 draws is good to about +-4 % here (1 sigma). Counting the 8
    # gauge directions in the redundancy gives 0.6 / 0.35, dividing by the 16 others 0.95 / 0.8
    assert 0.87 < k2.mean() < 1.13, k2.mean()
    basis = ks.scale_basis(np.zeros(M), SIG0, info, 1.0)
    assert basis.n == M - N_GAUGE and basis.m == M
    lam = np.geomspace(0.3, 100.0, M - N_GAUGE)
    assert basis.redundancy == pytest.approx(np.sum(lam / (1 + lam)), rel=1e-6)


def test_weak_data_keep_the_stated_prior_and_bound_the_scale_from_below():
    info = _linear_model()
    weak = ks.scale_basis(SIG0, SIG0, info * 1e-5, 1.0)  # even 10x the prior leaves ~0.5 dof
    assert weak.k is None and weak.redundancy < 0.1
    entry, warning = ks.scale_summary(weak, 1.0, True)
    assert entry["factor"] == 1.0 and not entry["estimated"] and "cannot tell" in entry["why"] and warning is None
    # corrections at zero ask for the smallest scale: it stops where the redundancy falls to MIN_REDUNDANCY
    mid = ks.scale_basis(np.zeros(M), SIG0, info * 0.05, 1.0)
    x = mid.floor ** 2 * np.linalg.eigvalsh(info * 0.05 * np.outer(SIG0, SIG0))[N_GAUGE:]
    assert mid.floor > ks.SCALE_BOUNDS[0] and mid.k == mid.floor
    assert ks.MIN_REDUNDANCY <= np.sum(x / (1 + x)) < 1.05 * ks.MIN_REDUNDANCY


# ------------------------------------------------------------------------------- the image-level solve
DRAWS = 3


def _k_true(ds, truth) -> float:
    """The arm's DH error over the stated (default) accuracy, RMS over the 24 parameters."""
    m = arm_model(ds)[0]
    true = np.array([truth.arm.a, truth.arm.d, truth.arm.alpha, truth.arm.theta0]).ravel() - \
        np.array([m.params.a, m.params.d, m.params.alpha, m.params.theta0]).ravel()
    return float(np.sqrt(np.mean((true[m.index] / m.sigma) ** 2)))


def _stated(ds, truth, wrong_by: float) -> KinematicAccuracy:
    """A stated accuracy ``wrong_by`` x tighter than the arm's (below 1: looser)."""
    s = _k_true(ds, truth) / wrong_by
    d = KinematicAccuracy()
    return KinematicAccuracy(link_mm=d.link_mm * s, twist_deg=d.twist_deg * s, joint_zero_deg=d.joint_zero_deg * s)


def _err_sig(res, truth) -> list[tuple[float, float]]:
    return [(tf.pose_error(res.cameras[n], truth.cameras[n])[1] * 1e3,
             float(np.sqrt(np.trace(res.covariance[n][:3, :3])) * 1e3)) for n in res.cameras]


@pytest.fixture(scope="module")
def draws():
    """Per draw of the arm: solves with the stated accuracy 3x too tight and 3.3x too loose, the
    scale estimated (the first draw only for the loose one: the estimate does not depend on it)
    and held at 1."""
    out = []
    for d in range(DRAWS):
        ds, truth = simulate(wrist=1, fixed=1, n_groups=4, per_group=8, noise_px=0.3, rng=1, noise_rng=10 + d,
                             robot_error_mm=0.6, robot_rng=20 + d)
        row = {"truth": truth, "dataset": ds}
        for wrong_by in (3.0, 0.3):
            acc = _stated(ds, truth, wrong_by)
            if d == 0 or wrong_by == 3.0:
                row[("est", wrong_by)] = bundle_adjust(ds, kinematics="estimate", kinematic_accuracy=acc,
                                                       empirical_sigma=False)
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(ks, "MIN_REDUNDANCY", np.inf)  # the data never tell: k held at 1
                row[("fixed", wrong_by)] = bundle_adjust(ds, kinematics="estimate", kinematic_accuracy=acc,
                                                         empirical_sigma=False)
        out.append(row)
    return out


def test_scale_found_from_the_data(draws):
    first = draws[0]
    tight, loose = first[("est", 3.0)].kinematics, first[("est", 0.3)].kinematics
    k_hi, k_lo = tight["prior_scale"]["factor"], loose["prior_scale"]["factor"]
    # k's 1-sigma is about k / sqrt(2 r) (r about 12 here: 20 %), and over the 16 directions the
    # data inform it differs from the 24 parameters' RMS by some 20 % more: 3 -> above 1.8, 0.3 -> below 0.7
    assert k_hi > 1.8 and k_lo < 0.7, (k_hi, k_lo)
    # a scale of the prior: the stated accuracy 10x apart gives the same arm, within the rounds' tolerance
    assert k_hi / k_lo == pytest.approx(10.0, rel=0.08)
    for kin, word in ((tight, "less"), (loose, "more")):
        scale = kin["prior_scale"]
        assert scale["estimated"] and scale["of"] == 24 and 8 <= scale["parameters"] < 24
        assert 5.0 < scale["redundancy"] < scale["parameters"] and 0 < scale["sigma"] < 0.5 * scale["factor"]
        assert "robot.kinematic_accuracy" in kin["warning"] and f"{word} accurate than stated" in kin["warning"]
    assert first[("fixed", 3.0)].kinematics["prior_scale"]["factor"] == 1.0
    assert not first[("fixed", 3.0)].kinematics["prior_scale"]["estimated"]
    for n, (e_hi, s_hi) in zip(first[("est", 3.0)].cameras, _err_sig(first[("est", 3.0)], first["truth"])):
        e_lo, s_lo = _err_sig(first[("est", 0.3)], first["truth"])[list(first[("est", 0.3)].cameras).index(n)]
        assert s_hi == pytest.approx(s_lo, rel=0.05) and e_hi == pytest.approx(e_lo, abs=0.02)


def test_sigma_over_error_closer_to_one_than_with_the_stated_prior(draws):
    def ratio(key):
        v = np.array([p for row in draws if key in row for p in _err_sig(row[key], row["truth"])])
        return float(np.sqrt(np.mean(v[:, 1] ** 2) / np.mean(v[:, 0] ** 2))), float(np.sqrt(np.mean(v[:, 0] ** 2)))

    est, est_err = ratio(("est", 3.0))  # the estimate does not depend on the stated accuracy
    tight, tight_err = ratio(("fixed", 3.0))
    loose, _ = ratio(("fixed", 0.3))
    assert tight < 0.8 and loose > 3.5  # the stated prior: under-covers a worse arm, over-covers a better one
    # over both mis-statements the estimated prior's sigma / error is nearer 1 (geometric distance)
    assert abs(np.log(est)) < 0.8 * 0.5 * (abs(np.log(tight)) + abs(np.log(loose))), (est, tight, loose)
    assert abs(np.log(est)) < 0.6 * abs(np.log(loose))
    # and the correction is better with the prior scaled to the arm than held 3x too tight
    assert est_err < 0.85 * tight_err, (est_err, tight_err)


def test_result_and_summary_carry_the_scale(draws):
    from pathlib import Path

    from hybrid_handeye.calibrate.calibrate_cmd import summary

    first = draws[0]
    res = first[("est", 3.0)].to_calibration_result(first["dataset"])
    scale = res.extra["robot_kinematics"]["prior_scale"]
    assert scale["factor"] == first[("est", 3.0)].kinematics["prior_scale"]["factor"]
    text = summary(res, Path("calibration.yaml"))
    assert f"prior {scale['factor']:.2f}x robot.kinematic_accuracy" in text
    assert "warning: the arm's kinematic error is about" in text

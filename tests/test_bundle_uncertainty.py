"""The reported 1-sigma of the image-level solution matches the observed error spread over
repeated noisy trials of the same geometry (synthetic corner observations, no rendering)."""

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import bundle_adjust

from tests.support.synthetic import simulate

TRIALS = 60
# the model's sigma is under test: no jackknife beside it, no intrinsics check (each costs extra solves)
MODEL_ONLY = dict(empirical_sigma=False, check_intrinsics=False)


@pytest.mark.parametrize("rig", [
    dict(wrist=1, fixed=1, n_groups=3, per_group=6),
    dict(wrist=0, fixed=1, n_groups=2, per_group=10, board_mount="tool"),
], ids=["hybrid", "fixed-board-on-tool"])
def test_reported_sigma_matches_monte_carlo_spread(rig):
    errs, covs = {}, {}
    for k in range(TRIALS):
        ds, truth = simulate(rng=5, noise_rng=1000 + k, noise_px=0.3, **rig)
        res = bundle_adjust(ds, board_mount=rig.get("board_mount", "static"), **MODEL_ONLY)
        for n, T in res.cameras.items():
            # the covariance's parametrisation: t = t_est + dt, R = exp(dphi) R_est
            dt = truth.cameras[n][:3, 3] - T[:3, 3]
            dphi = tf.log_so3(truth.cameras[n][:3, :3] @ T[:3, :3].T)
            errs.setdefault(n, []).append(np.r_[dt, dphi])
            covs.setdefault(n, []).append(res.covariance[n])
            # the scalar sigmas of the result file are the same numbers
            cr = res.to_calibration_result(ds).cameras[n]
            assert cr.sigma_translation_mm == pytest.approx(np.sqrt(np.trace(res.covariance[n][:3, :3])) * 1e3)
    for n in errs:
        E, C = np.array(errs[n]), np.mean(covs[n], axis=0)
        observed_t = np.sqrt(np.mean(np.sum(E[:, :3] ** 2, axis=1)))
        observed_r = np.sqrt(np.mean(np.sum(E[:, 3:] ** 2, axis=1)))
        assert observed_t / np.sqrt(np.trace(C[:3, :3])) == pytest.approx(1.0, abs=0.2), n
        assert observed_r / np.sqrt(np.trace(C[3:, 3:])) == pytest.approx(1.0, abs=0.2), n
        # per axis too (the full covariance, not only its trace): normalised errors ~ unit variance
        z = E / np.sqrt(np.diag(C))
        assert np.all(np.abs(np.sqrt(np.mean(z ** 2, axis=0)) - 1.0) < 0.35), (n, np.sqrt(np.mean(z ** 2, axis=0)))


def _fixed_views_repeat_one_frame(ds):
    """Every fixed view of a group carries the first one's corners (identical frames of a static
    board: the detector's error repeats exactly)."""
    import copy

    ds = copy.deepcopy(ds)
    first = {}
    for v in ds.views:
        if v.camera == "fixed":
            f = first.setdefault(v.group, v)
            v.corner_ids, v.corners_px = f.corner_ids.copy(), f.corners_px.copy()
    return ds


def test_repeated_frames_of_a_fixed_camera_count_once():
    """n identical fixed-camera frames per group hold one frame's information: the fixed camera's
    sigma equals that of the same data with one fixed view per group, not 1/sqrt(n) of it."""
    ds, _ = simulate(rng=5, noise_rng=7, noise_px=0.3, n_groups=3, per_group=6)
    dup = _fixed_views_repeat_one_frame(ds)
    one = _fixed_views_repeat_one_frame(ds)
    seen = set()
    one.views = [v for v in one.views if v.camera != "fixed" or not (v.group in seen or seen.add(v.group))]
    r_dup, r_one, r_ind = (bundle_adjust(d, **MODEL_ONLY) for d in (dup, one, ds))
    assert r_dup.convergence.repeat_correlation["fixed"] > 0.95
    assert r_ind.convergence.repeat_correlation["fixed"] < 0.2  # independent noise: no correction
    s = {k: np.sqrt(np.trace(r.covariance["fixed"][:3, :3])) for k, r in (("dup", r_dup), ("one", r_one))}
    assert s["dup"] == pytest.approx(s["one"], rel=0.15), s
    r, t = tf.pose_error(r_dup.cameras["fixed"], r_one.cameras["fixed"])
    assert t < 0.2 * s["one"]  # the same answer: copies add no information


def test_sigma_matches_spread_when_a_fixed_cameras_errors_repeat_within_groups():
    """Fixed-camera corner errors half shared by a group's frames (a detector's per-image bias),
    half fresh per frame: the estimated correlation is ~0.5 and the fixed camera's sigma still
    matches the Monte Carlo spread of its error."""
    import copy

    base, truth = simulate(rng=5, noise_px=0.0, n_groups=3, per_group=5)
    errs, var, rho = [], [], []
    for k in range(24):
        rng = np.random.default_rng(100 + k)
        ds = copy.deepcopy(base)
        shared = {}
        for v in ds.views:
            if v.camera == "fixed":
                c = shared.setdefault(v.group, rng.normal(scale=0.2, size=v.corners_px.shape))
                v.corners_px = v.corners_px + c + rng.normal(scale=0.2, size=c.shape)
            else:
                v.corners_px = v.corners_px + rng.normal(scale=0.28, size=v.corners_px.shape)
        res = bundle_adjust(ds, **MODEL_ONLY)
        errs.append(np.sum((truth.cameras["fixed"][:3, 3] - res.cameras["fixed"][:3, 3]) ** 2))
        var.append(np.trace(res.covariance["fixed"][:3, :3]))
        rho.append(res.convergence.repeat_correlation["fixed"])
    assert np.mean(rho) == pytest.approx(0.5, abs=0.1)
    assert np.sqrt(np.mean(errs) / np.mean(var)) == pytest.approx(1.0, abs=0.25)

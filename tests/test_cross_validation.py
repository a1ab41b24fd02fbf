"""The cross-validated prediction at no extra solve (calibrate/validation.py, cross_validated):
each jackknife solve predicts the views of the samples it left out, and those are samples that
solve never saw."""

import dataclasses

import numpy as np
import pytest
from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust
from hybrid_handeye.calibrate.pipeline import solve_image_level
from hybrid_handeye.calibrate.validation import Split, cross_validated, predict_held_out, subset

from tests.support.robot_error import perturb_tcp
from tests.support.synthetic import simulate


@pytest.fixture(scope="module")
def noisy_arm():
    ds, truth = simulate(n_groups=3, per_group=8, noise_px=0.3, rng=5)
    return perturb_tcp(ds, 0.4e-3, np.radians(0.04), rng=7)[0], truth


def test_the_folds_leave_out_every_sample_once_and_predict_only_those(noisy_arm):
    ds, _ = noisy_arm
    res = bundle_adjust(ds, BundleOptions())
    folds = res.jackknife_folds
    assert len(folds) >= 5
    held = [s for f in folds for s in f.held_out]
    assert sorted(held) == sorted(ds.samples)  # a partition: each sample left out by exactly one solve
    for f in folds:  # each fold's cameras differ from the full solve's: it was solved without its samples
        for n, T in f.cameras.items():
            assert not np.allclose(T, res.cameras[n], atol=1e-9)


def test_a_jackknife_fold_predicts_as_a_solve_from_scratch_without_its_samples(noisy_arm):
    """The warm-started jackknife solve is a real leave-out solve: a cold solve on the other samples
    predicts the left-out views within a few percent of it."""
    ds, _ = noisy_arm
    out = solve_image_level(ds, None, BundleOptions())
    res = bundle_adjust(ds, BundleOptions())
    fold = res.jackknife_folds[0]
    split = Split(training=frozenset(ds.samples) - fold.held_out, held_out=fold.held_out)
    cold = predict_held_out(ds, split, solve_image_level(subset(ds, split.training), None,
                                                         BundleOptions(empirical_sigma=False)),
                            fixed_through_wrist=False)  # as the folds predict (their board poses)
    one = cross_validated(ds, (fold,), out, res.cameras, units=len(res.jackknife_folds))
    for n, c in cold.cameras.items():
        assert one.cameras[n].views == c.views
        assert abs(one.cameras[n].rms_px / c.rms_px - 1) < 0.05, (n, one.cameras[n].rms_px, c.rms_px)


def test_the_cross_validated_prediction_is_reported_and_honest(noisy_arm):
    """In the result (calibration.yaml's ``cross_validation``): a prediction, so above the fit's own
    reprojection RMS, and about what the 1-sigma with the arm's noise predicts."""
    ds, _ = noisy_arm
    out = solve_image_level(ds, None, BundleOptions())
    cv = out.extra["cross_validation"]
    assert cv["folds"] >= 5 and cv["unpredicted_views"] == 0
    for n, c in cv["cameras"].items():
        fit = out.cameras[n].extra["reprojection_rms_px"]
        assert c["views"] == sum(v.camera == n for v in ds.views)
        if out.cameras[n].mount == "wrist":  # the arm's 0.4 mm error is in its prediction, not fitted away
            assert c["rms_px"] > 1.5 * fit, (n, c["rms_px"], fit)
        else:  # a fixed camera's view of the still board does not pass through the arm
            assert c["rms_px"] > 0.9 * fit, (n, c["rms_px"], fit)
        assert 0.6 < c["ratio"] < 1.6, (n, c)
    without = solve_image_level(ds, None, dataclasses.replace(BundleOptions(), empirical_sigma=False))
    assert "cross_validation" not in without.extra  # no jackknife, no folds: nothing claimed

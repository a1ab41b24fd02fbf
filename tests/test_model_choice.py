"""The arm's error model is chosen from the data by cross-validated prediction of held-out views
(calibrate/bundle/model_choice.py): the arm's poses exact where they are, errors in variables
where the arm reports its poses with an error the pixels see; the prediction is of samples the
fold's solve never saw."""

import dataclasses

import numpy as np
import pytest
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust
from hybrid_handeye.calibrate.bundle.model_choice import (
    CANDIDATES,
    choose,
    choose_model,
    cross_validate,
    folds_of,
    predicted_misfit,
)

from tests.support.robot_error import perturb_tcp
from tests.support.synthetic import simulate

OPTS = BundleOptions(empirical_sigma=False)


@pytest.fixture(scope="module")
def exact_arm():
    return simulate(n_groups=3, per_group=8, noise_px=0.3, rng=4)[0]


def test_folds_cover_every_sample_once_and_spread_each_group(exact_arm):
    folds = folds_of(exact_arm, 5)
    assert sorted(s for f in folds for s in f) == sorted(exact_arm.samples)
    for g in {g for g, _ in exact_arm.samples.values()}:
        members = {s for s, (gg, _) in exact_arm.samples.items() if gg == g}
        assert all(len(members - f) >= 2 for f in folds)  # every group keeps training samples in every fold


def test_the_prediction_is_of_samples_the_solve_never_saw(exact_arm):
    ds = exact_arm
    fold = folds_of(ds, 5)[0]
    train = dataclasses.replace(ds, views=[v for v in ds.views if v.sample not in fold],
                                samples={s: ds.samples[s] for s in ds.samples if s not in fold})
    res = bundle_adjust(train, OPTS)
    P = object_points(ds.board)[1]
    m = predicted_misfit(res, ds, fold, P)
    assert m and {ds.views[i].sample for i in m} == fold  # only held-out views, all of them
    assert 0.8 < np.mean(list(m.values())) / (2 * 0.3 ** 2) < 2.0  # about the corners' noise: a true prediction
    # a held-out sample reported 5 mm off: its wrist view is predicted that far off, the rest unchanged (the
    # training solve never saw it)
    s = min(fold)
    A = ds.samples[s][1].copy()
    A[:3, 3] += [0.005, 0, 0]
    bad = dataclasses.replace(ds, views=[dataclasses.replace(v, T_base_tcp=A) if v.sample == s else v
                                         for v in ds.views], samples={**ds.samples, s: (ds.samples[s][0], A)})
    m2 = predicted_misfit(res, bad, fold, P)
    hit = [i for i in m2 if bad.views[i].sample == s and bad.views[i].camera == "wrist"]
    assert hit and all(m2[i] > 100 * m[i] for i in hit) and all(m2[i] == m[i] for i in m2 if i not in hit)


def test_exact_arm_poses_choose_the_exact_model(exact_arm):
    c = choose_model(exact_arm, OPTS)
    assert c.chosen == "exact", c
    assert "fewest unknowns" in c.why and set(c.to_dict()["candidates"]) == set(CANDIDATES)


def test_an_arm_off_by_more_than_the_pixels_see_chooses_errors_in_variables(exact_arm):
    noisy, _ = perturb_tcp(exact_arm, 0.5e-3, np.radians(0.05), rng=5)
    c = choose_model(noisy, OPTS)
    assert c.chosen == "errors-in-variables", c
    exact, eiv = (next(s for s in c.scores if s.name == n) for n in ("exact", "errors-in-variables"))
    assert eiv.rms_px < exact.rms_px and exact.z_vs_chosen > 1.0


def test_the_rule_keeps_the_simpler_model_on_a_tie():
    same = {i: 0.1 + 0.01 * i for i in range(20)}
    c = choose({"exact": same, "errors-in-variables": dict(same)}, 5)
    assert c.chosen == "exact"
    better = {i: v * 0.5 for i, v in same.items()}
    assert choose({"exact": same, "errors-in-variables": better}, 5).chosen == "errors-in-variables"


def test_cross_validation_predicts_the_same_views_for_every_candidate(exact_arm):
    m = cross_validate(exact_arm, OPTS, k=3)
    assert set(m["exact"]) == set(m["errors-in-variables"]) and len(m["exact"]) >= 0.9 * len(exact_arm.views)


def _smooth_arm_error(ds, scale=0.01, tilt_deg=0.1):
    """The arm's reported poses off by a field smooth over the workspace (no per-sample noise): its
    motion 1 % too long about the workspace's centre and tilted about base x in proportion to y."""
    from hybrid_handeye import transforms as tf

    t = np.array([A[:3, 3] for _, A in ds.samples.values()])
    c = t.mean(axis=0)
    rep = {}
    for s, (_, A) in ds.samples.items():
        B = A.copy()
        B[:3, 3] = c + (1 + scale) * (A[:3, 3] - c)
        B[:3, :3] = tf.exp_so3(np.radians(tilt_deg) * np.array([(A[1, 3] - c[1]) / 0.2, 0, 0])) @ A[:3, :3]
        rep[s] = B
    return dataclasses.replace(ds, views=[dataclasses.replace(v, T_base_tcp=rep[v.sample]) for v in ds.views],
                               samples={s: (g, rep[s]) for s, (g, _) in ds.samples.items()})


@pytest.fixture(scope="module")
def smooth_arm():
    ds, truth = simulate(n_groups=3, per_group=8, noise_px=0.3, rng=4)
    ds, _ = perturb_tcp(_smooth_arm_error(ds), 0.05e-3, np.radians(0.005), rng=2)
    return ds, truth


def test_a_smooth_arm_error_is_modelled_by_the_pose_field_and_chosen(smooth_arm):
    from hybrid_handeye import transforms as tf

    ds, truth = smooth_arm
    opts = dataclasses.replace(OPTS, check_board_scale=False)
    eiv = bundle_adjust(ds, opts)
    smooth = bundle_adjust(ds, dataclasses.replace(opts, pose_field=True))
    for n, T in truth.cameras.items():
        e_eiv, e_smooth = tf.pose_error(eiv.cameras[n], T)[1], tf.pose_error(smooth.cameras[n], T)[1]
        assert e_smooth < 1e-3 and e_eiv > 3 * e_smooth, (n, e_smooth, e_eiv)  # 0.3-0.4 mm against 5-6 mm
    assert smooth.noise.robot_translation_mm < 0.2 < eiv.noise.robot_translation_mm  # 0.05 mm per axis injected
    assert smooth.kinematics["model"] == "pose field" and smooth.kinematics["applied"]
    assert smooth.arm_correction is not None and eiv.arm_correction is None
    # the field as calibration.yaml holds it corrects a reported pose as the result does
    from hybrid_handeye.calibrate.bundle.pose_field import correction_of

    again = correction_of(smooth.to_calibration_result(ds).extra["robot_kinematics"])
    A = ds.views[0].T_base_tcp
    np.testing.assert_allclose(again(A), smooth.arm_correction(A), atol=1e-12)
    assert correction_of(eiv.kinematics) is None
    c = choose_model(ds, opts)
    assert c.chosen == "smooth", c


def test_the_choice_is_stated_in_the_result_and_intrinsics_off_are_still_named():
    from hybrid_handeye.calibrate.bundle.options import BundleOptions as BO
    from hybrid_handeye.calibrate.calibrate_cmd import summary
    from hybrid_handeye.calibrate.pipeline import solve_image_level
    from hybrid_handeye.recordings.rig import CameraIntrinsics

    from tests.support.synthetic import default_intrinsics

    ds, _ = simulate(n_groups=3, per_group=8, noise_px=0.15, rng=3)
    intr = default_intrinsics()
    K = intr.K.copy()
    K[0, 0] *= 1.003
    K[1, 1] *= 1.003
    ds.cameras = {n: dataclasses.replace(c, intrinsics=CameraIntrinsics(intr.size, K, intr.dist))
                  for n, c in ds.cameras.items()}
    res = solve_image_level(ds, None, BO(), choose_arm_model=True)
    choice = res.extra["arm_model_choice"]
    assert choice["chosen"] in CANDIDATES and set(choice["candidates"]) == {"exact", "errors-in-variables"}
    assert any("do not fit the rig file's intrinsics" in w and "camera 'wrist'" in w for w in res.warnings)
    assert f"arm model: {choice['chosen']}, chosen because" in summary(res, None)


def test_the_smooth_model_deploys_the_transform_that_goes_with_the_reported_poses(smooth_arm):
    """As with the DH corrections: the matrix deployed is the solve's through the reported poses
    (no controller applies the field); the field-corrected one is beside it as ``physical``, and
    through the reported poses the deployed one predicts the views better."""
    from hybrid_handeye import transforms as tf
    from hybrid_handeye.calibrate.pipeline import solve_image_level
    from hybrid_handeye.calibrate.validation import Split, predict_held_out

    ds, truth = smooth_arm
    res = solve_image_level(ds, None, dataclasses.replace(OPTS, check_board_scale=False, pose_field=True))
    kin = res.extra["robot_kinematics"]
    assert kin["model"] == "pose field" and kin["applied"] and "uncorrected" not in kin
    everything = Split(training=frozenset(ds.samples), held_out=frozenset(ds.samples))
    deployed = predict_held_out(ds, everything, res)
    for n, T in truth.cameras.items():
        cam = res.cameras[n]
        assert cam.T_physical is not None
        assert tf.pose_error(cam.T_physical, T)[1] < 1e-3  # the physical one is the truth's (0.3-0.4 mm)
        assert tf.pose_error(cam.T, cam.T_physical)[1] > 2e-3  # the deployed one absorbs the field
        physical = dataclasses.replace(res, cameras={**res.cameras, n: dataclasses.replace(cam, T=cam.T_physical)})
        through_reported = predict_held_out(ds, everything, physical).cameras[n].rms_px
        assert deployed.cameras[n].rms_px < 0.8 * through_reported, (n, deployed.cameras[n].rms_px, through_reported)


def test_the_jackknife_choice_takes_exact_for_exact_poses_and_errors_in_variables_for_a_noisy_arm(exact_arm):
    """``--arm-model choose`` (calibrate/pipeline.py): each candidate judged by its own jackknife's
    prediction of the samples it left out, no solve beyond the candidates'; the result is the
    chosen candidate's solve, its cross-validated prediction beside it."""
    from hybrid_handeye.calibrate.pipeline import solve_image_level

    noisy, _ = perturb_tcp(exact_arm, 0.5e-3, np.radians(0.05), rng=5)
    for ds, want in ((exact_arm, "exact"), (noisy, "errors-in-variables")):
        res = solve_image_level(ds, None, BundleOptions(), choose_arm_model=True)
        c = res.extra["arm_model_choice"]
        assert c["chosen"] == want, c
        assert set(c["candidates"]) == {"exact", "errors-in-variables"} and "jackknife solves" in c["why"]
        assert ("robot_translation_mm_tool_xyz" in res.extra["noise"]) == (want != "exact")  # the chosen's solve
        assert res.extra["cross_validation"]["folds"] >= 5
    other = next(v for n, v in c["candidates"].items() if n != "errors-in-variables")
    assert other["prediction_rms_px"] > c["candidates"]["errors-in-variables"]["prediction_rms_px"]
    assert other["z_vs_chosen"] > 1.0


def test_without_the_jackknife_the_arm_model_is_not_chosen(exact_arm):
    from hybrid_handeye.calibrate.pipeline import solve_image_level

    res = solve_image_level(exact_arm, None, OPTS, choose_arm_model=True)  # OPTS: no jackknife
    c = res.extra["arm_model_choice"]
    assert c["chosen"] == "errors-in-variables" and "--no-empirical-sigma" in c["why"]

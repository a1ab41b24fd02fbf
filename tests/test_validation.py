"""Held-out prediction (calibrate/validation.py): computed only on samples the solve never saw,
sensitive to a wrong camera pose, and agreeing with what the result's 1-sigma predicts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate import validation as V
from hybrid_handeye.calibrate.bundle import BundleOptions
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.pipeline import solve_image_level

from tests.support.synthetic import simulate


def _solve(mount="static"):
    return lambda d: solve_image_level(d, None, BundleOptions(board_mount=mount, empirical_sigma=False))


@pytest.fixture(scope="module")
def rig():
    ds, truth = simulate(wrist=1, fixed=1, n_groups=3, per_group=8, noise_px=0.3, rng=3, robot_error_mm=0.5)
    split = V.choose_held_out(ds, 6, seed=1)
    result, val = V.validate(ds, split, _solve())
    return ds, truth, split, result, val


def test_held_out_spread_over_groups_and_deterministic():
    ds, _ = simulate(wrist=1, fixed=0, n_groups=4, per_group=5, rng=2)
    a, b = V.choose_held_out(ds, 6, seed=7), V.choose_held_out(ds, 6, seed=7)
    assert a == b and len(a.held_out) == 6 and not (a.training & a.held_out)
    assert a.training | a.held_out == set(ds.samples)
    per = [sum(1 for s in a.held_out if ds.samples[s][0] == g) for g in ds.groups()]
    assert max(per) - min(per) <= 1  # round robin over the groups
    assert V.choose_held_out(ds, 6, seed=8) != a
    with pytest.raises(CalibrationInputError, match="between 1 and 12"):
        V.choose_held_out(ds, 13)  # 4 groups x 5 samples, 2 kept per group: 12 at most


def test_honest_one_sigma_predicts_the_held_out_error(rig):
    _, _, _, _, val = rig
    assert set(val.cameras) == {"wrist", "fixed"} and val.unpredicted == 0
    for c in val.cameras.values():
        assert c.views == 6 and c.corners > 100 and {s for s, _ in c.view_rms_px} == set(rig[2].held_out)
        assert c.worst[1] == max(r for _, r in c.view_rms_px) >= c.rms_px * 0.5
        assert 0.2 < c.rms_px < 1.5 and 0.05 < c.rms_mm < 2.0
        assert 0.6 < c.ratio < 1.6, c  # simulated noise is what the model assumes


def test_poisoned_held_out_samples_do_not_change_the_fit(rig):
    ds, _, split, result, val = rig
    rng = np.random.default_rng(0)
    views = [dataclasses.replace(v, corners_px=v.corners_px + rng.normal(0, 30, v.corners_px.shape),
                                 T_base_tcp=v.T_base_tcp @ tf.make_T(tf.exp_so3([0.05, 0, 0]), [0.03, 0, 0]))
             if v.sample in split.held_out else v for v in ds.views]
    samples = {s: (g, A @ tf.make_T(t=[0.03, 0, 0]) if s in split.held_out else A) for s, (g, A) in ds.samples.items()}
    poisoned = dataclasses.replace(ds, views=views, samples=samples)
    result2, val2 = V.validate(poisoned, split, _solve())
    for cam in result.cameras:
        np.testing.assert_array_equal(result2.T(cam), result.T(cam))  # the solve never saw them
    for cam, c in val2.cameras.items():
        assert c.rms_px > 10 * val.cameras[cam].rms_px  # ... the metric did
    # one held-out view spoilt: named as the worst, the others predicted as before
    bad = sorted(split.held_out)[0]
    one = dataclasses.replace(ds, views=[dataclasses.replace(v, corners_px=v.corners_px + 25.0) if v.sample == bad
                                         else v for v in ds.views])
    val3 = V.predict_held_out(one, split, result)
    assert val3.cameras["wrist"].worst[0] == bad
    assert dict(val3.cameras["wrist"].view_rms_px)[bad] > 30
    for s, r in val.cameras["wrist"].view_rms_px:
        if s != bad:
            assert dict(val3.cameras["wrist"].view_rms_px)[s] == pytest.approx(r, rel=1e-6)


def test_a_wrong_camera_pose_predicts_clearly_worse(rig):
    ds, _, split, result, val = rig
    wrong = dataclasses.replace(result, cameras={
        n: dataclasses.replace(c, T=c.T @ tf.make_T(tf.exp_so3(np.radians([0.3, 0, 0])), [0.004, 0, 0]))
        for n, c in result.cameras.items()})
    bad = V.predict_held_out(ds, split, wrong)
    for cam, c in bad.cameras.items():
        assert c.rms_px > 3 * val.cameras[cam].rms_px, (cam, c.rms_px, val.cameras[cam].rms_px)
        assert c.ratio > 3


def test_a_fixed_cameras_held_out_view_shows_all_of_a_wrong_y(rig):
    """A fixed camera's held-out view of the still board is predicted through the same sample's
    wrist view (the closure at a pose the solve never saw), not through a board pose its own
    training views pinned: a wrong Y shows in full (the old prediction, through the board fitted
    on the group's training views, absorbed a quarter of it here and most of it in a session,
    where the fixed camera's views of a group are one image)."""
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.calibrate.bundle.camera import project_points

    ds, truth, split, result, val = rig
    D = tf.make_T(tf.exp_so3(np.radians([0.1, 0, 0])), [0.002, 0, 0])
    wrong = dataclasses.replace(result, cameras={n: dataclasses.replace(c, T=c.T @ D) if c.mount == "fixed" else c
                                                 for n, c in result.cameras.items()})
    _, P = object_points(ds.board)
    intr = ds.cameras["fixed"].intrinsics
    Y = result.T("fixed")
    shift = np.concatenate([np.sum((project_points(tf.inv_T(Y) @ truth.T_base_board[v.group], P[v.corner_ids],
                                                   intr.K, intr.dist)
                                    - project_points(tf.inv_T(Y @ D) @ truth.T_base_board[v.group], P[v.corner_ids],
                                                     intr.K, intr.dist)) ** 2, 1)
                            for v in ds.views if v.camera == "fixed" and v.sample in split.held_out])
    shift_px = float(np.sqrt(np.mean(shift)))  # ~2.9 px
    bad = V.predict_held_out(ds, split, wrong).cameras["fixed"]
    assert bad.rms_px > 0.9 * shift_px, (bad.rms_px, shift_px)  # the old prediction: 0.77 x
    assert bad.ratio > 3
    # what the 1-sigma predicts for it counts the board pose the wrist view gives (X, the arm, its corners)
    assert val.cameras["fixed"].predicted_rms_px > 1.05 * result.extra["pixel_noise_px"]


def test_the_board_scale_check_alone_does_not_rescale_the_prediction(rig):
    """calibration.yaml's board_scale_by_arm_motion is only the check's estimate unless the solve
    estimated the scale (--estimate-board-scale): the prediction uses the board the solve used."""
    ds, _, split, result, val = rig
    checked = dataclasses.replace(result, extra={**result.extra, "board_scale_by_arm_motion": {"factor": 0.95}})
    same = V.predict_held_out(ds, split, checked)
    estimated = dataclasses.replace(result, extra={**result.extra, "board_scale_by_arm_motion":
                                                   {"factor": 0.95, "estimated": True}})
    scaled = V.predict_held_out(ds, split, estimated)
    for cam, c in val.cameras.items():
        assert same.cameras[cam].rms_px == pytest.approx(c.rms_px, rel=1e-9)
        assert scaled.cameras[cam].rms_px > 3 * c.rms_px


def test_leave_one_group_out_predicts_from_the_groups_other_views(rig):
    ds, _, _, result, _ = rig
    g0 = {s for s, (g, _) in ds.samples.items() if g == 0}
    split = V.Split(training=frozenset(ds.samples) - g0, held_out=frozenset(g0))
    res, val = V.validate(ds, split, _solve())
    assert val.unpredicted == 0 and val.cameras["wrist"].views == len(g0)
    assert val.cameras["wrist"].rms_px < 1.5


def test_board_on_the_tool():
    ds, _ = simulate(wrist=0, fixed=2, n_groups=2, per_group=8, noise_px=0.3, rng=4, board_mount="tool")
    split = V.choose_held_out(ds, 4, seed=0)
    result, val = V.validate(ds, split, _solve("tool"), board_mount="tool")
    assert set(val.cameras) == set(ds.cameras)
    for c in val.cameras.values():
        assert c.views >= 3 and c.rms_px < 1.5 and 0.5 < c.ratio < 2

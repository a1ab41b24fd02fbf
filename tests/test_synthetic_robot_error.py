"""The offline generator's robot error: the dataset holds the reported T_base_tcp, the truth the
true one (what the cameras saw), at a chosen RMS error level."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.bundle import project_normalized
from hybrid_handeye.kinematics import UR5

from tests.support.synthetic import simulate, true_board_pose


def _positions(poses: dict) -> np.ndarray:
    """Positions (N, 3) of ``{sample: T}`` or of a dataset's ``{sample: (group, T)}``."""
    return np.array([(T[1] if isinstance(T, tuple) else T)[:3, 3] for _, T in sorted(poses.items())])


def test_zero_error_keeps_the_perfect_robot():
    ds, truth = simulate(rng=2, per_group=4)
    assert truth.arm is None and truth.robot_error_mm == 0.0
    for s, (_, A) in ds.samples.items():
        np.testing.assert_array_equal(truth.T_base_tcp[s], A)
    ds0, _ = simulate(rng=2, per_group=4, robot_error_mm=0.0)
    for a, b in zip(ds.views, ds0.views, strict=True):
        np.testing.assert_array_equal(a.corners_px, b.corners_px)


@pytest.mark.parametrize("board_mount, wrist, fixed", [("static", 1, 1), ("tool", 0, 2)])
@pytest.mark.parametrize("level", [0.2, 0.5, 1.0])
def test_the_robot_error_has_the_asked_for_level_and_the_views_see_the_true_poses(board_mount, wrist, fixed, level):
    kw = dict(wrist=wrist, fixed=fixed, board_mount=board_mount, rng=4, noise_rng=1, per_group=6)
    ideal, _ = simulate(**kw)
    ds, truth = simulate(robot_error_mm=level, noise_px=0.0, **kw)
    reported, true, asked = _positions(ds.samples), _positions(truth.T_base_tcp), _positions(ideal.samples)
    rms = np.sqrt(np.mean(np.sum((reported - true) ** 2, axis=1))) * 1e3
    assert rms == pytest.approx(truth.robot_error_mm, rel=1e-9)
    assert rms == pytest.approx(level, rel=0.03)  # scaled to the level (the reading noise is drawn)
    # the geometry does not move with the error level: the robot reports the poses it was asked for
    # (plus reading noise, ~5 % of the level), the true arm is elsewhere by the kinematic error
    assert np.sqrt(np.mean(np.sum((reported - asked) ** 2, axis=1))) * 1e3 < 0.15 * level
    err = true - reported
    assert np.sqrt(np.mean(np.sum((err - err.mean(axis=0)) ** 2, axis=1))) * 1e3 > 0.1 * level  # pose-dependent
    assert truth.arm is not None and truth.arm != UR5
    # without pixel noise the corners are exactly the projections through the TRUE poses ...
    _, P = object_points(ds.board)
    worst_true = worst_reported = 0.0
    for v in ds.views:
        intr = ds.cameras[v.camera].intrinsics
        for T, key in ((true_board_pose(ds, truth, v.camera, v.sample), "true"), (None, "reported")):
            if T is None:  # ... and not through the reported ones
                g = v.group
                Tc = truth.cameras[v.camera]
                T = (tf.inv_T(Tc) @ v.T_base_tcp @ truth.T_tcp_board if truth.T_tcp_board is not None
                     else tf.inv_T(Tc) @ tf.inv_T(v.T_base_tcp) @ truth.T_base_board[g])
                if ds.cameras[v.camera].mount == "fixed" and truth.T_tcp_board is None:
                    continue  # a fixed camera of a static board does not see the robot
            pc = tf.transform_points(T, P[v.corner_ids])
            uv = project_normalized(pc[:, :2] / pc[:, 2:], intr.K, intr.dist)
            d = float(np.max(np.abs(uv - v.corners_px)))
            if key == "true":
                worst_true = max(worst_true, d)
            else:
                worst_reported = max(worst_reported, d)
    assert worst_true < 1e-6
    assert worst_reported > 0.05 * level  # ~1 px per mm at these distances


def test_the_arm_is_repeatable_for_a_seed_and_differs_between_seeds():
    a, ta = simulate(rng=4, per_group=4, robot_error_mm=0.5)
    b, tb = simulate(rng=4, per_group=4, robot_error_mm=0.5)
    c, tc = simulate(rng=4, per_group=4, robot_error_mm=0.5, robot_rng=11)
    assert ta.arm == tb.arm and ta.arm != tc.arm
    np.testing.assert_array_equal(_positions(a.samples), _positions(b.samples))
    assert np.max(np.abs(_positions(ta.T_base_tcp) - _positions(tc.T_base_tcp))) > 1e-5
    with pytest.raises(ValueError, match="robot_error_mm"):
        simulate(rng=4, robot_error_mm=-1)


def test_a_factory_calibrated_controller_reports_through_its_own_table():
    from hybrid_handeye import kinematics
    from hybrid_handeye.calibrate.bundle.arm_models import choose_arm, consistency

    from tests.support.synthetic import ARM_MOUNT

    kw = dict(rng=4, noise_rng=1, per_group=6, robot_error_mm=0.5, noise_px=0.0)
    plain, tp = simulate(**kw)
    ds, truth = simulate(factory_calibration=kinematics.UR_FACTORY_CALIBRATION, **kw)
    assert tp.controller_arm is UR5 and truth.controller_arm != UR5
    S = sorted(ds.samples)
    Q, A = np.array([ds.joints[s] for s in S]), np.array([ds.samples[s][1] for s in S])
    # the controller reports its table's forward kinematics of the joints (to the reading noise) ...
    F = ARM_MOUNT @ kinematics.fk(Q, truth.controller_arm)
    assert np.max(np.linalg.norm(A[:, :3, 3] - F[:, :3, 3], axis=1)) < 0.2e-3
    # ... which the nominal table misses by millimetres, yet the solve still takes it for a UR5
    mm, deg = consistency(UR5, Q, A, np.eye(4))
    assert 1.0 < mm < 15.0 and 0.05 < deg < 2.0, (mm, deg)
    assert choose_arm(ds.robot, Q, A, np.eye(4)).name == "UR5"
    # the same asked-for poses and level: the error is the true arm against the controller's table
    np.testing.assert_allclose(_positions(ds.samples), _positions(plain.samples), atol=0.2e-3)
    true = _positions(truth.T_base_tcp)
    rms = np.sqrt(np.mean(np.sum((_positions(ds.samples) - true) ** 2, axis=1))) * 1e3
    assert rms == pytest.approx(0.5, rel=0.03) and rms == pytest.approx(truth.robot_error_mm, rel=1e-9)

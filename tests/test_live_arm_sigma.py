"""The live (in-session) estimate's 1-sigma carries the robot's kinematic accuracy
(calibrate/solvers/arm_share.py through acquire/live_estimate.py): on an arm with a real UR5's error it
is of the size of the actual error, where the arm-exact 1-sigma is several times too small."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.live_estimate import estimate, estimate_lines
from hybrid_handeye.calibrate.bundle.kinematic import KinematicAccuracy, arm_model
from hybrid_handeye.calibrate.detect import estimate_pose
from hybrid_handeye.calibrate.solvers import solve
from hybrid_handeye.calibrate.solvers.arm_share import _Arm, arm_share, sensitivity
from hybrid_handeye.recordings.model import CameraView, Detection, Sample

from tests.support.synthetic import simulate

ERROR_MM = 0.75  # a factory-calibrated UR5's typical TCP error (the default accuracy's expectation)


def _session_samples(ds) -> list[Sample]:
    """The synthetic dataset as a session's samples: PnP board poses, the reported T_base_tcp and
    the joints."""
    views: dict[int, dict[str, CameraView]] = {}
    for v in ds.views:
        intr = ds.cameras[v.camera].intrinsics
        r = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), ds.board, intr.K, intr.dist)
        if r is not None:
            views.setdefault(v.sample, {})[v.camera] = CameraView(v.camera, 0, T_cam_board=r[0])
    return [Sample(group=g, index=s, T_base_tcp=A, joints=ds.joints.get(s), controller_time_s=0.0, host_time_ns=0,
                   views=views.get(s, {})) for s, (g, A) in sorted(ds.samples.items())]


def _translation_error_mm(T, T_true) -> float:
    return float(tf.pose_error(T, T_true)[1] * 1e3)


@pytest.fixture(scope="module")
def draws():
    """Six arms (each with its own drawn DH error at ERROR_MM) and scenes: per draw the estimate
    with the arm's share, the arm-exact one and the truth."""
    out = []
    for seed in range(6):
        ds, truth = simulate(rng=seed, robot_error_mm=ERROR_MM, n_groups=5, per_group=10)
        samples = _session_samples(ds)
        out.append((estimate(samples, "wrist", "fixed", robot=ds.robot), estimate(samples, "wrist", "fixed"), truth))
    return out


def test_the_live_sigma_is_of_the_size_of_the_actual_error_where_the_arm_exact_one_is_not(draws):
    for cam, attr in (("wrist", "X"), ("fixed", "Y")):
        err = np.array([_translation_error_mm(getattr(e, attr), t.cameras[cam]) for e, _, t in draws])
        sig = np.array([getattr(e, f"sigma_{attr}")[1] for e, _, _ in draws])
        exact = np.array([getattr(e0, f"sigma_{attr}")[1] for _, e0, _ in draws])
        rms = float(np.sqrt(np.mean(err ** 2)))
        ratio, ratio_exact = float(np.sqrt(np.mean(sig ** 2))) / rms, float(np.sqrt(np.mean(exact ** 2))) / rms
        assert 0.5 < ratio < 2.5, (cam, ratio, err, sig)
        assert ratio_exact < 0.5, (cam, ratio_exact)  # the arm taken as exact: far too small
    e, e0, _ = draws[0]
    assert e.arm_modelled and not e0.arm_modelled
    # the estimate itself is the same: only its 1-sigma changes
    np.testing.assert_array_equal(e.X, e0.X)
    np.testing.assert_array_equal(e.Y, e0.Y)
    assert "1-sigma with the UR5's kinematic accuracy" in estimate_lines([e])[0]
    no_model = "1-sigma the arm taken as exact (robot model '(not recorded)' has no DH table here"
    assert no_model in estimate_lines([e0])[0]


def test_the_sensitivity_predicts_the_error_a_known_arm_error_leaves():
    """Without pixel noise the solution's error is the arm's: B delta_true to first order."""
    ds, truth = simulate(rng=7, robot_error_mm=ERROR_MM, n_groups=4, per_group=8, noise_px=0.0)
    samples = [s for s in _session_samples(ds) if len(s.views) == 2]
    from hybrid_handeye.acquire.live_estimate import pose_data

    data = pose_data(samples, "wrist", "fixed")
    sol = solve(data)
    Q = np.array([s.joints for s in samples])
    model, why = arm_model(_Arm({i: (int(g), A) for i, (g, A) in enumerate(zip(data.groups, data.A))},
                                dict(enumerate(Q)), ds.robot))
    assert model is not None, why
    B = sensitivity(data, sol, model.sensitivities(range(len(data))))
    p, n = truth.arm, kinematics.UR5
    delta = np.concatenate([np.subtract(p.a, n.a), np.subtract(p.d, n.d), np.subtract(p.alpha, n.alpha),
                            np.subtract(p.theta0, n.theta0)])[model.index]
    pred = B @ delta
    act = []
    for T, Tt in ((sol.X, truth.cameras["wrist"]), (sol.Y, truth.cameras["fixed"])):
        act += [Tt[:3, 3] - T[:3, 3], tf.log_so3(Tt[:3, :3] @ T[:3, :3].T)]  # the covariance's dt, dphi
    act = np.concatenate(act)
    for sl in (slice(0, 3), slice(6, 9)):  # translations: within 10 % + 0.02 mm (reading noise)
        assert np.linalg.norm(pred[sl] - act[sl]) < 0.1 * np.linalg.norm(act[sl]) + 2e-5, (pred[sl], act[sl])
        assert np.linalg.norm(act[sl]) > 1e-4  # the arm's error is there to be predicted
    for sl in (slice(3, 6), slice(9, 12)):  # rotations: within 15 % + 0.002 deg
        assert np.linalg.norm(pred[sl] - act[sl]) < 0.15 * np.linalg.norm(act[sl]) + np.radians(0.002)
    share = arm_share(data, sol, Q, ds.robot)
    assert share.covariance is not None and share.model == "UR5"
    # the share is B P B^T with the default (UR5 typical) prior
    P = np.diag(KinematicAccuracy().sigmas()[model.index] ** 2)
    np.testing.assert_allclose(share.covariance, B @ P @ B.T, rtol=1e-9, atol=1e-18)


def test_zero_kinematic_accuracy_gives_the_arm_exact_sigma(draws):
    ds, _ = simulate(rng=6, robot_error_mm=ERROR_MM, n_groups=3, per_group=6)
    samples = _session_samples(ds)
    zero = estimate(samples, "wrist", "fixed", robot=ds.robot, accuracy=KinematicAccuracy(0.0, 0.0, 0.0))
    old = estimate(samples, "wrist", "fixed")
    assert zero.sigma_X == old.sigma_X and zero.sigma_Y == old.sigma_Y
    assert not zero.arm_modelled
    assert "1-sigma the arm taken as exact (robot.kinematic_accuracy is zero)" in estimate_lines([zero])[0]
    # a tighter stated accuracy gives a smaller share, a looser one a larger
    tight = estimate(samples, "wrist", "fixed", robot=ds.robot, accuracy=KinematicAccuracy(0.05, 0.0025, 0.005))
    loose = estimate(samples, "wrist", "fixed", robot=ds.robot)
    assert old.sigma_X[1] < tight.sigma_X[1] < loose.sigma_X[1]


def test_where_the_kinematic_model_does_not_apply_the_line_says_the_arm_is_exact():
    ds, _ = simulate(rng=8, robot_error_mm=ERROR_MM, n_groups=3, per_group=6)
    samples = _session_samples(ds)
    old = estimate(samples, "wrist", "fixed")
    cases = {
        "no joint angles recorded": ([Sample(s.group, s.index, s.T_base_tcp, None, 0.0, 0, s.views) for s in samples],
                                     ds.robot),
        "robot model 'UR15' has no DH table here": (samples, {**ds.robot, "model": "UR15"}),
        "the recorded joints miss the reported poses": (
            [Sample(s.group, s.index, s.T_base_tcp, s.joints[::-1].copy(), 0.0, 0, s.views) for s in samples],
            ds.robot),
    }
    for why, (smp, robot) in cases.items():
        e = estimate(smp, "wrist", "fixed", robot=robot)
        assert not e.arm_modelled and why in e.arm, (why, e.arm)
        assert e.sigma_X == old.sigma_X and e.sigma_Y == old.sigma_Y
        assert f"1-sigma the arm taken as exact ({why}" in estimate_lines([e])[0]


def test_a_bad_kinematic_accuracy_in_the_rig_is_refused_before_the_session():
    from hybrid_handeye.acquire.errors import SessionError
    from hybrid_handeye.acquire.settings import acquire_settings
    from hybrid_handeye.drivers.sim.example import example_rig
    from hybrid_handeye.recordings.rig import parse_rig

    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "kinematic_accuracy": {"link_mm": 0.1}}
    assert acquire_settings(parse_rig(raw)).kinematic_accuracy == KinematicAccuracy(link_mm=0.1)
    raw["robot"]["kinematic_accuracy"] = {"link": 0.1}
    with pytest.raises(SessionError, match=r"kinematic_accuracy.link \(did you mean link_mm\?\); .* takes link_mm"):
        acquire_settings(parse_rig(raw))


def test_a_target_below_the_arms_share_is_named_as_out_of_reach(draws):
    e, e0, _ = draws[0]
    floor = max(e.arm_floor_mm.values())
    # the arm's share alone is below the whole 1-sigma, and of a UR5's typical size
    assert 0.1 < floor <= max(e.sigma_X[1], e.sigma_Y[1]) + 1e-9
    below = estimate_lines([e], target_sigma_mm=0.5 * floor)
    assert any("below what the arm's stated kinematic accuracy" in ln and "robot.kinematic_accuracy" in ln
               for ln in below), below
    assert not any("note:" in ln for ln in estimate_lines([e], target_sigma_mm=1.5 * floor))
    assert not any("note:" in ln for ln in estimate_lines([e]))
    assert not e0.arm_floor_mm and not any("note:" in ln for ln in estimate_lines([e0], target_sigma_mm=0.01))

"""Errors in variables: the arm's reported poses carry error (views rendered from the true pose,
the reported T_base_tcp perturbed), the image-level solve treats them as observations, recovers
the truth and the noise levels, and reports an honest 1-sigma beside an empirical one."""

from pathlib import Path

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust
from hybrid_handeye.calibrate.calibrate_cmd import summary

from tests.support.robot_error import perturb_tcp
from tests.support.synthetic import simulate

SIG_T, SIG_R = 0.3e-3, np.radians(0.03)  # per axis


@pytest.fixture(scope="module")
def noisy_arm():
    ds, truth = simulate(rng=1, noise_px=0.3)  # 5 groups x 10 samples, wrist + fixed camera
    ds, _ = perturb_tcp(ds, SIG_T, SIG_R, rng=5)
    return ds, truth


def errors(res, truth):
    return {n: tf.pose_error(T, truth.cameras[n]) for n, T in res.cameras.items()}


def sigmas(res, n):
    c = res.covariance[n]
    return np.sqrt(np.trace(c[:3, :3])), np.sqrt(np.trace(c[3:, 3:]))


def test_eiv_recovers_truth_and_noise_levels(noisy_arm):
    ds, truth = noisy_arm
    eiv = bundle_adjust(ds, BundleOptions(empirical_sigma=False))
    exact = bundle_adjust(ds, BundleOptions(robot_error=False, empirical_sigma=False))
    n = eiv.noise
    # 50 samples x 3 axes: the robot levels to ~10 % (1/sqrt(2 x 50 dof) per axis), pixels to ~1 %
    assert abs(n.pixel_px - 0.3) < 0.03, n
    assert abs(n.robot_translation_mm - SIG_T * 1e3) < 0.3 * SIG_T * 1e3, n
    assert abs(n.robot_rotation_deg - np.degrees(SIG_R)) < 0.3 * np.degrees(SIG_R), n
    assert len(n.robot_translation_mm_tool_xyz) == 3
    e_eiv, e_exact = errors(eiv, truth), errors(exact, truth)
    for cam in truth.cameras:
        s_t, s_r = sigmas(eiv, cam)
        # within 3 model sigmas of the truth (the sigma includes the robot's share) ...
        assert e_eiv[cam][1] < 3 * s_t and e_eiv[cam][0] < 3 * s_r, (cam, e_eiv[cam], s_t, s_r)
        # ... and well better than the solve that takes the arm's poses as exact
        assert e_eiv[cam][1] < 0.7 * e_exact[cam][1], (cam, e_eiv[cam], e_exact[cam])
        # whose 1-sigma ignores the robot: the truth lies many of its sigmas away
        s_t0, _ = sigmas(exact, cam)
        assert e_exact[cam][1] > 4 * s_t0
    # the wrist camera's pose rests on the arm's: its sigma grows by the robot's share
    assert sigmas(eiv, "wrist")[0] > 2 * sigmas(exact, "wrist")[0]


def test_exact_arm_gives_back_the_bundle_adjustment():
    ds, truth = simulate(n_groups=4, per_group=8, noise_px=0.3, rng=3)
    eiv = bundle_adjust(ds, BundleOptions(empirical_sigma=False))
    exact = bundle_adjust(ds, BundleOptions(robot_error=False, empirical_sigma=False))
    # the robot levels shrink towards 0 (a few microns / thousandths of a degree: pinned by the prior)
    assert eiv.noise.robot_translation_mm < 0.03 and eiv.noise.robot_rotation_deg < 0.005, eiv.noise
    assert eiv.convergence.rounds <= 8
    for cam, T in exact.cameras.items():
        rot, tr = tf.pose_error(eiv.cameras[cam], T)
        s_t, s_r = sigmas(exact, cam)
        assert tr < 0.5 * s_t and rot < 0.5 * s_r, (cam, tr, s_t, rot, s_r)
        assert sigmas(eiv, cam)[0] < 1.3 * s_t


def test_empirical_sigma_warns_when_the_model_ignores_the_robot(noisy_arm):
    ds, truth = noisy_arm
    exact = bundle_adjust(ds, BundleOptions(robot_error=False))
    eiv = bundle_adjust(ds)
    for res in (exact, eiv):
        assert set(res.empirical_sigma) == set(truth.cameras)
        assert all(e["by"] == "groups" and e["units"] == 5 for e in res.empirical_sigma.values())
    # the exact-arm model's sigma is several times too small: the jackknife says so
    hit = [w for w in exact.warnings if "disagree by more than 2x" in w]
    assert hit and "larger" in hit[0] and "robot kinematics" in hit[0], exact.warnings
    for cam in truth.cameras:
        m_t = np.sqrt(np.trace(exact.model_covariance[cam][:3, :3]))
        assert exact.empirical_sigma[cam]["translation_mm"] > 2 * m_t * 1e3
        # so the reported 1-sigma is inflated to the jackknife's, the model's kept beside it
        assert np.isclose(sigmas(exact, cam)[0] * 1e3, exact.empirical_sigma[cam]["translation_mm"])
    assert [w for w in exact.warnings if "inflated" in w and "pose-dependent" in w], exact.warnings
    # with the arm's error modelled, model and jackknife agree within 2x: no warning
    assert not [w for w in eiv.warnings if "disagree" in w or "inflated" in w], eiv.warnings
    assert all(np.allclose(eiv.covariance[n], eiv.model_covariance[n]) for n in truth.cameras)
    result = eiv.to_calibration_result(ds)
    out = result.to_dict()
    assert out["cameras"]["wrist"]["sigma_empirical"]["translation_mm"] > 0
    assert out["noise"]["robot_translation_mm"] > 0
    text = summary(result, Path("calibration.yaml"))  # the terminal shows both sigmas and the noise levels
    assert "empirical" in text and "noise estimated" in text and "arm" in text, text
    assert "translation one for the tool axes, rotation one for the tool axes" in text, text

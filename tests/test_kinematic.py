"""The robot's kinematic error in the image-level solve (calibrate/bundle/kinematic.py): the
sensitivities, the consider covariance, the estimated correction against a simulated arm."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import bundle_adjust
from hybrid_handeye.calibrate.bundle.kinematic import NAMES, KinematicAccuracy, arm_model
from hybrid_handeye.calibrate.errors import CalibrationInputError

from tests.support.synthetic import simulate


@pytest.fixture(scope="module")
def arm():
    ds, truth = simulate(wrist=1, fixed=1, n_groups=4, per_group=8, noise_px=0.3, rng=1, robot_error_mm=0.6)
    return ds, truth


@pytest.fixture(scope="module")
def solves(arm):
    ds, _ = arm
    return {m: bundle_adjust(ds, kinematics=m, empirical_sigma=False) for m in ("off", "consider", "estimate")}


def _err_mm(res, truth, n):
    return tf.pose_error(res.cameras[n], truth.cameras[n])[1] * 1e3


def _sig_mm(res, n):
    return float(np.sqrt(np.trace(res.covariance[n][:3, :3])) * 1e3)


def test_sensitivities_predict_the_perturbed_arm(arm):
    ds, _ = arm
    model, why = arm_model(ds)
    assert model is not None, why
    samples = sorted(ds.samples)[:6]
    L = model.sensitivities(samples)
    rng = np.random.default_rng(0)
    d = rng.normal(size=len(model.index)) * model.sigma * 3
    vec = np.array([model.params.a, model.params.d, model.params.alpha, model.params.theta0]).ravel()
    vec[model.index] += d
    Q = np.array([model.joints[s] for s in samples])
    T0 = kinematics.fk(Q, model.params)
    T1 = kinematics.fk(Q, kinematics.DHParameters(*vec.reshape(4, 6)))
    RT = np.swapaxes(T0[:, :3, :3], 1, 2)
    got = np.concatenate([np.einsum("sij,sj->si", RT, T1[:, :3, 3] - T0[:, :3, 3]),
                          np.einsum("sij,sj->si", RT, tf.log_so3(T1[:, :3, :3] @ RT))], axis=1)
    pred = np.einsum("skc,c->sk", L, d)
    assert np.max(np.abs(pred)) > 5e-4  # a real motion (m / rad) ...
    assert np.max(np.abs(got - pred)) < 1e-3 * np.max(np.abs(pred))  # ... predicted to first order


def test_consider_sensitivity_is_the_solution_moving_with_the_reports(arm, solves):
    """Reports shifted by the kinematic prediction ``exp(L d)`` move the solution by ``B d``."""
    ds, _ = arm
    res = solves["consider"]
    model = arm_model(ds)[0]
    d = model.sigma * np.where(np.arange(len(model.index)) % 2, 1.0, -1.0)
    shift = dict(zip(sorted(ds.samples), np.einsum("skc,c->sk", model.sensitivities(sorted(ds.samples)), d)))

    def moved(A, s):
        out = A.copy()
        out[:3, 3] = A[:3, 3] + A[:3, :3] @ shift[s][:3]
        out[:3, :3] = A[:3, :3] @ tf.exp_so3(shift[s][3:])
        return out

    ds2 = dataclasses.replace(ds, views=[dataclasses.replace(v, T_base_tcp=moved(v.T_base_tcp, v.sample))
                                         for v in ds.views],
                              samples={s: (g, moved(A, s)) for s, (g, A) in ds.samples.items()})
    res2 = bundle_adjust(ds2, kinematics="off", empirical_sigma=False, initial=dict(res.cameras))
    share = res.kinematics["sigma_share"]
    for n in res.cameras:
        dt = (res2.cameras[n][:3, 3] - res.cameras[n][:3, 3]) * 1e3
        # the share's scale: the motion is of the size of the prior's 1-sigma along d
        assert 0.2 * share[n]["translation_mm"] < np.linalg.norm(dt) < 2.5 * share[n]["translation_mm"]


def test_sigma_covers_the_kinematic_bias(arm, solves):
    ds, truth = arm
    off, con, est = solves["off"], solves["consider"], solves["estimate"]
    assert off.kinematics["mode"] == "off" and not con.kinematics["applied"] and est.kinematics["applied"]
    assert con.kinematics["prior_scale"]["factor"] == 1.0 and not con.kinematics["prior_scale"]["estimated"]
    assert est.kinematics["prior_scale"]["estimated"] and "prior_scale" not in off.kinematics
    worst_off = max(_err_mm(off, truth, n) / _sig_mm(off, n) for n in off.cameras)
    assert worst_off > 3.0  # the bias the pixels and per-sample noise do not see
    for res in (con, est):
        for n in res.cameras:
            assert _err_mm(res, truth, n) / _sig_mm(res, n) < 2.5, (res.kinematics["mode"], n)
            share = res.kinematics["sigma_share"][n]["translation_mm"]
            rest = (_sig_mm(res, n) ** 2 - _sig_mm(off, n) ** 2) ** 0.5
            assert share <= _sig_mm(res, n) + 1e-9 and share > 0.5 * rest


def test_estimated_correction_reduces_the_error_and_recovers_the_arm(arm, solves):
    ds, truth = arm
    off, est = solves["off"], solves["estimate"]
    total = {k: sum(_err_mm(r, truth, n) ** 2 for n in r.cameras) ** 0.5 for k, r in solves.items()}
    assert total["estimate"] < 0.75 * total["off"], total
    # the injected DH errors along the directions the data determine well, within their posterior sigma
    model = arm_model(ds)[0]
    true = np.array([truth.arm.a, truth.arm.d, truth.arm.alpha, truth.arm.theta0]).ravel() - \
        np.array([model.params.a, model.params.d, model.params.alpha, model.params.theta0]).ravel()
    corr = est.kinematics["correction"]
    unit = np.where(np.arange(24) < 12, 1e3, np.degrees(1.0))
    got = np.array([corr[NAMES[k]]["value"] for k in model.index]) / unit[model.index]
    sd = np.array([corr[NAMES[k]]["sigma"] for k in model.index]) / unit[model.index]
    well = sd < 0.5 * model.sigma  # the data, not the prior, determine these
    assert well.sum() >= 3
    z = (got - true[model.index])[well] / sd[well]
    assert np.all(np.abs(z) < 4.0), z
    # ... and the correction explains the arm's error: the robot's noise falls to its reading noise
    assert est.noise.robot_translation_mm < 0.5 * off.noise.robot_translation_mm


def test_without_joints_or_with_a_wrong_model_nothing_changes():
    ds, _ = simulate(wrist=1, fixed=0, n_groups=3, per_group=6, rng=5)
    assert arm_model(ds)[0] is None and "no joint angles" in arm_model(ds)[1]
    res = bundle_adjust(ds, empirical_sigma=False)
    assert res.kinematics["mode"] == "off" and "no joint angles" in res.kinematics["why"]
    ds2, _ = simulate(wrist=1, fixed=0, n_groups=3, per_group=6, rng=5, robot_error_mm=0.3)
    assert arm_model(dataclasses.replace(ds2, robot={"model": "KR16"}))[0] is None
    far = dataclasses.replace(ds2, robot={"model": "UR5", "tcp_offset": [0, 0, 0.15, 0, 0, 0]})
    model, why = arm_model(far)
    assert model is None and "miss the reported poses" in why
    assert arm_model(ds2)[0] is not None


def test_accuracy_settings():
    assert np.allclose(KinematicAccuracy().sigmas()[:12], 0.2e-3)
    acc = KinematicAccuracy.parse({"link_mm": 0.5, "twist_deg": 0, "joint_zero_deg": 0.05})
    assert np.allclose(acc.sigmas()[[0, 6, 12, 18]], [0.5e-3, 0.5e-3, 0.0, np.radians(0.05)])
    with pytest.raises(CalibrationInputError, match="link_m"):
        KinematicAccuracy.parse({"link_m": 0.5})


def test_recording_carries_joints_robot_and_accuracy():
    import yaml
    from hybrid_handeye.calibrate.dataset import LoadOptions, dataset_from_session

    from tests.support.synthetic_recordings import synthetic_session

    meta, items = synthetic_session(groups=2, per_group=3)
    rig = yaml.safe_load(meta.rig_yaml)
    rig["robot"]["kinematic_accuracy"] = {"link_mm": 0.5}
    meta = dataclasses.replace(meta, rig_yaml=yaml.safe_dump(rig))
    samples = [it for it in items if hasattr(it, "joints")]
    ds = dataset_from_session(meta, samples, "test", LoadOptions(use_recorded_detections=True))
    assert set(ds.joints) == set(ds.samples)
    assert np.allclose(ds.joints[samples[1].index], samples[1].joints)
    assert ds.robot["model"] == "UR5" and ds.robot["rig"]["kinematic_accuracy"] == {"link_mm": 0.5}
    # this session's joints are random, not the arm's: they do not reproduce the poses
    model, why = arm_model(ds)
    assert model is None and "miss the reported poses" in why
    rig["robot"]["kinematic_accuracy"] = {"link": 0.5}
    bad = dataset_from_session(dataclasses.replace(meta, rig_yaml=yaml.safe_dump(rig)), samples, "test",
                               LoadOptions(use_recorded_detections=True))
    ok = dataclasses.replace(bad, joints={s: np.zeros(6) for s in bad.samples})  # past the joints check ...
    with pytest.raises(CalibrationInputError, match="robot.kinematic_accuracy.link"):  # ... the setting's
        KinematicAccuracy.parse(ok.robot["rig"]["kinematic_accuracy"])


def test_an_understated_accuracy_is_flagged(monkeypatch):
    from hybrid_handeye.calibrate.bundle import kinematic_scale

    ds, _ = simulate(wrist=1, fixed=0, n_groups=3, per_group=6, noise_px=0.2, rng=1, robot_error_mm=1.0)
    tight = KinematicAccuracy(link_mm=0.05, twist_deg=0.0025, joint_zero_deg=0.005)  # 4x below a typical UR5
    res = bundle_adjust(ds, kinematics="estimate", kinematic_accuracy=tight, empirical_sigma=False)
    scale = res.kinematics["prior_scale"]  # the prior's scale estimated: about 4 x (1 mm / a typical 0.8 mm)
    assert scale["estimated"] and 3.0 < scale["factor"] < 10.0, scale
    assert any("x the stated accuracy (robot.kinematic_accuracy" in w and "less accurate" in w for w in res.warnings)
    default = bundle_adjust(ds, kinematics="estimate", empirical_sigma=False)
    assert 0.5 < default.kinematics["prior_scale"]["factor"] < 2.0
    assert "robot.kinematic_accuracy" not in " ".join(default.warnings)
    # the scale held at the stated accuracy: the corrections are far outside their prior
    monkeypatch.setattr(kinematic_scale, "MIN_REDUNDANCY", np.inf)
    held = bundle_adjust(ds, kinematics="estimate", kinematic_accuracy=tight, empirical_sigma=False)
    k = held.kinematics
    assert k["prior_scale"]["factor"] == 1.0 and not k["prior_scale"]["estimated"]
    assert k["prior_mahalanobis2"] > 3 * k["data_determined"] > 3
    assert any("larger than the prior (1.00x the robot's stated kinematic accuracy)" in w for w in held.warnings)


def test_command_line_option():
    import argparse

    from hybrid_handeye.calibrate import calibrate_cmd
    from hybrid_handeye.calibrate.bundle import BundleOptions
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    p = argparse.ArgumentParser(exit_on_error=False)
    calibrate_cmd.add_arguments(p)
    args = ["x.mcap", "--out", "o"]
    assert SolveOptions.from_args(p.parse_args(args + ["--kinematics", "consider"])).bundle.kinematics == "consider"
    assert SolveOptions.from_args(p.parse_args(args)).bundle.kinematics == "auto"
    with pytest.raises(argparse.ArgumentError, match="sometimes"):
        p.parse_args(args + ["--kinematics", "sometimes"])
    with pytest.raises(CalibrationInputError, match="kinematics 'x' is not one of auto, estimate"):
        BundleOptions(kinematics="x").validate()


def test_rig_key_passes_the_robot_drivers():
    from hybrid_handeye.drivers.sim.robot_settings import SimRobotSettings
    from hybrid_handeye.drivers.ur_settings import URSettings

    acc = {"link_mm": 0.3, "joint_zero_deg": 0.05}
    assert SimRobotSettings.parse({"driver": "sim", "kinematic_accuracy": acc}).kinematic_accuracy == acc
    ur = URSettings.parse({"driver": "ur", "host": "192.168.1.10", "kinematic_accuracy": acc})
    assert ur.kinematic_accuracy == acc
    assert KinematicAccuracy.parse(acc).sigmas()[0] == pytest.approx(0.3e-3)


def test_wrist_sigma_keeps_the_last_links_prior_the_data_cannot_see(arm, solves):
    """The last link's ``a6, d6, alpha6, theta6`` act as one constant transform ``E`` on the
    flange (``FK(q; true last link) = FK(q) E`` at every pose): the images see ``E X``, never ``X``
    alone. The estimate lands near ``E X`` and the wrist's kinematic share of the 1-sigma is that
    prior at the estimated scale (plus the little the corrected directions leave), not less."""
    ds, truth = arm
    est = solves["estimate"]
    v = [np.array(p, dtype=float) for p in (kinematics.UR5.a, kinematics.UR5.d, kinematics.UR5.alpha,
                                             kinematics.UR5.theta0)]
    for p, t in zip(v, (truth.arm.a, truth.arm.d, truth.arm.alpha, truth.arm.theta0)):
        p[5] = t[5]
    Q = np.array([ds.joints[s] for s in sorted(ds.samples)[:3]])
    E = [tf.inv_T(a) @ b for a, b in zip(kinematics.fk(Q, kinematics.UR5),
                                          kinematics.fk(Q, kinematics.DHParameters(*v)))]
    assert np.max(np.abs(E[0] - E[2])) < 1e-12  # constant: a gauge of X
    X, Xh = truth.cameras["wrist"], est.cameras["wrist"]
    raw = np.linalg.norm(Xh[:3, 3] - X[:3, 3])
    assert np.linalg.norm(Xh[:3, 3] - (E[0] @ X)[:3, 3]) < 0.7 * raw
    k, acc, t = est.kinematics["prior_scale"]["factor"], kinematics.UR5_TYPICAL_ERROR, X[:3, 3]
    gauge = k * np.sqrt(2 * acc.link_m ** 2 + acc.joint_zero_rad ** 2 * np.sum(np.cross([0, 0, 1], t) ** 2)
                        + acc.twist_rad ** 2 * np.sum(np.cross([1, 0, 0], t) ** 2)) * 1e3
    share = est.kinematics["sigma_share"]["wrist"]["translation_mm"]
    assert 0.98 * gauge < share < 1.25 * gauge, (share, gauge)

"""A capture folder whose samples.csv carries the joint angles (q1..q6) gets the arm's kinematic
model, as a recording does; without them, or with bad ones, the result or the error says why."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import bundle_adjust
from hybrid_handeye.calibrate.capture_folder import load_capture_folder
from hybrid_handeye.calibrate.dataset import LoadOptions
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.samples_csv import read_samples_csv

from tests.support.synthetic import simulate, write_capture_folder


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    ds, truth = simulate(wrist=1, fixed=1, n_groups=3, per_group=8, noise_px=0.0, rng=1, robot_error_mm=0.8,
                         robot_rng=5)
    root = tmp_path_factory.mktemp("capture_joints")
    write_capture_folder(ds, truth, root, noise_grey=2.0, rng=3, supersample=1)
    return root, ds, truth


def _err_mm(res, truth, n):
    return tf.pose_error(res.cameras[n], truth.cameras[n])[1] * 1e3


def test_joints_round_trip_and_the_kinematic_model_applies(folder):
    root, ds_true, truth = folder
    table = read_samples_csv(root / "samples.csv")
    assert sorted(table.joints) == sorted(ds_true.joints)
    for s, q in ds_true.joints.items():
        np.testing.assert_allclose(table.joints[s], q, atol=1e-10)
    ds = load_capture_folder(root, LoadOptions(workers=1))
    assert ds.robot["model"] == "UR5" and sorted(ds.joints) == sorted(ds_true.joints)
    est = bundle_adjust(ds, kinematics="estimate", empirical_sigma=False)
    off = bundle_adjust(ds, kinematics="off", empirical_sigma=False)
    kin = est.kinematics
    assert kin["applied"] and kin["model"] == "UR5", kin
    # the 0.8 mm arm's error: estimating the DH corrections beats ignoring them on the wrist camera
    assert _err_mm(est, truth, "wrist") < 0.7 * _err_mm(off, truth, "wrist")


def test_without_joints_the_result_says_why(folder, tmp_path):
    root, _, _ = folder
    d = tmp_path / "nojoints"
    shutil.copytree(root, d)
    lines = (d / "samples.csv").read_text().splitlines()
    (d / "samples.csv").write_text("\n".join(",".join(ln.split(",")[:8]) for ln in lines) + "\n")
    ds = load_capture_folder(d, LoadOptions(workers=1))
    assert not ds.joints
    res = bundle_adjust(ds, kinematics="auto", empirical_sigma=False)
    assert "no joint angles" in res.kinematics.get("why", "") + " ".join(res.warnings) + str(res.kinematics)


def test_a_folder_without_the_arm_named_gets_no_model(folder, tmp_path):
    root, _, _ = folder
    d = tmp_path / "unnamed"
    shutil.copytree(root, d)
    rig = yaml.safe_load((d / "rig.yaml").read_text())
    rig["robot"].pop("model")
    (d / "rig.yaml").write_text(yaml.safe_dump(rig))
    res = bundle_adjust(load_capture_folder(d, LoadOptions(workers=1)), kinematics="auto", empirical_sigma=False)
    assert "has no DH table" in str(res.kinematics), res.kinematics


@pytest.mark.parametrize("edit, match", [
    (lambda h, r: (h, r[:-1]), r"expected 14 values"),
    (lambda h, r: (h, r[:-1] + ["90"]), r"joint angle\(s\) beyond 2 pi.*degrees"),
    (lambda h, r: (h[:-1] + ["q7"], r), r"must be exactly sample,group,x,y,z,rx,ry,rz \(or with the joint angles"),
])
def test_bad_joint_columns_name_the_fix(folder, tmp_path, edit, match):
    root, _, _ = folder
    lines = (root / "samples.csv").read_text().splitlines()
    header, row = edit(lines[0].split(","), lines[1].split(","))
    p = tmp_path / "samples.csv"
    p.write_text("\n".join([",".join(header), ",".join(row), *lines[2:]]) + "\n")
    with pytest.raises(CalibrationInputError, match=match):
        read_samples_csv(p)

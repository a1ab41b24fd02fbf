"""The UR description's kinematics YAML (calibrate/export_ros2.py): the published UR5e defaults
for the nominal table, and the estimated arm's forward kinematics reproduced exactly."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import yaml
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.export import matrix_from_rpy
from hybrid_handeye.calibrate.export_ros2 import SEGMENTS, kinematics_yaml, write_ros2_exports

# ur_description's config/ur5e/default_kinematics.yaml (x, y, z, roll, pitch, yaw per joint)
UR5E_DEFAULT = {
    "shoulder": (0, 0, 0.1625, 0, 0, 0),
    "upper_arm": (0, 0, 0, np.pi / 2, 0, 0),
    "forearm": (-0.425, 0, 0, 0, 0, 0),
    "wrist_1": (-0.3922, 0, 0.1333, 0, 0, 0),
    "wrist_2": (0, -0.0997, 0, np.pi / 2, 0, 0),
    "wrist_3": (0, 0.0996, 0, np.pi / 2, np.pi, np.pi),
}


def _result(model, correction):
    return SimpleNamespace(extra={"robot_kinematics": {"model": model, "applied": correction is not None,
                                                       "correction": correction}})


def _origins(text):
    kin = yaml.safe_load(text)["kinematics"]
    return [tf.make_T(matrix_from_rpy([kin[s][k] for k in ("roll", "pitch", "yaw")]),
                      np.array([kin[s][k] for k in ("x", "y", "z")])) for s in SEGMENTS], kin["hash"]


def _fk(origins, q):
    T = np.eye(4)
    for O, qi in zip(origins, q):
        T = T @ O @ tf.make_T(tf.exp_so3(np.array([0.0, 0.0, qi])), np.zeros(3))
    return T


def test_nominal_ur5e_gives_the_descriptions_defaults():
    zero = {f"{k}{i}": {"value": 0.0, "sigma": 0.1} for k in ("a", "d") for i in range(1, 7)}
    origins, h = _origins(kinematics_yaml(_result("UR5e", zero)))
    for O, name in zip(origins, SEGMENTS):
        x, y, z, r, p, yw = UR5E_DEFAULT[name]
        ref = tf.make_T(matrix_from_rpy([r, p, yw]), np.array([x, y, z]))
        assert np.allclose(O, ref, atol=1e-12), name
    assert h


def test_estimated_corrections_reproduce_the_arms_forward_kinematics(tmp_path):
    rng = np.random.default_rng(3)
    corr = {}
    for i in range(1, 6):  # a6 and alpha6 have no place in the description (see the module)
        corr[f"a{i}"] = {"value": rng.normal(0, 0.5), "sigma": 0.2}
        corr[f"alpha{i}"] = {"value": rng.normal(0, 0.05), "sigma": 0.01}
    for i in range(1, 7):
        corr[f"d{i}"] = {"value": rng.normal(0, 0.5), "sigma": 0.2}
        corr[f"theta0{i}"] = {"value": rng.normal(0, 0.05), "sigma": 0.02}
    nominal = kinematics.UR5
    p = kinematics.DHParameters(
        a=tuple(np.add(nominal.a, [corr.get(f"a{i}", {"value": 0})["value"] * 1e-3 for i in range(1, 7)])),
        d=tuple(np.add(nominal.d, [corr[f"d{i}"]["value"] * 1e-3 for i in range(1, 7)])),
        alpha=tuple(np.add(nominal.alpha, [np.radians(corr.get(f"alpha{i}", {"value": 0})["value"])
                                           for i in range(1, 7)])),
        theta0=tuple(np.radians([corr[f"theta0{i}"]["value"] for i in range(1, 7)])))
    paths = write_ros2_exports(_result("UR5", corr), tmp_path)
    origins, _ = _origins(paths["ur_kinematics.yaml"].read_text())
    for q in rng.uniform(-np.pi, np.pi, (5, 6)):
        assert np.allclose(_fk(origins, q), kinematics.fk(q, p), atol=1e-12)
    assert not np.allclose(_fk(origins, np.zeros(6)), kinematics.fk(np.zeros(6), nominal), atol=1e-5)


def test_no_file_where_the_kinematics_were_not_estimated(tmp_path):
    assert write_ros2_exports(_result("UR5", None), tmp_path) == {}
    assert write_ros2_exports(SimpleNamespace(extra={}), tmp_path) == {}
    assert not list(tmp_path.iterdir())

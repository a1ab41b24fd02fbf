"""The driver factory: a contract-only simulated rig builds and runs; bad driver names and
impossible combinations are refused with messages that name the camera, the value and the fix."""

from __future__ import annotations

import sys
import types

import hybrid_handeye.drivers.factory as factory
import numpy as np
import pytest
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.factory import RigDrivers, build_rig_drivers
from hybrid_handeye.drivers.sim.camera import SimCamera
from hybrid_handeye.drivers.sim.example import example_rig
from hybrid_handeye.drivers.sim.robot import SimRobot


def _contract_only_rig() -> dict:
    """Only the keys docs/CONTRACT.md requires of a simulated rig (plus the board)."""
    ex = example_rig(640, 360)
    keep = ("mount", "driver", "true_pose", "intrinsics")
    return {"board": ex["board"], "robot": {"driver": "sim"},
            "cameras": {n: {k: c[k] for k in keep} for n, c in ex["cameras"].items()}}


def test_contract_only_sim_rig_builds_a_working_world():
    rig = _contract_only_rig()
    d = build_rig_drivers(rig)
    assert isinstance(d, RigDrivers) and d.simulated
    assert isinstance(d.robot, SimRobot)
    assert set(d.cameras) == {"wrist", "fixed"} and all(isinstance(c, SimCamera) for c in d.cameras.values())
    assert d.world.robot is d.robot and set(d.world.cameras) == {"wrist", "fixed"}
    with d:
        s = d.robot.state()
        assert not s.moving and s.fault is None
        # the arm starts where the wrist camera sees the first board placement, and so does the fixed one
        assert d.world.visible("wrist") == 1.0 and d.world.visible("fixed") == 1.0
        frame = d.cameras["wrist"].grab()
        assert frame.image.shape == (360, 640)
        np.testing.assert_allclose(d.world.truth()["fixed"]["matrix"], rig["cameras"]["fixed"]["true_pose"])
        assert d.cameras["fixed"].device_id() == "sim-fixed"
    with pytest.raises(DriverError, match="not connected"):
        d.robot.state()


def test_default_driver_is_sim_and_sim_settings_are_used():
    rig = _contract_only_rig()
    del rig["robot"]
    for c in rig["cameras"].values():
        del c["driver"]
    rig["robot"] = {"sim": {"time_scale": 50, "start_joints": [0.1, -1.9, 1.9, -1.571, -1.571, 0.0]}}
    d = build_rig_drivers(rig)
    assert d.robot.clock.time_scale == 50
    np.testing.assert_allclose(d.robot.snapshot().joints, [0.1, -1.9, 1.9, -1.571, -1.571, 0.0])


def test_operator_places_the_board_where_every_fixed_camera_sees_it():
    rig = _contract_only_rig()
    rig["cameras"]["fixed2"] = dict(rig["cameras"]["fixed"])
    T = np.array(rig["cameras"]["fixed"]["true_pose"])
    T[:3, 3] += [0.15, 0.05, 0.0]  # a second fixed camera a little to the side
    rig["cameras"]["fixed2"]["true_pose"] = T.tolist()
    d = build_rig_drivers(rig)
    w, op = d.world, d.operator
    rotations = []
    for g in range(5):
        Tb = op.place_board(g)
        np.testing.assert_allclose(w.T_base_board, Tb)
        for name in ("fixed", "fixed2"):
            assert w.visible(name) == 1.0
            assert w.sees_whole_board(name)
        tcp = w.suggest_tcp_for_board("wrist", near_joints=w.home_joints)
        assert w.visible("wrist", T_base_tcp=tcp) == 1.0
        assert d.robot.kin.ik(tcp, near=w.home_joints) is not None
        rotations.append(Tb[:3, :3])
    np.testing.assert_allclose(op.place_board(2), op.placements[2])  # idempotent per group
    with d.robot:
        d.robot.set_freedrive(True)
        T = d.robot.state().T_base_tcp.copy()
        T[:3, 3] += [0.0, 0.03, 0.02]
        op.hand_guide(T)  # the operator drags the arm
        d.robot.set_freedrive(False)
        # the reported pose carries reading noise (robot.sim.reading_noise); the pose the controller's
        # (calibrated) table gives for the joints the hand left the arm in is the dragged-to pose exactly
        np.testing.assert_allclose(d.robot.T_base_tcp_at(), T, atol=1e-9)
        np.testing.assert_allclose(d.robot.state().T_base_tcp, T, atol=2e-4)
    for i in range(5):
        for j in range(i):
            c = (np.trace(rotations[i] @ rotations[j].T) - 1) / 2
            assert np.degrees(np.arccos(np.clip(c, -1, 1))) >= 15.0  # varied orientations (min_rotation_deg)


@pytest.mark.parametrize("where", ["camera", "robot"])
def test_unknown_driver_names_are_refused(where):
    rig = _contract_only_rig()
    if where == "camera":
        rig["cameras"]["wrist"]["driver"] = "realsense"
        with pytest.raises(DriverError) as exc:
            build_rig_drivers(rig)
        msg = str(exc.value)
        assert "wrist" in msg and "realsense" in msg and "oak" in msg and "opencv" in msg and "sim" in msg
    else:
        rig["robot"]["driver"] = "kuka"
        with pytest.raises(DriverError, match="kuka.*sim, ur"):
            build_rig_drivers(rig)


def test_sim_camera_with_a_real_robot_is_refused_before_connecting():
    rig = _contract_only_rig()
    rig["robot"] = {"driver": "ur", "host": "192.0.2.1"}
    with pytest.raises(DriverError, match="camera 'wrist'.*driver: sim.*simulated robot"):
        build_rig_drivers(rig)


def test_hardware_drivers_are_loaded_lazily_with_name_and_config(monkeypatch):
    made = []

    class FakeOak:
        KEYS = ("mount", "driver", "device_id")  # what the factory checks the section against

        def __init__(self, name, cfg):
            made.append((name, cfg))

        @classmethod
        def check_config(cls, name, cfg):  # drivers.base.Camera's hook: the section checked, nothing built
            made.append(("check", name))

        @classmethod
        def share_hardware(cls, cameras):  # drivers.base.Camera's hook: a rig's cameras of one class
            made.append(("share", len(cameras)))

    class FakeUR:
        def __init__(self, cfg):
            made.append(("robot", cfg))

    monkeypatch.setitem(sys.modules, "hybrid_handeye.drivers.oak", types.SimpleNamespace(OakCamera=FakeOak))
    monkeypatch.setitem(sys.modules, "hybrid_handeye.drivers.ur", types.SimpleNamespace(URRobot=FakeUR))
    rig = {"board": {"type": "charuco"}, "robot": {"driver": "ur", "host": "10.0.0.2"},
           "cameras": {"cam1": {"mount": "fixed", "driver": "oak", "device_id": "1844"}}}
    d = build_rig_drivers(rig)
    assert made == [("check", "cam1"), ("robot", rig["robot"]), ("cam1", rig["cameras"]["cam1"]), ("share", 1)]
    assert d.world is None and d.operator is None and not d.simulated


def test_missing_hardware_driver_module_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(factory.CAMERA_DRIVERS, "opencv",
                        ("hybrid_handeye.drivers.no_such_driver_module", "OpenCVCamera"))
    rig = _contract_only_rig()
    rig["cameras"]["fixed"]["driver"] = "opencv"
    with pytest.raises(DriverError, match="camera 'fixed'.*opencv.*not available"):
        build_rig_drivers(rig)


def test_bad_sections_are_refused():
    with pytest.raises(DriverError, match="cameras"):
        build_rig_drivers({"board": {}, "robot": {"driver": "sim"}})
    with pytest.raises(DriverError, match="robot"):
        build_rig_drivers({"board": {}, "robot": "sim", "cameras": {"a": {"mount": "fixed"}}})


def test_bad_driver_name_through_the_cli_exits_2_with_a_message(tmp_path, capsys):
    import yaml
    from hybrid_handeye.acquire.cli import main

    rig = _contract_only_rig()
    rig["cameras"]["fixed"]["driver"] = "gige"
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig))
    assert main(["acquire", "--rig", str(path), "--out", str(tmp_path / "out.mcap")]) == 2
    err = capsys.readouterr().err
    assert "camera 'fixed'" in err and "gige" in err and "opencv" in err and "Traceback" not in err


def test_a_fixed_camera_out_of_the_robots_reach_is_reported():
    rig = _contract_only_rig()
    T = np.eye(4)
    T[:3, 3] = [3.0, 3.0, 1.0]  # 4 m away, looking horizontally further away
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    rig["cameras"]["fixed"]["true_pose"] = T.tolist()
    with pytest.raises(DriverError, match="no board pose.*true_pose"):
        build_rig_drivers(rig)


@pytest.mark.parametrize("where, value, field", [
    (("robot", "sim", "tiem_scale"), 5, "robot.sim.tiem_scale"),  # a typo is not silently ignored
    (("robot", "sim", "seed"), "abc", "robot.sim.seed"),
    (("robot", "sim", "realtime"), "no", "robot.sim.realtime"),  # bool("no") would be True
    (("robot", "sim", "operator", "max_tilt_deg"), "x", "robot.sim.operator.max_tilt_deg"),
    (("robot", "sim", "operator", "max_tilt"), 3, "robot.sim.operator.max_tilt"),
    (("robot", "sim", "operator"), [1], "robot.sim.operator"),
    (("cameras", "wrist", "sim", "noise_sigma"), "lots", "cameras.wrist.sim.noise_sigma"),
    (("cameras", "wrist", "sim", "noise_sigm"), 1.0, "cameras.wrist.sim.noise_sigm"),
    (("cameras", "wrist", "sim", "motion_blur"), "off", "cameras.wrist.sim.motion_blur"),
    (("cameras", "fixed", "sim", "motion_blur_samples"), 2.5, "cameras.fixed.sim.motion_blur_samples"),
    (("cameras", "fixed", "sim", "exposure_s"), -0.01, "cameras.fixed.sim.exposure_s"),
    (("board", "sim", "margin_m"), "x", "board.sim.margin_m"),
    (("robot", "tcp_offset"), "x", "robot.tcp_offset"),
])
def test_bad_simulation_settings_name_the_field(where, value, field):
    import copy

    rig = copy.deepcopy(example_rig(320, 240))
    node = rig
    for key in where[:-1]:
        node = node.setdefault(key, {})
    node[where[-1]] = value
    with pytest.raises(DriverError) as err:
        build_rig_drivers(rig)
    assert field in str(err.value) and "rig file" in str(err.value)


def test_a_true_pose_whose_last_row_is_not_0001_is_refused():
    import copy

    rig = copy.deepcopy(example_rig(320, 240))
    rig["cameras"]["wrist"]["true_pose"][3] = [0.5, 0.0, 0.0, 1.0]
    with pytest.raises(DriverError, match="true_pose.*last row"):
        build_rig_drivers(rig)

"""The rig file parser: the contract's keys, defaults, and a clear message for each mistake."""

import pytest
from hybrid_handeye.recordings.errors import RigFileError
from hybrid_handeye.recordings.rig import parse_rig

BASE = """
board: {type: charuco, squares: [7, 5], square_length_m: 0.04, marker_length_m: 0.03, dictionary: DICT_5X5_100}
robot: {driver: sim}
cameras:
  wrist:
    mount: wrist
    driver: sim
    true_pose: [[-1, 0, 0, 0], [0, -1, 0, 0.02], [0, 0, 1, -0.05], [0, 0, 0, 1]]
    intrinsics: {size: [640, 480], K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], dist: [0, 0, 0, 0, 0]}
"""


def test_contract_rig_parses():
    rig = parse_rig(BASE)
    assert rig.board.squares == (7, 5) and rig.board.inner_corners == (6, 4)
    c = rig.cameras["wrist"]
    assert c.mount == "wrist" and c.parent == "tcp" and c.intrinsics.size == (640, 480)
    assert c.true_pose[1, 3] == pytest.approx(0.02)
    assert rig.is_simulated and rig.wrist_cameras() == ["wrist"] and rig.fixed_cameras() == []


@pytest.mark.parametrize("old,new,field", [
    ("true_pose: [[-1, 0, 0, 0], [0, -1, 0, 0.02], [0, 0, 1, -0.05], [0, 0, 0, 1]]", "true_pose: identity",
     "true_pose"),
    ("[0, 0, 1, -0.05], [0, 0, 0, 1]]", "[0, 0, 1, -0.05], [0, 0, 1, 1]]", "true_pose"),
    ("[0, -1, 0, 0.02]", "[0, -2, 0, 0.02]", "true_pose"),
    ("size: [640, 480]", "size: [640.5, 480]", "intrinsics"),
    ("size: [640, 480]", "size: [wide, 480]", "intrinsics"),
    ("dist: [0, 0, 0, 0, 0]", "dist: [0, 0, 0]", "dist"),
    ("mount: wrist", "mount: elbow", "mount"),
    ("squares: [7, 5]", "squares: [7]", "squares"),
    ("square_length_m: 0.04", "square_length_m: -0.04", "square_length_m"),
    ("marker_length_m: 0.03", "marker_length_m: 0.05", "marker_length_m"),
    ("dictionary: DICT_5X5_100", "dictionary: 5x5", "dictionary"),
    ("type: charuco", "type: circles", "board.type"),
])
def test_each_mistake_names_its_field(old, new, field):
    assert old in BASE
    with pytest.raises(RigFileError, match=field):
        parse_rig(BASE.replace(old, new, 1))


def test_sim_camera_without_intrinsics_and_bad_yaml():
    with pytest.raises(RigFileError, match="intrinsics"):
        parse_rig(BASE.split("    intrinsics")[0])
    with pytest.raises(RigFileError, match="not valid YAML.*line 3, column 1"):
        parse_rig("board:\n  squares: [7, 5\n")


def test_a_key_given_twice_is_refused_with_its_line_not_dropped():
    two_wrists = BASE + "  wrist:\n    mount: fixed\n    driver: sim\n"
    with pytest.raises(RigFileError) as e:
        parse_rig(two_wrists)
    msg = str(e.value)
    assert "line 10:" in msg and "'wrist' is given twice in 'cameras' (first at line 5)" in msg
    assert "Give each camera its own name" in msg
    two_mounts = BASE.replace("    mount: wrist\n", "    mount: wrist\n    mount: fixed\n")
    with pytest.raises(RigFileError, match=r"line 7: the key 'mount' is given twice in 'cameras.wrist' \(first at "
                                           r"line 6\).*keep one of them"):
        parse_rig(two_mounts)
    with pytest.raises(RigFileError, match="'robot' is given twice at the top level"):
        parse_rig(BASE + "robot: {driver: ur}\n")
    # the same key in different mappings, and a flow mapping, are fine
    rig = parse_rig(BASE + "  fixed: {mount: fixed, driver: sim, intrinsics: {size: [640, 480], "
                           "K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], dist: [0, 0, 0, 0, 0]}}\n")
    assert rig.fixed_cameras() == ["fixed"] and rig.wrist_cameras() == ["wrist"]


def test_every_mistake_of_a_rig_file_is_named_in_one_run(tmp_path, capsys):
    from hybrid_handeye.acquire.cli import main

    bad = BASE.replace("squares: [7, 5]", "squares: [7]").replace("mount: wrist", "mount: elbow")
    bad += "  fixed: {mount: fixed, driver: sim, true_pose: identity}\n"
    with pytest.raises(RigFileError) as e:
        parse_rig(bad)
    assert len(e.value.problems) == 3
    for says in ("board.squares", "camera 'wrist': mount is 'elbow'", "camera 'fixed': true_pose"):
        assert says in str(e.value)
    # the session's sections: five mistakes in three sections, all in one message, exit 2
    rig = tmp_path / "rig.yaml"
    rig.write_text(BASE + "plan: {groups: 0, moves_per_group: 5000, min_angle_deg: abc}\n"
                          "motion: {speed_m_s: -1, allow: 'yes'}\ncapture: {settle_s: -2, colour: red}\n")
    assert main(["acquire", "--rig", str(rig), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"rig file {rig} has 7 problems" in err and "Traceback" not in err
    for says in ("plan.groups is 0", "plan.moves_per_group is 5000; it must be in [1, 100]", "plan.min_angle_deg",
                 "motion.speed_m_s is -1.0", "motion.allow must be true or false", "capture.settle_s is -2.0",
                 "unknown key capture.colour"):
        assert says in err, says

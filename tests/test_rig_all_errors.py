"""A rig file with many mistakes is fixed in one run: every command that reads it names all of
its problems at once (the rig parser's, the session's and the drivers'), each with the key, its
line, the problem and the fix, exit status 2 and no traceback."""

from __future__ import annotations

import re

import pytest
from hybrid_handeye.acquire import cli

# Every line a mistake is on is marked with "# <- name"; the expected message parts follow.
BAD_RIG = """\
board:
  type: charuco
  squares: [7, 5]
  marker_length_m: 0.03          # <- missing: square_length_m is required
  dictionary: DICT_5X5_100
robot:
  driver: sim
  sim:
    time_scale: -3               # <- robot_range
cameras:
  wrist:
    mount: wrist
    exposur_us: 5000             # <- camera_key
    true_pose: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.05], [0, 0, 0, 1]]
    intrinsics:
      size: [1280, 720]
      K: [[910.0, 0, 641.5], [0, 908.0, 358.7], [0, 0, 1]]
      dist: [0, 0, 0, 0, 0]
  fixed:
    mount: fixed
    mount: wrist                 # <- duplicate
    true_pose: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.0], [0, 0, 0, 1]]
    intrinsics:
      size: [1280, 720]
      K: [[1050.0, 0, 636.2], [0, 1049.0, 362.4], [0, 0, 1]]
      dist: [0, 0, 0, 0, 0]
plan:
  grups: 3                       # <- plan_key
  min_angle_deg: 120             # <- range
capture:
  max_reprojection_px: one       # <- type
motion:
  workspace_box_m:
    min: [0.5, -0.5, 0.0]        # <- limits
    max: [-0.5, 0.5, 0.8]
"""

# name -> the words its message must hold (the key, the problem, the fix)
EXPECTED = {
    "duplicate": ["the key 'mount' is given twice in 'cameras.fixed'", "keep one of them"],
    "missing": ["board.square_length_m", "square_length_m: 0.04"],
    "camera_key": ["cameras.wrist.exposur_us", "did you mean exposure_us?", "Fix or remove it"],
    "robot_range": ["robot.sim.time_scale is -3.0", "must be > 0"],
    "plan_key": ["unknown key plan.grups (did you mean groups?)", "the plan section takes"],
    "range": ["plan.min_angle_deg is 120.0", "must be in (0, 90]"],
    "type": ["capture.max_reprojection_px must be a finite number, got 'one'"],
    "limits": ["motion.workspace_box_m.min must be below .max on every axis"],
}
# (a check across keys of one section, as the box's, needs the section's keys to parse: a wrong type
# there is named first, the box once it is fixed)
# the rig parser's own checks (board, cameras, keys given twice): all a command that reads only
# the board and cameras (board, calibrate --rig) finds
PARSER = ("duplicate", "missing")
DRIVERS = ("duplicate", "camera_key", "robot_range")  # what sim-robot --rig reads (the robot and cameras)


def _line(name: str) -> int:
    return next(i for i, line in enumerate(BAD_RIG.splitlines(), 1) if line.endswith(f"# <- {name}"))


def _problems(err: str) -> list[str]:
    """The listed problems of one error message (``- line N: ...``), in order."""
    assert "Traceback" not in err
    return [p.strip() for p in re.findall(r"^- (.*)$", err, flags=re.M)]


def _assert_named(problems: list[str], names) -> None:
    for name in names:
        hits = [p for p in problems if all(words in p for words in EXPECTED[name])]
        assert len(hits) == 1, (name, problems)
        line = _line(name) if name != "missing" else 1  # a missing key: its section's line
        assert hits[0].startswith(f"line {line}: "), (name, hits[0])


@pytest.fixture
def bad_rig(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(BAD_RIG)
    return path


@pytest.mark.parametrize("extra", [["--dry-run"], ["--out", "REC.mcap"], ["--freedrive", "--dry-run"]])
def test_acquire_names_every_problem_of_the_rig_file_in_one_run(bad_rig, capsys, monkeypatch, extra):
    from hybrid_handeye.drivers import factory

    monkeypatch.chdir(bad_rig.parent)
    monkeypatch.setattr(factory, "build_rig_drivers", lambda raw: pytest.fail("the drivers were built"))
    assert cli.main(["acquire", "--rig", str(bad_rig), *extra]) == 2
    err = capsys.readouterr().err
    assert f"rig file {bad_rig} has {len(EXPECTED)} problems" in err, err
    problems = _problems(err)
    assert len(problems) == len(EXPECTED)
    _assert_named(problems, EXPECTED)
    assert not (bad_rig.parent / "REC.mcap").exists()


def test_a_plan_the_motion_envelope_forbids_is_listed_beside_the_other_problems(tmp_path, capsys):
    rig = tmp_path / "cell.yaml"  # the plan parses, so its smallest turn is checked against the envelope
    text = BAD_RIG.replace("  grups: 3                       # <- plan_key\n", "").replace(
        "  min_angle_deg: 120             # <- range\n", "").replace(
        "    min: [0.5, -0.5, 0.0]        # <- limits", "    min: [-0.6, -0.5, 0.0]").replace(
        "motion:\n", "motion:\n  max_rotation_from_start_deg: 2   # <- envelope\n")
    rig.write_text(text)
    assert cli.main(["acquire", "--rig", str(rig), "--dry-run"]) == 2
    problems = _problems(capsys.readouterr().err)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.endswith("# <- envelope"))
    assert any(p.startswith(f"line {line}: motion.max_rotation_from_start_deg (2) is below plan.floor_angle_deg")
               for p in problems), problems
    assert len(problems) == len(EXPECTED) - 2  # plan_key, range and limits gone, the envelope's in their place
    # a freedrive session plans no turn: the envelope is no problem there
    assert cli.main(["acquire", "--rig", str(rig), "--dry-run", "--freedrive"]) == 2
    problems = _problems(capsys.readouterr().err)
    assert len(problems) == len(EXPECTED) - 3 and not any("floor_angle_deg" in p for p in problems)


def test_board_and_calibrate_name_every_problem_of_the_board_and_cameras(bad_rig, tmp_path, capsys):
    from hybrid_handeye.recordings.errors import RigFileError
    from hybrid_handeye.recordings.rig import load_bag_rig

    assert cli.main(["board", "--rig", str(bad_rig), "--out", str(tmp_path / "board.pdf")]) == 2
    problems = _problems(capsys.readouterr().err)
    assert len(problems) == len(PARSER)
    _assert_named(problems, PARSER)
    assert not (tmp_path / "board.pdf").exists()
    folder = tmp_path / "capture"  # a capture folder's rig.yaml is read the same way
    (folder / "images" / "wrist").mkdir(parents=True)
    (folder / "rig.yaml").write_text(BAD_RIG)
    (folder / "samples.csv").write_text("sample,group,x,y,z,rx,ry,rz\n")
    assert cli.main(["calibrate", str(folder), "--out", str(tmp_path / "cal")]) == 2
    err = capsys.readouterr().err
    problems = _problems(err)
    assert len(problems) == len(PARSER), err
    _assert_named(problems, PARSER)
    assert not (tmp_path / "cal").exists()
    # a ROS 2 bag's rig file (calibrate BAG --rig): the board's, each camera's and every key given twice
    bag_rig = tmp_path / "bag_rig.yaml"
    bag_rig.write_text(BAG_RIG)
    with pytest.raises(RigFileError) as info:
        load_bag_rig(bag_rig)
    problems = _problems(str(info.value))
    assert len(problems) == 4, problems
    assert problems[0].startswith("line 7: the key 'topic' is given twice in 'cameras.wrist' (first at line 6)")
    assert problems[1].startswith("line 1: the board section lacks board.square_length_m")
    assert problems[2].startswith("line 8: unknown key cameras.wrist.moutn (did you mean mount?)")
    assert problems[3].startswith("line 9: cameras.fixed.topic is missing; it is required")


BAG_RIG = """\
board:
  type: charuco
  squares: [7, 5]
cameras:
  wrist:
    topic: /wrist/image_raw
    topic: /wrist/image_rect
    moutn: wrist
  fixed:
    mount: fixed
"""


def test_sim_robot_names_every_problem_of_the_robot_and_cameras(bad_rig, capsys):
    assert cli.main(["sim-robot", "--rig", str(bad_rig), "--duration", "0.1"]) == 2
    problems = _problems(capsys.readouterr().err)
    assert len(problems) == len(DRIVERS), problems
    _assert_named(problems, DRIVERS)


def test_a_real_cells_rig_names_its_hardware_drivers_problems_in_the_same_run(tmp_path, capsys, monkeypatch):
    """The shipped two-OAK cell with a UR setting out of range, an OAK camera's fps out of range
    and a misspelt key, and an OpenCV camera whose resolution is not its intrinsics' size: all
    named at once, before anything connects."""
    from pathlib import Path

    import yaml
    from hybrid_handeye.drivers import factory

    monkeypatch.setattr(factory, "build_rig_drivers", lambda raw: pytest.fail("the drivers were built"))
    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "examples" / "ur5_two_oak.yaml").read_text())
    raw["robot"]["stale_timeout_s"] = 0
    raw["cameras"]["wrist"].update(fps=-10, exposur_us=100)
    raw["cameras"]["side"] = {"mount": "fixed", "driver": "opencv", "device": 0, "resolution": [640, 480],
                              "intrinsics": {"size": [1280, 720], "K": [[900, 0, 640], [0, 900, 360], [0, 0, 1]],
                                             "dist": [0, 0, 0, 0, 0]}}
    rig = tmp_path / "cell.yaml"
    rig.write_text(yaml.safe_dump(raw, sort_keys=False))
    assert cli.main(["acquire", "--rig", str(rig), "--dry-run"]) == 2
    problems = _problems(capsys.readouterr().err)
    text = rig.read_text().splitlines()

    def line(key, after=0):
        return next(i for i, t in enumerate(text, 1) if i > after and t.strip().startswith(key))

    side = line("side:")
    assert sorted(problems) == sorted([
        f"line {line('stale_timeout_s:')}: robot.stale_timeout_s is 0.0; it must be > 0.",
        f"line {line('fps:')}: cameras.wrist.fps is -10.0; it must be in (0, 120].",
        next(p for p in problems if p.startswith(f"line {line('exposur_us:')}: unknown key cameras.wrist.exposur_us "
                                                  "(did you mean exposure_us?)")),
        next(p for p in problems if p.startswith(f"line {line('resolution:', side)}: cameras.side.resolution "
                                                  "[640, 480] differs from cameras.side.intrinsics.size")),
    ]), problems

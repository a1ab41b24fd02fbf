"""The simulated operator and start pose for any physically possible cell layout (issue 12): the
board goes where every fixed camera sees it whole and big enough and the arm reaches it, the arm
starts facing it, and a layout with no such place says which constraint fails."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.factory import build_rig_drivers
from hybrid_handeye.drivers.sim.example import _look_at, example_rig

# (fixed camera position, the point it looks at), base frame, metres
FAR_SIDE = ([-1.4, 0.3, 0.8], [-0.45, 0.0, 0.1])  # across the cell, 1.2 m from the work area, looking back
BEHIND = ([1.1, 0.6, 0.8], [0.35, 0.15, 0.1])  # behind the robot: the arm turns round to the work area


def _rig(fixed_look):
    raw = example_rig()
    raw["cameras"]["fixed"]["true_pose"] = _look_at(*fixed_look)
    return raw


def _fill(world, cam, T_base_board):
    i = world.cameras[cam].intrinsics()
    uv, _ = world.project(cam, world.board.outline(), world.T_camera_board(cam, T_base_board=T_base_board))
    return max(np.ptp(uv[:, 0]) / i.width, np.ptp(uv[:, 1]) / i.height)


@pytest.mark.parametrize("layout", [FAR_SIDE, BEHIND], ids=["far-side", "behind"])
def test_the_operator_places_the_board_for_a_fixed_camera_anywhere_in_the_cell(layout):
    d = build_rig_drivers(_rig(layout))
    w, op = d.world, d.operator
    # the start pose faces the first board: the wrist camera sees it whole
    assert w.visible("wrist", T_base_tcp=w.robot.T_base_tcp_at()) == 1.0
    boards = [op.place_board(g) for g in range(3)]
    for T in boards:
        assert w.sees_whole_board("fixed", margin_frac=0.03, max_angle_deg=50.0, T_base_board=T)
        assert 0.1 <= _fill(w, "fixed", T) <= 0.6
        T_tcp = w.suggest_tcp_for_board("wrist", T, near_joints=w.home_joints)  # the arm reaches a view of it
        q = w.robot.kin.ik(T_tcp, near=w.home_joints)
        assert q is not None and np.max(np.abs(q - w.home_joints)) <= 2.0
    angles = [np.degrees(np.arccos(np.clip((np.trace(a[:3, :3] @ b[:3, :3].T) - 1) / 2, -1, 1)))
              for i, a in enumerate(boards) for b in boards[:i]]
    assert min(angles) > 5.0  # varied board poses


def test_a_short_session_runs_on_the_far_side_layout(tmp_path):
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.recordings.rig import parse_rig

    raw = _rig(FAR_SIDE)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500}}
    raw["capture"] = {"settle_s": 0.0}
    raw["plan"] = {"groups": 1, "moves_per_group": 4}
    s = run_session(parse_rig(raw), tmp_path / "far.mcap", progress=lambda line: None)
    assert s.groups_completed == 1 and s.accepted["fixed"] >= 4 and s.accepted["wrist"] >= 4


@pytest.mark.parametrize("layout, words", [
    (([-6.5, 0.3, 1.5], [-0.45, 0.0, 0.1]), "too small in camera 'fixed'"),  # 6.2 m away
    (([3.0, 3.0, 0.8], [3.0, 3.5, 0.0]), "not reachable by the arm for wrist camera 'wrist'"),  # out of reach
])
def test_an_impossible_layout_names_the_constraint_that_fails(layout, words):
    with pytest.raises(DriverError) as err:
        build_rig_drivers(_rig(layout))
    assert words in str(err.value) and "found no board pose" in str(err.value)


# issue 19: a fixed 1080p camera (f 1000 px) about 1.1 m from the base, across the work area
# looking back at it, and a 10 x 7 board of 25 mm squares: the operator used to place the board
# where it fits the image but the detector finds too few corners (17-21 of 54), and the session
# ended after 3 placements
ACROSS_1080P = ([-1.1, 0.3, 0.8], [-0.3, 0.0, 0.1])


def _across_1080p_rig():
    raw = example_rig(1920, 1080)
    raw["board"] = {"type": "charuco", "squares": [10, 7], "square_length_m": 0.025, "marker_length_m": 0.018,
                    "dictionary": "DICT_5X5_100", "legacy_pattern": False}
    raw["cameras"]["fixed"]["true_pose"] = _look_at(*ACROSS_1080P)
    raw["cameras"]["fixed"]["intrinsics"]["K"] = [[1000.0, 0, 960.0], [0, 1000.0, 540.0], [0, 0, 1]]
    return raw


def test_the_operator_places_the_board_where_the_detector_finds_it():
    from hybrid_handeye.calibrate.detect import BoardDetector
    from hybrid_handeye.recordings.rig import parse_rig

    raw = _across_1080p_rig()
    d = build_rig_drivers(raw)
    w, op = d.world, d.operator
    detector = BoardDetector(parse_rig(raw).board)  # the calibration's own detector, fallbacks and all
    for g in range(3):
        op.place_board(g)
        img = w.cameras["fixed"].renderer().render(w.T_camera_board("fixed"), w.board_illumination())
        found = detector(img)
        assert found is not None and found.count >= 0.6 * 54, (g, None if found is None else found.count)


def test_a_session_completes_on_the_far_1080p_cell(tmp_path):
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.recordings.rig import parse_rig

    raw = _across_1080p_rig()
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500}}
    raw["capture"] = {"settle_s": 0.0}
    raw["plan"] = {"groups": 2, "moves_per_group": 4}
    s = run_session(parse_rig(raw), tmp_path / "far1080.mcap", progress=lambda line: None)
    assert s.groups_completed == 2 and s.accepted["fixed"] >= 8 and s.accepted["wrist"] >= 8
    assert s.events.get("skip", 0) == 0  # no move refused by the robot or the gate


def test_a_placement_asked_again_goes_elsewhere_and_stays_there():
    """The same group gives the same board pose (a resumed or repeated call); a higher attempt (the
    session saw the last placement badly) moves the board to another pose meeting the same
    constraints, and that one is kept for that attempt."""
    d = build_rig_drivers(_rig(FAR_SIDE))
    w, op = d.world, d.operator
    first = op.place_board(1)
    assert np.array_equal(op.place_board(1), first)
    again = op.place_board(1, attempt=1)
    assert np.linalg.norm(again[:3, 3] - first[:3, 3]) > 1e-3 or not np.allclose(again[:3, :3], first[:3, :3])
    assert w.sees_whole_board("fixed", margin_frac=0.03, max_angle_deg=50.0, T_base_board=again)
    assert np.array_equal(w.T_base_board, again)
    assert np.array_equal(op.place_board(1, attempt=1), again)


def test_a_session_whose_first_placement_the_wrist_camera_cannot_be_turned_to_places_again(tmp_path):
    """Issue 19's example rig with arm seed 100: the operator's first board pose for one group is
    one the wrist camera cannot be turned to inside the rig's motion envelope. The session asks
    for another placement, the operator puts the board elsewhere, and the session completes
    (before, the operator put it back in the same place three times and the session stopped)."""
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.recordings.reader import open_recording
    from hybrid_handeye.recordings.rig import parse_rig

    from tests.support.layouts import emulated_rig, simulated

    raw = simulated(emulated_rig("example"))
    raw["robot"]["sim"] = {**raw["robot"]["sim"], "seed": 100}
    raw["cameras"] = {k: {**v, "sim": {**(v.get("sim") or {}), "seed": 10000 + i}}
                      for i, (k, v) in enumerate(raw["cameras"].items())}
    out = tmp_path / "s100.mcap"
    s = run_session(parse_rig(raw), out, progress=lambda line: None)
    assert s.groups_completed == 5
    with open_recording(out) as rec:
        retries = [e for e in rec.events() if e.kind == "retry" and "placement" in e.message]
    assert retries, "the seed no longer needs a second placement: pick another that does"

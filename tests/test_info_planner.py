"""The information planner: its information model (calibrate/design.py), its choices
(acquire/info_planner.py) and the session with ``plan.strategy: information``."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.info_planner import choose_moves
from hybrid_handeye.acquire.live_estimate import estimate, target_reached
from hybrid_handeye.acquire.planner import BoardView, PlanSettings, plan_group, rotate_about_point
from hybrid_handeye.acquire.session import Session
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.design import (
    PRIOR_M,
    PRIOR_RAD,
    CameraModel,
    Design,
    arm_jacobian,
    pose_information,
    sigma_of,
)
from hybrid_handeye.drivers.sim.example import example_rig
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.rig import BoardSpec, parse_rig

from tests.support.synthetic import look_at

BOARD = BoardSpec(type="charuco", squares=(7, 5), square_length_m=0.04, marker_length_m=0.03,
                  dictionary="DICT_5X5_100")
POINTS = object_points(BOARD)[1]
CAM = CameraModel(np.array([[910.0, 0, 640], [0, 910.0, 360], [0, 0, 1]]), (1280, 720))


def _scene():
    """A wrist camera 0.45 m above a board on the table, a fixed camera looking at it."""
    X = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, np.pi / 2])), [0.002, -0.075, 0.035])
    W = tf.make_T(tf.exp_so3(np.array([np.pi, 0.0, 0.0])), [0.4, -0.1, 0.0])
    centre = tf.transform_points(W, BOARD.centre()[None])[0]
    T_cam = look_at(centre + [0, 0, 0.45], centre, up=(1, 0, 0))
    Y = look_at(centre + [-0.5, 0.5, 0.6], centre)
    view = BoardView(tf.inv_T(T_cam) @ W, BOARD.size_m, POINTS, CAM.K, CAM.size)
    return X, Y, W, T_cam @ tf.inv_T(X), view, centre


def _tangent(T, T0):
    """``[dphi, dt]`` of ``T`` against ``T0`` (R = exp(dphi) R0, t = t0 + dt)."""
    return np.r_[tf.log_so3(T[:3, :3] @ T0[:3, :3].T), T[:3, 3] - T0[:3, 3]]


def test_pose_information_is_the_pixels_gauss_newton_information():
    X, Y, W, T_home, view, _ = _scene()
    T0 = view.T_cam_board
    info = pose_information(T0, POINTS, CAM, 0.5)

    def uv(T):
        P = tf.transform_points(T, POINTS)
        return (P[:, :2] / P[:, 2:] @ CAM.K[:2, :2].T + CAM.K[:2, 2]).ravel()

    J = np.zeros((2 * len(POINTS), 6))
    h = 1e-7
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        Tp = tf.make_T(tf.exp_so3(e[:3]) @ T0[:3, :3], T0[:3, 3] + e[3:])
        Tm = tf.make_T(tf.exp_so3(-e[:3]) @ T0[:3, :3], T0[:3, 3] - e[3:])
        J[:, k] = (uv(Tp) - uv(Tm)) / (2 * h)
    np.testing.assert_allclose(info, J.T @ J / 0.25, rtol=1e-5, atol=1e-6 * np.abs(info).max())
    # a board outside the image gives nothing
    assert not pose_information(tf.make_T(t=[5.0, 0, 0.5]) @ T0, POINTS, CAM, 0.5).any()


def test_arm_jacobian_is_the_wrist_pose_change_per_tool_frame_arm_error():
    X, Y, W, A, view, _ = _scene()
    B0 = tf.inv_T(X) @ tf.inv_T(A) @ W
    M = arm_jacobian(X, B0)
    h = 1e-7
    for k in range(6):
        u = np.zeros(6)
        u[k] = h
        A_true = A @ tf.make_T(tf.exp_so3(u[3:]), u[:3])  # t + R v, R exp(w)
        np.testing.assert_allclose(_tangent(tf.inv_T(X) @ tf.inv_T(A_true) @ W, B0) / h, M[:, k], atol=1e-5)


def test_more_moves_never_raise_the_expected_sigma():
    X, Y, W, T_home, view, _ = _scene()
    d = Design(X, Y, POINTS, CAM, CAM)
    pool = plan_group(T_home, X, view, PlanSettings(), lambda T: None, rng=0, n=20).targets
    plan = choose_moves(d, W, pool, 10, None)
    scores = [s.score(1.0, 0.1) for s in plan.predicted[2:]]
    assert len(plan.targets) == 10 and all(b <= a * (1 + 1e-9) for a, b in zip(scores, scores[1:], strict=False))
    # a second board pose shrinks the fixed camera's 1-sigma, which one board pose leaves to one view
    before = d.sigma()
    W2 = tf.make_T(tf.exp_so3(np.array([0.3, 0.0, 0.0])), [0.05, 0.0, 0.0]) @ W
    choose_moves(d, W2, pool, 5, None)
    assert d.sigma().t_Y_mm < 0.9 * before.t_Y_mm


def test_after_rotations_about_one_axis_the_next_move_turns_about_the_missing_direction():
    """The first group turned the wrist camera only about its optical axis: the next move the
    planner picks among turns about x, y and z of the camera turns about a direction across it."""
    X, Y, W, T_home, view, centre = _scene()
    R_cam = (T_home @ X)[:3, :3]
    z = R_cam[:, 2]
    d = Design(X, Y, POINTS, CAM, CAM)
    first = [rotate_about_point(T_home, z, np.radians(a), centre) for a in (-30, -15, 0, 15, 30)]
    for T in first:
        d.add(T, W)
    W2 = tf.make_T(tf.exp_so3(np.array([0.0, 0.2, 0.0])), [0.0, 0.05, 0.0]) @ W  # the next board pose
    axes = {"x": R_cam[:, 0], "y": R_cam[:, 1], "z": z}
    cands, names = [], []
    for name, ang in (("z", -25), ("z", -12), ("x", 20), ("z", 12), ("y", -20), ("z", 25)):
        cands.append(rotate_about_point(T_home, axes[name], np.radians(ang), centre))
        names.append(name)
    home2 = [rotate_about_point(T_home, z, np.radians(a), centre) for a in (0, 25)]
    for T in home2:  # the new board pose seen from two turns about the same axis again
        d.add(T, W2)
    plan = choose_moves(d, W2, cands, 1, None)
    chosen = names[next(i for i, T in enumerate(cands) if np.allclose(T, plan.targets[0]))]
    assert chosen in ("x", "y")


def test_the_planner_only_proposes_candidates_that_passed_the_checks():
    X, Y, W, T_home, view, _ = _scene()
    refused = []

    def admissible(T):  # an envelope: nothing more than 0.05 m off the home pose in base x
        if abs(T[0, 3] - T_home[0, 3]) > 0.05:
            refused.append(T)
            return "outside motion.workspace_box_m"
        return None

    pool = plan_group(T_home, X, view, PlanSettings(), admissible, rng=1, n=30).targets
    plan = choose_moves(Design(X, Y, POINTS, CAM, CAM), W, pool, 10, None)
    assert refused and plan.targets
    for T in plan.targets:
        assert admissible(T) is None and any(np.allclose(T, P) for P in pool)


class _LegChecker:
    """A path checker that refuses every move turning the tool by more than ``max_deg`` (as the real
    one refuses a leg whose joints would turn too fast): the verdict's ``ok``, ``reason``, ``q_end``."""

    def __init__(self, max_deg: float):
        self.max_deg = max_deg
        self.legs: list[tuple[np.ndarray, np.ndarray]] = []

    def check(self, q_from, T_to, T_from):
        from types import SimpleNamespace

        self.legs.append((T_from, T_to))
        turn = np.degrees(tf.rotation_angle(T_to[:3, :3] @ T_from[:3, :3].T))
        ok = turn <= self.max_deg
        return SimpleNamespace(ok=ok, reason=None if ok else f"turns {turn:.0f} deg", q_end=np.zeros(6))


def _legs(T_home, targets):
    poses = [T_home] + list(targets)
    return [np.degrees(tf.rotation_angle(b[:3, :3] @ a[:3, :3].T)) for a, b in zip(poses, poses[1:])]


def test_the_planner_visits_its_moves_only_along_paths_the_checker_passes():
    """The moves are chosen greedily, so they are visited in another order than the candidates'
    (which the geometric plan checked in its own order): each pick's way from the move before it
    must pass the checker, or the motion gate refuses it in the session."""
    from types import SimpleNamespace

    from hybrid_handeye.acquire.planner import PathStart

    X, Y, W, T_home, view, _ = _scene()
    pool = plan_group(T_home, X, view, PlanSettings(), lambda T: None, rng=3, n=30).targets
    free = choose_moves(Design(X, Y, POINTS, CAM, CAM), W, pool, 10, None)
    assert max(_legs(T_home, free.targets)) > 40  # unchecked, the greedy order turns far between moves
    checker = _LegChecker(40.0)
    plan = choose_moves(Design(X, Y, POINTS, CAM, CAM), W, pool, 10, None,
                        path=PathStart(T_home, np.zeros(6), checker))
    assert len(plan.targets) == 10 and max(_legs(T_home, plan.targets)) <= 40
    assert any("passed over" in n for n in plan.notes)
    # and the way back home from the last move: checked, said (the session then leaves the arm there)
    last = plan.targets[-1]
    assert plan.returns_home == (_legs(last, [T_home])[0] <= 40)
    homeless = _LegChecker(40.0)
    homeless.check = lambda q, T_to, T_from, c=homeless.check: (
        SimpleNamespace(ok=False, reason="no way home", q_end=None) if np.allclose(T_to, T_home)
        else c(q, T_to, T_from))
    plan = choose_moves(Design(X, Y, POINTS, CAM, CAM), W, pool, 10, None,
                        path=PathStart(T_home, np.zeros(6), homeless))
    assert len(plan.targets) == 10 and not plan.returns_home


def test_min_gain_ends_a_group_early_but_not_before_three_moves():
    X, Y, W, T_home, view, _ = _scene()
    pool = plan_group(T_home, X, view, PlanSettings(), lambda T: None, rng=2, n=30).targets
    d = Design(X, Y, POINTS, CAM, CAM)
    choose_moves(d, W, pool, 10, None)
    W2 = tf.make_T(tf.exp_so3(np.array([0.25, 0.0, 0.0])), [0.03, 0.0, 0.0]) @ W
    plan = choose_moves(d, W2, pool, 10, None, min_gain=0.5)
    assert 3 <= len(plan.targets) < 10 and "group ended" in plan.notes[-1]
    # without min_gain a group always gets its moves
    W3 = tf.make_T(tf.exp_so3(np.array([0.0, 0.25, 0.0])), [0.0, 0.03, 0.0]) @ W
    assert len(choose_moves(d, W3, pool, 10, None).targets) == 10


def _rig(**plan):
    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500, "clock": "virtual"}}
    raw["capture"] = {"settle_s": 0.0}
    raw["plan"] = dict(plan)
    return raw


def test_information_session_moves_only_inside_the_envelope(tmp_path):
    raw = _rig(groups=2, moves_per_group=5, strategy="information", candidates=15)
    raw["motion"] = {"max_distance_from_start_m": 0.25, "max_rotation_from_start_deg": 40}
    lines = []
    session = Session(parse_rig(copy.deepcopy(raw)), tmp_path / "info.mcap", progress=lines.append)
    summary = session.run()
    assert summary.groups_completed == 2, lines
    assert any("information plan" in ln for ln in lines)
    rec = open_recording(tmp_path / "info.mcap")
    T0 = np.asarray(rec.meta.extra["T_base_tcp_start"], float)
    T0 = tf.T_from_pose6(T0)
    for s in rec.samples(load_images=False):
        assert np.linalg.norm(s.T_base_tcp[:3, 3] - T0[:3, 3]) <= 0.25 + 2e-3
        assert np.degrees(tf.rotation_angle(s.T_base_tcp[:3, :3] @ T0[:3, :3].T)) <= 40 + 0.5


@pytest.mark.parametrize("strategy", ["geometric", "information"])
def test_target_stops_at_the_move_that_reaches_it(tmp_path, strategy):
    raw = _rig(groups=4, moves_per_group=6, strategy=strategy, candidates=12)
    target = 1.2  # mm: reached inside the second group on this rig (the arm's share is ~0.7 mm)
    session = Session(parse_rig(raw), tmp_path / "t.mcap", progress=lambda line: None, target_sigma_mm=target)
    summary = session.run()
    assert summary.stopped_early
    rec = open_recording(tmp_path / "t.mcap")
    samples = rec.samples(load_images=False)
    reached = [target_reached([estimate(samples[:k], "wrist", "fixed", robot=rec.meta.robot)], target, None)
               for k in range(1, len(samples) + 1)]
    first = reached.index(True) + 1
    assert len(samples) - first in (0, 1)  # stopped within one move of reaching it
    assert len(samples) < 4 * 6


def test_validation_moves_are_recorded_but_never_solved_with(tmp_path):
    from hybrid_handeye.calibrate.dataset import LoadOptions, load_recording

    raw = _rig(groups=2, moves_per_group=4, validation_moves=2, candidates=12)
    lines = []
    session = Session(parse_rig(raw), tmp_path / "v.mcap", progress=lines.append)
    summary = session.run()
    rec = open_recording(tmp_path / "v.mcap")
    samples = rec.samples(load_images=False)
    held = [i for e in rec.events() if e.kind == "note" for i in (e.data or {}).get("validation_samples", [])]
    assert len(held) == 2 and len(samples) == 8 + 2
    assert summary.estimates[0].samples == 8  # the live estimate never saw them
    # the offline solve's input leaves them out unless asked for them
    ds = load_recording(tmp_path / "v.mcap", LoadOptions(use_recorded_detections=True))
    assert set(ds.samples) == {s.index for s in samples} - set(held)
    ds_all = load_recording(tmp_path / "v.mcap", LoadOptions(use_recorded_detections=True,
                                                               use_validation_samples=True))
    assert set(held) <= set(ds_all.samples)
    # their views are predicted from the training samples' result: to a few pixels, as the 1-sigma says
    val = summary.validation
    assert set(val.held_out) == set(held) and not set(val.held_out) & set(val.training)
    for name, c in val.cameras.items():
        assert c.views == 2 and 0 < c.rms_px < 5 and c.ratio is not None and c.ratio < 5
        # the fixed camera's too: predicted through the same sample's wrist view, not through the board
        # pose its own training views pinned (which absorbed Y's error: 0.15 here before, 0.34 now)
        assert 0.25 < c.ratio, (name, c)
    assert any(ln.startswith("validation on 2 fresh moves") for ln in lines)


def test_the_simulated_operator_puts_the_board_where_the_session_suggests(tmp_path):
    raw = _rig(groups=2, moves_per_group=4, suggest_board=True, candidates=12)
    lines = []
    session = Session(parse_rig(raw), tmp_path / "s.mcap", progress=lines.append)
    assert session.run().groups_completed == 2
    rec = open_recording(tmp_path / "s.mcap")
    notes = [e for e in rec.events() if e.kind == "note" and "T_base_board" in (e.data or {})]
    assert len(notes) == 1 and "in the robot's base frame" in notes[0].message  # before the second placement
    suggested = np.asarray(notes[0].data["T_base_board"], float)
    Y = np.asarray(parse_rig(raw).cameras["fixed"].true_pose, float)
    second = [s for s in rec.samples(load_images=False) if s.group == notes[0].group]
    seen = Y @ second[0].views["fixed"].T_cam_board  # where the fixed camera saw the board
    rot, trans = tf.pose_error(seen, suggested)
    assert trans < 5e-3 and np.degrees(rot) < 1.0
    assert any(ln.startswith("  suggested board pose: place the board") for ln in lines)


def test_placements_left_counts_down_to_the_target_above_the_arm_floor():
    from hybrid_handeye.acquire.live_estimate import PairEstimate, placements_left

    e = PairEstimate("wrist", "fixed", 20, 2, sigma_X=(0.05, 0.4), sigma_Y=(0.05, 1.0),
                     arm_floor_mm={"wrist": 0.2, "fixed": 0.6})
    # fixed: statistical part 0.8 mm after 2 placements; (0.8^2 * 2) / (0.8^2 - 0.6^2) = 4.57 -> 5 in all
    assert placements_left([e], 0.8) == 3
    assert placements_left([e], 1.0) == 0
    assert placements_left([e], 0.5) is None  # below the arm's share alone: never reached


def _kinematic_design(estimate: bool, L_scale: float = 1.0):
    """The scene's design with 12 samples of two board poses, each with a random tool-frame
    sensitivity to 5 kinematic parameters of prior 0.2 mm / 0.02 deg."""
    X, Y, W, T_home, view, _ = _scene()
    prior = np.r_[[0.2e-3] * 3, [np.radians(0.02)] * 2]
    d = Design(X, Y, POINTS, CAM, CAM, kin_prior=prior, kin_estimate=estimate)
    rng = np.random.default_rng(5)
    pool = plan_group(T_home, X, view, PlanSettings(), lambda T: None, rng=0, n=12).targets
    W2 = tf.make_T(tf.exp_so3(np.array([0.3, 0.0, 0.0])), [0.05, 0.0, 0.0]) @ W
    for i, A in enumerate(pool):
        d.add(A, W if i % 2 else W2, L_scale * rng.normal(size=(6, 5)))
    return d


def test_estimated_kinematics_are_the_extended_systems_inverse():
    d = _kinematic_design(True)
    # the whole system over [X, Y, boards, delta], inverted densely
    n = d.F.shape[0]
    full = np.zeros((n + 5, n + 5))
    full[:n, :n] = d.F
    full[:n, n:] = d.H
    full[n:, :n] = d.H.T
    full[n:, n:] = d.D + np.diag(d.kin_prior ** -2.0)
    full[np.arange(12), np.arange(12)] += np.tile(np.r_[[PRIOR_M ** -2.0] * 3, [PRIOR_RAD ** -2.0] * 3], 2)
    want = sigma_of(np.linalg.inv(full)[:12, :12])
    got = d.sigma()
    np.testing.assert_allclose([got.t_X_mm, got.rot_X_deg, got.t_Y_mm, got.rot_Y_deg],
                               [want.t_X_mm, want.rot_X_deg, want.t_Y_mm, want.rot_Y_deg], rtol=1e-6)


def test_estimating_the_kinematics_narrows_the_considered_floor():
    considered, estimated = _kinematic_design(False), _kinematic_design(True)
    c, e = considered.sigma(), estimated.sigma()
    assert e.t_X_mm < 0.9 * c.t_X_mm and e.t_Y_mm < 0.9 * c.t_Y_mm  # the data narrow the prior
    exact = Design(considered.X, considered.Y, POINTS, CAM, CAM)
    exact.F = considered.F.copy()
    exact.boards = considered.boards
    x = exact.sigma()  # the arm's kinematics exact: the least any treatment of them can give
    assert x.t_X_mm <= e.t_X_mm * (1 + 1e-9) and x.t_Y_mm <= e.t_Y_mm * (1 + 1e-9)

"""The path checker (issue 19): every planned move checked along its whole moveL path in joint
space; refused through or near each UR singularity, past a joint limit, too fast, into the board;
the example rigs' plans pass, and the planner never proposes a move the checker refuses."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye import kinematics as kin
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.path_check import (
    ArmModel,
    Capsule,
    PathChecker,
    board_capsules,
    camera_capsule,
    sample_path,
    segment_distance,
)
from hybrid_handeye.acquire.planner import BoardView, PathStart, PlanSettings, plan_group
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

Q0 = np.array([0.3, -1.6, 1.4, -1.3, -1.5, 0.2])


def _checker(speed=0.05, **kw):
    return PathChecker(ArmModel.of(kin.UR5), speed, **kw)


def test_a_plain_move_passes_and_ends_where_it_was_sent():
    chk = _checker()
    q_to = Q0 + [0.1, 0.1, -0.1, 0.1, 0.1, 0.1]
    v = chk.check(Q0, kin.fk(q_to))
    assert v.ok, v.reason
    assert np.allclose(v.q_end, q_to, atol=1e-9)
    assert 0 < v.peak_joint_speed_rad_s < 0.5 and v.min_wrist_sin > 0.9


def test_the_path_is_moveL_s_line_and_slerp():
    Ta, Tb = kin.fk(Q0), kin.fk(Q0 + 0.3)
    s, poses = sample_path(Ta, Tb)
    k = len(s) // 2
    assert np.allclose(poses[k, :3, 3], Ta[:3, 3] + s[k] * (Tb[:3, 3] - Ta[:3, 3]))
    total = tf.rotation_angle(Tb[:3, :3] @ Ta[:3, :3].T)
    part = tf.rotation_angle(poses[k, :3, :3] @ Ta[:3, :3].T)
    assert part == pytest.approx(s[k] * total, rel=1e-9)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.max() <= 0.005 + 1e-12


def test_a_move_through_the_wrist_singularity_is_refused():
    qa, qb = Q0.copy(), Q0.copy()
    qa[4], qb[4] = 0.15, -0.15  # both ends |sin q5| 0.15, the path through q5 = 0
    v = _checker().check(qa, kin.fk(qb))
    assert not v.ok and "wrist singularity" in v.reason and v.min_wrist_sin < 0.05


def test_a_move_stretching_the_elbow_out_is_refused():
    qa, qb = Q0.copy(), Q0.copy()
    qa[2], qb[2] = 0.4, 0.05
    qb[1] = qa[1] + 0.175
    v = _checker().check(qa, kin.fk(qb))
    assert not v.ok and "elbow singularity" in v.reason and v.min_elbow_sin < 0.1


def test_a_move_past_the_shoulder_singularity_is_refused():
    qa = np.array([0.0, -1.2, 1.6, -1.9, -1.57, 0.0])
    T = kin.fk(qa)
    T2 = T.copy()
    T2[:3, 3] = [-0.2 * T[0, 3], T[1, 3], T[2, 3]]  # the wrist centre passes over the base
    v = _checker().check(qa, T2)
    assert not v.ok and "shoulder singularity" in v.reason and v.min_shoulder_m < 0.05


def test_a_joint_wrapping_past_its_limit_is_refused_and_the_other_way_passes():
    qa = Q0.copy()
    qa[5] = 2 * np.pi - 0.2  # joint 6 near +360 deg
    turn = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, np.radians(30)])), np.zeros(3))
    v = _checker().check(qa, kin.fk(qa) @ turn)  # +30 deg about the tool axis: past +360
    assert not v.ok and "joint 6 would pass its limit" in v.reason
    back = _checker().check(qa, kin.fk(qa) @ tf.inv_T(turn))
    assert back.ok and back.q_end[5] == pytest.approx(qa[5] - np.radians(30), abs=1e-6)


def test_joint_speed_near_a_singularity_is_refused_at_speed_and_passes_slowly():
    qa, qb = Q0.copy(), Q0.copy()
    qa[4], qb[4] = 0.35, 0.12  # close to, not inside, the wrist margin
    qb[3] += 0.3
    T = kin.fk(qb)
    fast, slow = _checker(speed=0.5).check(qa, T), _checker(speed=0.01).check(qa, T)
    assert not fast.ok and "rad/s" in fast.reason
    assert slow.ok and slow.peak_joint_speed_rad_s < fast.peak_joint_speed_rad_s / 5


def test_the_peak_joint_speed_is_the_path_derivative_times_the_tool_speed():
    q_to = Q0 + [0.05, -0.1, 0.1, 0.0, 0.05, 0.0]
    chk = _checker(speed=0.05)
    Ta, Tb = kin.fk(Q0), kin.fk(q_to)
    v = chk.check(Q0, Tb)
    s, poses = sample_path(Ta, Tb)
    q, _ = chk.follow(Q0, poses)
    L = np.linalg.norm(Tb[:3, 3] - Ta[:3, 3])
    theta = tf.rotation_angle(Tb[:3, :3] @ Ta[:3, :3].T)
    rate = min(0.05 / L, 1.0 / theta)
    fd = np.abs(np.diff(q, axis=0) / np.diff(s)[:, None]).max() * rate  # finite differences
    assert v.peak_joint_speed_rad_s == pytest.approx(fd, rel=0.02)


def test_the_board_in_the_way_is_refused():
    qa, qb = Q0.copy(), Q0 + [0.4, 0.0, 0.0, 0.0, 0.0, 0.0]
    Ta, Tb = kin.fk(qa), kin.fk(qb)
    mid = 0.5 * (Ta[:3, 3] + Tb[:3, 3])
    wall = tf.make_T(tf.exp_so3(np.array([np.pi / 2, 0, 0])), mid - [0.14, 0.0, 0.1])  # board across the path
    board = board_capsules(wall, (0.28, 0.2))
    assert not _checker(obstacles=board).check(qa, Tb).ok
    assert "the board" in _checker(obstacles=board).check(qa, Tb).reason
    assert _checker().check(qa, Tb).ok


def test_the_wrist_camera_turned_into_the_forearm_is_refused():
    cam = camera_capsule(tf.make_T(np.eye(3), [0.0, -0.12, 0.04]))
    chk = _checker(tool=[cam])
    qa = np.array([0.0, -1.57, 2.0, 0.5, -1.57, 0.3])  # the elbow folded, the camera clear of the forearm
    assert chk.check(qa, kin.fk(qa + [0, 0, 0, 0, 0, 0.1])).ok
    v = chk.check(qa, kin.fk(qa + [0, 0, 0, 0, 0, 1.7]))  # joint 6 turns the camera into the forearm
    assert not v.ok and "the wrist camera and the forearm" in v.reason, v.reason


def test_segment_distance_against_brute_force():
    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, 301)
    for _ in range(200):
        a0, a1, b0, b1 = rng.normal(size=(4, 3))
        if rng.uniform() < 0.2:
            b1 = b0 + (a1 - a0) * rng.uniform(0.2, 2)  # parallel
        P, Q = a0 + s[:, None] * (a1 - a0), b0 + s[:, None] * (b1 - b0)
        brute = np.min(np.linalg.norm(P[:, None] - Q[None], axis=-1))
        d = float(segment_distance(a0, a1, b0, b1))
        assert d <= brute + 1e-9 and d >= brute - 0.02


def test_a_capsule_is_what_it_says():
    c = Capsule((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.1)
    assert float(segment_distance(c.a, c.b, (0.5, 0.3, 0.0), (0.5, 0.5, 0.0))) == pytest.approx(0.3)


# ----------------------------------------------------------------- the planner and the checker
Q_HOME = np.array([0.0, -2.0, 1.9, -1.47, -1.5708, 0.0])
K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
POINTS = np.array([[i * 0.04, j * 0.04, 0.0] for j in range(1, 5) for i in range(1, 7)])
X = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, np.pi / 2])), [0.0, -0.07, 0.04])


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), dq=st.lists(st.floats(-0.6, 0.6), min_size=6, max_size=6),
       distance=st.floats(0.25, 0.6), speed=st.floats(0.05, 0.5))
def test_the_planner_never_proposes_a_move_the_checker_refuses(seed, dq, distance, speed):
    q_home = Q_HOME + np.asarray(dq)
    T_home = kin.fk(q_home)
    view = BoardView(tf.make_T(np.eye(3), [-0.14, -0.10, distance]), (0.28, 0.20), POINTS, K, (640, 480))
    board = T_home @ X @ view.T_cam_board
    chk = _checker(speed=speed, tool=[camera_capsule(X)], obstacles=board_capsules(board, (0.28, 0.2)))
    arm = kin.ArmKinematics()

    def admissible(T):
        return None if arm.ik(T, near=q_home) is not None else "no IK solution"

    plan = plan_group(T_home, X, view, PlanSettings(), admissible, rng=seed, path=PathStart(T_home, q_home, chk))
    T_here, q_here = T_home, q_home
    for T, q in zip(plan.targets, plan.joints):
        v = chk.check(q_here, T, T_here)
        assert v.ok, v.reason
        assert np.allclose(v.q_end, q)
        T_here, q_here = T, v.q_end
    assert chk.check(q_here, T_home, T_here).ok == plan.returns_home  # and back home, when it says so
    assert len(plan.targets) + sum("dropped" in r for r in plan.rejected) >= 10 or plan.notes


@pytest.mark.parametrize("rig", ["sim_rig.yaml", "emulated_ur_rig.yaml"])
def test_the_example_rigs_plans_pass_whole(rig):
    from pathlib import Path

    from hybrid_handeye.acquire.session import Session
    from hybrid_handeye.recordings.rig import load_rig, parse_rig

    raw = dict(load_rig(Path(__file__).resolve().parents[1] / "examples" / rig).raw)
    if raw["robot"]["driver"] == "ur":  # the emulated controller's arm is robot.sim: the same arm, simulated here
        raw["robot"] = {"driver": "sim", "sim": raw["robot"]["sim"]}
    lines: list[str] = []
    session = Session(parse_rig(raw), None, dry_run=True, progress=lines.append)
    summary = session.run()
    assert len(summary.planned) == 10, lines
    assert any(line.startswith("path check:") for line in lines)
    with session.robot:  # the dry run closed it; it did not move
        st = session.robot.state()
    T_here, q_here = st.T_base_tcp, st.joints
    for T in summary.planned:  # the strict check (no board) and the limiter's gate (with the board)
        for chk in (session.paths, session.limiter.paths):
            v = chk.check(q_here, T, T_here)
            assert v.ok, v.reason
        q_here, T_here = session.paths.check(q_here, T, T_here).q_end, T
        assert v.min_wrist_sin >= 0.1 and v.min_elbow_sin >= 0.1 and v.min_shoulder_m >= 0.05
        assert v.peak_joint_speed_rad_s <= 0.5 * np.pi


def test_the_limiter_refuses_what_the_path_check_refuses_and_sends_nothing():
    from hybrid_handeye.acquire.limiter import MotionLimiter, MotionLimits
    from hybrid_handeye.drivers.base import RobotState
    from hybrid_handeye.drivers.errors import LimitViolation

    class Arm:  # a fake robot at the library boundary: joints and the pose they give, every command recorded
        def __init__(self, q):
            self.q, self.sent = np.asarray(q, float), []

        def state(self):
            return RobotState(T_base_tcp=kin.fk(self.q), joints=self.q, controller_time_s=0.0, host_time_ns=0)

        def move_to(self, T, speed, acceleration):
            self.sent.append(T)

    qa, qb = Q0.copy(), Q0.copy()
    qa[4], qb[4] = 0.15, -0.15  # through the wrist singularity
    arm = Arm(qa)
    limits = MotionLimits.from_section({"max_distance_from_start_m": 0.5, "max_rotation_from_start_deg": 60},
                                       simulated=True)
    limiter = MotionLimiter(arm, limits, kin.fk(qa), True, paths=_checker().gate())
    with pytest.raises(LimitViolation, match="path check: passes near the wrist singularity"):
        limiter.move_to(kin.fk(qb))
    assert arm.sent == []
    fine = Q0 + [0.05, 0.05, -0.05, 0.05, 0.0, 0.05]
    fine[4] = 0.4
    limiter.move_to(kin.fk(fine))
    assert len(arm.sent) == 1


def test_the_far_side_layouts_plan_is_complete_at_every_board_pose(tmp_path):
    """Issue 19's far side (tests/support/layouts.py): the board faces away from the arm, which
    reaches past it to see it. Each of the 5 board poses the simulated operator places is aimed at
    and planned as the session does (no group move made, no capture beyond the home views): every
    plan has its 10 moves, all passing along their paths and back home, none dropped, so no board
    pose is repeated. Before, the wrist camera was aimed from the edge of the arm's reach (the
    elbow 11 deg from straight) at board poses 4 and 5, where most turns about the board stretch
    the elbow through its margin, and 2-4 moves of each plan had no passing replacement."""
    from hybrid_handeye.acquire.session import Session
    from hybrid_handeye.recordings.rig import parse_rig

    from tests.support.layouts import emulated_rig, simulated

    plans = []

    class PlanOnly(Session):
        def _auto_group(self, gid, pos, T_home, home):
            plan = self._plan(gid, T_home, home, self.n_moves, 0)
            st = self._state()
            plans.append((plan, st.T_base_tcp, st.joints))
            return len(plan.targets)

    lines: list[str] = []
    session = PlanOnly(parse_rig(simulated(emulated_rig("far-side"))), tmp_path / "far.mcap", progress=lines.append)
    summary = session.run()
    assert summary.groups_completed == 5 and len(plans) == 5, lines  # no board pose repeated
    assert sum("turning the wrist camera to the board" in line for line in lines) >= 2  # the aim was exercised
    for plan, T_here, q_here in plans:
        T_home = T_here
        assert len(plan.targets) == 10 and plan.returns_home, (plan.rejected, plan.notes)
        assert not [r for r in plan.rejected if r.endswith("dropped")], plan.rejected
        for T in plan.targets:  # the strict check, along the path and from each end back home
            v = session.paths.check(q_here, T, T_here)
            assert v.ok, v.reason
            assert session.paths.check(v.q_end, T_home, T).ok
            assert v.min_elbow_sin >= 0.1 and v.peak_joint_speed_rad_s <= 0.5 * np.pi
            q_here, T_here = v.q_end, T

"""The ground floor's arm kinematics: UR5 DH forward kinematics against hand-derived poses, the
analytic and numeric inverses against the forward (nominal and perturbed parameter sets), joint
limits and reachability."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye import kinematics as kin
from hybrid_handeye.kinematics import UR5, ArmKinematics, DHParameters, fk
from hybrid_handeye.transforms import T_from_pose6

D1, A2, A3, D4, D5, D6 = 0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823
H = np.pi / 2


def _rz(t):
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


@pytest.mark.parametrize(
    "q, R, p",
    [
        # all zeros: arm stretched along -x, tool axis along -y
        ([0, 0, 0, 0, 0, 0], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], [A2 + A3, -(D4 + D6), D1 - D5]),
        # straight up
        ([0, -H, 0, -H, 0, 0], [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], [0, -(D4 + D6), D1 - A2 - A3 + D5]),
        # upper arm up, forearm horizontal, tool pointing down
        ([0, -H, H, -H, -H, 0], [[0, 1, 0], [1, 0, 0], [0, 0, -1]], [A3 - D5, -D4, D1 - A2 - D6]),
    ],
)
def test_forward_kinematics_matches_hand_derived_poses(q, R, p):
    T = fk(q)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], p, atol=1e-12)


def test_base_and_last_joint_rotate_the_whole_arm_and_the_tool():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        t = rng.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(fk(q + [t, 0, 0, 0, 0, 0]), _rz(t) @ fk(q), atol=1e-12)
        np.testing.assert_allclose(fk(q + [0, 0, 0, 0, 0, t]), fk(q) @ _rz(t), atol=1e-12)


def test_tcp_offset_is_applied_in_the_flange_frame():
    off = [0.01, -0.02, 0.15, 0.1, -0.2, 0.3]
    k = ArmKinematics(tcp_offset=off)
    q = [0.2, -1.0, 1.2, -0.4, 0.8, -0.3]
    np.testing.assert_allclose(k.fk(q), fk(q) @ T_from_pose6(off), atol=1e-12)


def test_inverse_kinematics_round_trip_over_random_joints():
    rng = np.random.default_rng(7)
    k = ArmKinematics(tcp_offset=[0, 0, 0.12, 0, 0, 0.4])
    counts = []
    for _ in range(100):  # ~87 % of random poses have all 8 solutions
        q = rng.uniform(-np.pi, np.pi, 6)
        T = k.fk(q)
        sols = k.ik_all(T)
        counts.append(len(sols))
        assert 1 <= len(sols) <= 8
        for s in sols:
            np.testing.assert_allclose(k.fk(s), T, atol=1e-8)
        # the true joints are one of the solutions (modulo 2 pi)
        diff = np.abs((sols - q + np.pi) % (2 * np.pi) - np.pi)
        assert diff.max(axis=1).min() < 1e-7
        # the nearest-solution picker returns the joints it was seeded near
        np.testing.assert_allclose(k.ik(T, near=q + 0.01), q, atol=1e-7)
    assert max(counts) == 8


def test_ik_prefers_equivalents_within_limits_near_the_seed():
    k = ArmKinematics()
    q = np.array([-0.5, -1.2, 1.4, -1.0, -1.5, 0.3])
    seed = q + [2 * np.pi, 0, 0, 0, 0, -2 * np.pi]
    got = k.ik(k.fk(q), near=seed)
    np.testing.assert_allclose(got, seed, atol=1e-7)
    tight = ArmKinematics(joint_limits=[[-np.pi, np.pi]] * 6)
    assert tight.within_limits(tight.ik(k.fk(q), near=seed))


def test_unreachable_poses_are_rejected():
    k = ArmKinematics()
    far = np.eye(4)
    far[:3, 3] = [1.2, 0.0, 0.3]  # the UR5 reaches ~0.85 m
    assert len(k.ik_all(far)) == 0 and k.ik(far) is None and not k.reachable(far)
    # inside the shoulder cylinder: the wrist centre closer to the base axis than d4
    close = np.eye(4)
    close[:3, 3] = [0.0, 0.0, 0.5]
    close[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    close[:3, 3] += [0, 0, D6]
    assert not k.reachable(close)
    # reachable, but its two shoulder branches (q1 = 2.5 and q1 = -0.3) lie outside tighter limits
    q = np.array([2.5, -1.0, 1.2, -0.4, 0.8, -0.3])
    free = [[-2 * np.pi, 2 * np.pi]] * 5
    assert ArmKinematics().reachable(fk(q))
    assert ArmKinematics(joint_limits=[[-0.2, 0.2]] + free).ik(fk(q)) is None
    other = ArmKinematics(joint_limits=[[-0.5, 0.5]] + free).ik(fk(q), near=q)
    assert other is not None and abs(other[0] + 0.3) < 1e-3
    np.testing.assert_allclose(fk(other), fk(q), atol=1e-8)


def test_bad_limits_are_refused():
    with pytest.raises(ValueError):
        ArmKinematics(joint_limits=[[-7.0, 7.0]] * 6)
    with pytest.raises(ValueError):
        ArmKinematics(joint_limits=[[1.0, -1.0]] * 6)


def test_wrist_singularity_keeps_the_seeds_last_joint():
    k = ArmKinematics()
    for q in ([0.3, -1.2, 1.1, -0.5, 0.0, 0.7], [0.3, -1.2, 1.0, -0.5, np.pi, -0.4]):
        T = k.fk(q)
        got = k.ik(T, near=q)
        np.testing.assert_allclose(got, q, atol=1e-8)
        for s in k.ik_all(T, q6_hint=1.3):
            np.testing.assert_allclose(k.fk(s), T, atol=1e-8)


def _perturbed(rng, scale=1.0) -> DHParameters:
    """The nominal UR5 with every parameter off by up to a few mm / mrad (a real arm's errors)."""
    return DHParameters(a=tuple(np.add(UR5.a, scale * rng.uniform(-3e-3, 3e-3, 6))),
                        d=tuple(np.add(UR5.d, scale * rng.uniform(-3e-3, 3e-3, 6))),
                        alpha=tuple(np.add(UR5.alpha, scale * rng.uniform(-3e-3, 3e-3, 6))),
                        theta0=tuple(scale * rng.uniform(-5e-3, 5e-3, 6)))


def test_parameter_sets_are_frozen_and_checked():
    assert UR5.ur_structure and UR5.theta0 == (0.0,) * 6 and UR5.d[0] == 0.089159 and UR5.a[2] == -0.39225
    with pytest.raises(AttributeError):
        UR5.a = (0.0,) * 6
    with pytest.raises(ValueError, match="theta0"):
        DHParameters(UR5.a, UR5.d, UR5.alpha, theta0=(0.0,) * 5)
    with pytest.raises(ValueError, match="alpha"):
        DHParameters(UR5.a, UR5.d, (np.nan,) * 6)


def test_zero_offsets_shift_each_joint():
    rng = np.random.default_rng(3)
    th0 = rng.uniform(-0.2, 0.2, 6)
    shifted = DHParameters(UR5.a, UR5.d, UR5.alpha, theta0=tuple(th0))
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        np.testing.assert_allclose(fk(q, shifted), fk(q + th0), atol=1e-12)


def test_forward_kinematics_is_batched():
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, (3, 5, 6))
    T, F = fk(q, frames=True)
    assert T.shape == (3, 5, 4, 4) and F.shape == (3, 5, 7, 4, 4)
    np.testing.assert_allclose(T[2, 1], fk(q[2, 1]), atol=1e-15)
    np.testing.assert_allclose(F[2, 1, -1], T[2, 1], atol=1e-15)
    np.testing.assert_allclose(F[2, 1, 0], np.eye(4), atol=0)


def test_analytic_inverse_honours_lengths_and_zero_offsets_of_the_ur_structure():
    rng = np.random.default_rng(5)
    p = _perturbed(rng)
    arm = DHParameters(a=(0.0, p.a[1], p.a[2], 0.0, 0.0, 0.0), d=(p.d[0], 0.0, 0.0, p.d[3], p.d[4], p.d[5]),
                       alpha=UR5.alpha, theta0=p.theta0)
    k = ArmKinematics(params=arm)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        np.testing.assert_allclose(k.ik(k.fk(q), near=q + 0.01), q, atol=1e-7)


def test_a_perturbed_arm_needs_the_numeric_inverse():
    rng = np.random.default_rng(6)
    true = _perturbed(rng)
    assert not true.ur_structure
    with pytest.raises(ValueError, match="ik_numeric"):
        kin.ik_analytic(np.eye(4), true)
    q = rng.uniform(-1.5, 1.5, (20, 6))
    T_nominal = fk(q)
    # the same joints put the perturbed arm's flange millimetres away from the nominal pose ...
    miss = np.linalg.norm(fk(q, true)[:, :3, 3] - T_nominal[:, :3, 3], axis=1)
    assert miss.min() > 1e-3
    # ... and the numeric inverse of the perturbed set finds joints that reach it exactly
    q_true, err = kin.ik_numeric(T_nominal, q, params=true)
    assert err.max() < 1e-6 and np.median(err) < 1e-12  # (near a singularity DLS converges slowly)
    np.testing.assert_allclose(fk(q_true, true), T_nominal, atol=1e-6)
    assert np.median(np.abs(q_true - q).max(axis=1)) < 0.05  # small joint corrections, but for singular poses


def test_a_table_near_the_ur_structure_gets_every_solution_refined_through_itself():
    # a controller's factory-calibrated table (or any perturbed one): the closed form of its
    # UR-structure part, refined by the numeric inverse, reaches the pose through the table itself
    rng = np.random.default_rng(8)
    found, counted = 0, 0
    for _ in range(40):
        table = _perturbed(rng)
        k, nominal = ArmKinematics(params=table), ArmKinematics()
        q = rng.uniform(-np.pi, np.pi, 6)
        q[2] = rng.choice([-1, 1]) * rng.uniform(0.3, 2.8)  # elbow bent: away from the reach limits
        q[4] = rng.choice([-1, 1]) * rng.uniform(0.3, 2.8)  # away from the wrist singularity
        T = k.fk(q)
        sols = k.ik_all(T)
        for s in sols:
            np.testing.assert_allclose(k.fk(s), T, atol=1e-6)
        found += any(np.abs(kin._wrap(s - q)).max() < 1e-6 for s in sols)
        counted += len(sols) == len(nominal.ik_all(nominal.fk(q)))
        np.testing.assert_allclose(k.ik(T, near=q + 0.01), q, atol=1e-6)
    assert found == 40 and counted >= 36  # the same branches as the nominal table's, but near a limit


def _straight_path(k: ArmKinematics, q0, dpose, n: int) -> np.ndarray:
    """``n`` TCP poses from ``fk(q0)`` to ``fk(q0) @ T_from_pose6(dpose)``, the rotation vector scaled linearly."""
    T0 = k.fk(q0)
    return np.stack([T0 @ T_from_pose6(s * np.asarray(dpose, float)) for s in np.linspace(0.0, 1.0, n)])


@pytest.mark.parametrize("table", ["nominal", "perturbed"])
def test_path_inverse_in_one_batch_equals_the_inverse_sample_by_sample(table):
    # ik_path is what the simulated controller plans a straight move with: it must give exactly
    # the joints of ik() called per sample, each near the one before (reach, branch, 2 pi choice)
    rng = np.random.default_rng(21)
    params = UR5 if table == "nominal" else _perturbed(rng)
    k = ArmKinematics(tcp_offset=[0, 0, 0.1, 0, 0, 0], joint_limits=[[-np.pi, np.pi]] + [[-2 * np.pi, 2 * np.pi]] * 5,
                      params=params)
    lengths = []
    for trial in range(30):
        q0 = np.array([0.4, -1.3, 1.4, -1.6, 1.2, 0.3]) + rng.normal(0.0, 0.5, 6)
        # some moves run out of reach or through the base joint's +-pi limit: the prefix before it
        path = _straight_path(k, q0, np.r_[rng.normal(0.0, 0.4, 3), rng.normal(0.0, 1.0, 3)], 15)
        if trial < 2:  # along the wrist singularity (of the closed form's table): each sample
            q0[4] = -k._ur_part.theta0[4]  # takes the previous one's (refined) q6
            qs = q0 + np.linspace(0.0, 0.3, 15)[:, None] * np.array([1.0, 0.5, -0.5, 1.0, 0.0, 1.0])
            path = fk(qs, k._ur_part) @ k.T_flange_tcp
        one_by_one, q = [], q0
        for T in path:
            q = k.ik(T, near=q)
            if q is None:
                break
            one_by_one.append(q)
        got = k.ik_path(path, near=q0)
        assert got.shape == (len(one_by_one), 6)
        np.testing.assert_array_equal(got, np.array(one_by_one).reshape(-1, 6))
        lengths.append(len(got))
    assert min(lengths) < 15 and lengths.count(15) >= 10  # both cases were exercised

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hypothesis import given, settings
from hypothesis import strategies as st

vec3 = st.lists(st.floats(-4.0, 4.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


def _rand_R(rng):
    q = rng.normal(size=4)
    return tf.matrix_from_quat(q)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_exp_log_so3_round_trip(w):
    theta = np.linalg.norm(w)
    if theta > np.pi:  # keep inside the principal branch
        w = w / theta * (theta % np.pi)
    R = tf.exp_so3(w)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(tf.exp_so3(tf.log_so3(R)), R, atol=1e-10)
    assert np.allclose(tf.log_so3(R), w, atol=1e-8)


@pytest.mark.parametrize("eps", [0.0, 1e-9, 1e-7, 1e-5, 1e-3])
def test_log_near_pi(eps):
    rng = np.random.default_rng(1)
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        w = (np.pi - eps) * n
        R = tf.exp_so3(w)
        w2 = tf.log_so3(R)
        assert np.allclose(tf.exp_so3(w2), R, atol=1e-9)
        assert np.isclose(np.linalg.norm(w2), np.pi - eps, atol=1e-8)


def test_log_is_accurate_to_the_last_digits_near_pi():
    """Against scipy's quaternion-based conversion: within 2e-15 at any distance from a half turn
    (the antisymmetric part's formula lost up to 5e-9 at pi - 1e-4)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    for eps in (1e-1, 3e-2, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-8, 1e-12, 0.0):
        n = rng.normal(size=(100, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        R = Rotation.from_rotvec((np.pi - eps) * n).as_matrix()
        err = np.abs(tf.log_so3(R) - Rotation.from_matrix(R).as_rotvec())
        if eps == 0.0:  # at pi exactly, n and -n are the same rotation
            err = np.minimum(err, np.abs(tf.log_so3(R) + Rotation.from_matrix(R).as_rotvec()))
        assert err.max() < 2e-15, (eps, err.max())


def test_vectorised_quaternion_matches_single():
    rng = np.random.default_rng(5)
    Rs = np.array([_rand_R(rng) for _ in range(40)] + [tf.exp_so3([np.pi, 0, 0]), np.eye(3)])
    Q = tf.quat_from_matrix(Rs)
    assert Q.shape == (42, 4) and np.all(Q[:, 3] >= 0)
    for R, q in zip(Rs, Q):
        assert np.array_equal(tf.quat_from_matrix(R), q)
        assert np.allclose(tf.matrix_from_quat(q), R, atol=1e-12)


def test_identity_and_small():
    assert np.allclose(tf.exp_so3(np.zeros(3)), np.eye(3))
    assert np.allclose(tf.log_so3(np.eye(3)), 0)
    w = np.array([1e-9, -2e-9, 3e-9])
    assert np.allclose(tf.log_so3(tf.exp_so3(w)), w, atol=1e-18)


def test_vectorised_exp_matches_single():
    rng = np.random.default_rng(2)
    W = rng.normal(size=(20, 3))
    Rs = tf.exp_so3(W)
    for w, R in zip(W, Rs):
        assert np.allclose(tf.exp_so3(w), R)


def test_quaternion_round_trip_and_convention():
    rng = np.random.default_rng(3)
    for _ in range(200):
        R = _rand_R(rng)
        q = tf.quat_from_matrix(R)
        assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1)
        assert np.allclose(tf.matrix_from_quat(q), R, atol=1e-12)
    # 90 degrees about z is [0, 0, sin45, cos45] in xyzw
    q = tf.quat_from_matrix(tf.exp_so3([0, 0, np.pi / 2]))
    assert np.allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    # near-pi rotations (trace ~ -1) go through the other branch
    R = tf.exp_so3([np.pi, 0, 0])
    assert np.allclose(tf.matrix_from_quat(tf.quat_from_matrix(R)), R, atol=1e-12)


def test_euler_round_trip_matches_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    for seq in ("xyz", "XYZ", "zyx", "ZYX"):
        a = rng.uniform(-1.2, 1.2, size=3)
        R = tf.matrix_from_euler(a, seq)
        assert np.allclose(R, Rotation.from_euler(seq, a).as_matrix())
        assert np.allclose(tf.euler_from_matrix(R, seq), a)


@settings(max_examples=100, deadline=None)
@given(vec3, vec3)
def test_se3_exp_log_round_trip(rho, phi):
    theta = np.linalg.norm(phi)
    if theta > 3.0:
        phi = phi / theta * 3.0
    xi = np.concatenate([rho, phi])
    T = tf.exp_se3(xi)
    assert tf.is_rigid(T)
    assert np.allclose(tf.log_se3(T), xi, atol=1e-8)


def test_inverse_adjoint_pose6():
    rng = np.random.default_rng(5)
    T = tf.make_T(_rand_R(rng), rng.normal(size=3))
    assert np.allclose(T @ tf.inv_T(T), np.eye(4))
    xi = rng.normal(size=6) * 0.3
    assert np.allclose(T @ tf.exp_se3(xi) @ tf.inv_T(T), tf.exp_se3(tf.adjoint(T) @ xi), atol=1e-10)
    p = tf.pose6_from_T(T)
    assert np.allclose(tf.T_from_pose6(p), T)
    Ts = np.stack([T, tf.inv_T(T)])
    assert np.allclose(tf.inv_T(Ts)[0], tf.inv_T(T))


def test_orthonormalize_and_average():
    rng = np.random.default_rng(6)
    R = _rand_R(rng)
    noisy = R + 1e-3 * rng.normal(size=(3, 3))
    Ro = tf.orthonormalize(noisy)
    assert tf.is_rigid(tf.make_T(Ro))
    assert tf.rotation_angle(Ro @ R.T) < 3e-3
    Rs = np.stack([tf.exp_so3(rng.normal(size=3) * 0.01) @ R for _ in range(400)])
    assert tf.rotation_angle(tf.average_rotations(Rs) @ R.T) < 2e-3
    # a reflection is not returned
    assert np.linalg.det(tf.orthonormalize(np.diag([1.0, 1.0, -1.0]))) > 0


def test_is_rigid_rejects():
    assert not tf.is_rigid(np.diag([1.0, 1.0, -1.0, 1.0]))
    assert not tf.is_rigid(np.full((4, 4), np.nan))
    assert not tf.is_rigid(np.eye(3))
    assert tf.is_rigid(np.eye(4))


def test_pose_error():
    T = tf.make_T(tf.exp_so3([0, 0, 0.1]), [0.001, 0, 0])
    r, t = tf.pose_error(T, np.eye(4))
    assert np.isclose(r, 0.1) and np.isclose(t, 0.001)


@pytest.mark.parametrize("seq", ["xyz", "zyx", "zxy", "ZYX", "YXZ"])
def test_euler_left_jacobian_matches_central_differences(seq):
    """Column k is the left-tangent rotation rate of Euler angle k (extrinsic and intrinsic)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(2)
    for ang in (np.array([0.4, -0.7, 1.2]), rng.uniform(-1.0, 1.0, 3)):
        R = Rotation.from_euler(seq, ang).as_matrix()
        M = tf.euler_left_jacobian(R, seq)
        h = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            Rp = Rotation.from_euler(seq, ang + d).as_matrix()
            Rm = Rotation.from_euler(seq, ang - d).as_matrix()
            num = (tf.log_so3(Rp @ R.T) - tf.log_so3(Rm @ R.T)) / (2 * h)
            np.testing.assert_allclose(M[:, k], num, atol=1e-7)


def test_parse_rigid_names_what_is_wrong():
    T = tf.parse_rigid([[0, -1, 0, 0.1], [1, 0, 0, 0.2], [0, 0, 1, 0.3]])  # 3x4: the last row implied
    assert tf.is_rigid(T) and T[3].tolist() == [0, 0, 0, 1] and T[1, 3] == pytest.approx(0.2)
    for bad, reason in [("x", "not a matrix"), ([[1, 0], [0, 1]], "4x4"), (np.diag([1.0, 1, 1, 2]), "last row"),
                        (np.diag([1.0, 1, -1, 1]), "determinant"), (np.diag([1.0, 2, 1, 1]), "orthonormal"),
                        ([[np.nan] * 4] * 4, "finite")]:
        with pytest.raises(ValueError, match=reason):
            tf.parse_rigid(bad)

"""Rigid-transform toolkit: SO(3) and SE(3) in the project's conventions.

Conventions (docs/CONTRACT.md):
- ``T_parent_child`` is a 4x4 homogeneous matrix with ``p_parent = T_parent_child @ p_child``.
- Rotations are stored as rotation vectors (axis * angle, radians) unless a key says otherwise.
- Quaternions are ``[x, y, z, w]`` (scalar last), as ROS and scipy use them.
- SE(3) tangent vectors are ``[rho (3), phi (3)]``: translation part first, rotation second;
  ``exp_se3`` uses the left Jacobian so that ``exp_se3`` and ``log_se3`` are exact inverses.
- Perturbations are on the left: ``T' = exp(xi) @ T``.

Everything is vectorised where it is cheap: functions taking one rotation vector also take an
``(N, 3)`` array and return ``(N, 3, 3)``.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


# ---------------------------------------------------------------- SO(3) ----------------------------------
def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``[w]^`` with ``hat(a) @ b == cross(a, b)``; ``(..., 3) -> (..., 3, 3)``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` (uses the antisymmetric part)."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vector(s) -> rotation matrix (matrices)."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    K2 = K @ K
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    return np.eye(3) + a * K + b * K2


NEAR_PI = 0.1  # rad: closer to a half turn, log_so3 takes the rotation vector from the quaternion


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (matrices) -> rotation vector(s) with angle in [0, pi]; accurate to ~1e-16
    near 0 and near pi. Vectorised. Within :data:`NEAR_PI` of a half turn the antisymmetric part
    (2 sin(theta) n) has lost its digits, so there the vector comes from the quaternion
    (:func:`quat_from_matrix`: the axis from the symmetric part, accurate at any angle)."""
    R = np.asarray(R, dtype=float)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    cos_t = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arctan2(0.5 * np.linalg.norm(v, axis=-1), cos_t)
    small = theta < 1e-6
    near_pi = ~small & ~(np.pi - theta > NEAR_PI)
    sin_t = np.sin(np.where(small | near_pi, 1.0, theta))
    out = v * np.where(small, 0.5 * (1.0 + theta**2 / 6.0), theta / (2.0 * sin_t))[..., None]
    if np.any(near_pi):
        flat, mask = out.reshape(-1, 3), near_pi.reshape(-1)
        q = quat_from_matrix(R.reshape(-1, 3, 3)[mask])
        n = np.linalg.norm(q[:, :3], axis=1)  # ~1 near pi
        flat[mask] = q[:, :3] * (2.0 * np.arctan2(n, q[:, 3]) / n)[:, None]
        out = flat.reshape(out.shape)
    return out


def rotation_angle(R: np.ndarray) -> float | np.ndarray:
    """Angle (radians, in [0, pi]) of a rotation matrix; the contract's rotation error metric."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    v = vee(R) * 2.0
    return np.arctan2(np.linalg.norm(v, axis=-1) / 2.0, (tr - 1.0) / 2.0)


def left_jacobian_so3(w: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(w) of SO(3); ``exp(w + dw) ~ exp(J_l(w) dw) exp(w)``."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    K = hat(w)
    if theta < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * K
        + (theta - np.sin(theta)) / theta**3 * K @ K
    )


def left_jacobian_inv_so3(w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`left_jacobian_so3`; also takes (..., 3) and returns (..., 3, 3). The
    inverse right Jacobian is ``left_jacobian_inv_so3(-w)``."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    half = t / 2.0
    coef = np.where(small, 1.0 / 12.0, (1.0 - half * np.cos(half) / np.sin(half)) / t**2)
    return np.eye(3) - 0.5 * K + coef * (K @ K)


def orthonormalize(M: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (Frobenius norm) to ``M`` via SVD; determinant +1."""
    M = np.asarray(M, dtype=float)
    U, _, Vt = np.linalg.svd(M)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ D @ Vt


def average_rotations(Rs: np.ndarray, weights: np.ndarray | None = None, iterations: int = 20) -> np.ndarray:
    """Karcher (geodesic L2) mean of rotation matrices, started from the chordal mean."""
    Rs = np.asarray(Rs, dtype=float).reshape(-1, 3, 3)
    w = np.ones(len(Rs)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    R = orthonormalize(np.einsum("n,nij->ij", w, Rs))
    for _ in range(iterations):
        d = log_so3(np.einsum("ji,njk->nik", R, Rs))
        step = np.einsum("n,ni->i", w, d)
        R = R @ exp_so3(step)
        if np.linalg.norm(step) < 1e-14:
            break
    return R


# ---------------------------------------------------------------- conversions ----------------------------
def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (matrices) -> unit quaternion(s) ``[x, y, z, w]`` with ``w >= 0``.
    Vectorised; each from the largest of ``w, x, y, z`` (Shepperd's choice: accurate at any angle)."""
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    tr = np.trace(flat, axis1=1, axis2=2)
    choice = np.argmax(np.stack([flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2], tr], axis=1), axis=1)
    q = np.empty((len(flat), 4))
    m = choice == 3
    if np.any(m):
        Rm = flat[m]
        s = 2.0 * np.sqrt(tr[m] + 1.0)
        q[m] = np.stack([(Rm[:, 2, 1] - Rm[:, 1, 2]) / s, (Rm[:, 0, 2] - Rm[:, 2, 0]) / s,
                         (Rm[:, 1, 0] - Rm[:, 0, 1]) / s, 0.25 * s], axis=1)
    for i in range(3):
        m = choice == i
        if not np.any(m):
            continue
        j, k = (i + 1) % 3, (i + 2) % 3
        Rm = flat[m]
        s = 2.0 * np.sqrt(np.maximum(1.0 + Rm[:, i, i] - Rm[:, j, j] - Rm[:, k, k], _EPS))
        q[m, i] = 0.25 * s
        q[m, j] = (Rm[:, j, i] + Rm[:, i, j]) / s
        q[m, k] = (Rm[:, k, i] + Rm[:, i, k]) / s
        q[m, 3] = (Rm[:, k, j] - Rm[:, j, k]) / s
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` (normalised here) -> rotation matrix."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _axis_rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def matrix_from_euler(angles, seq: str = "xyz") -> np.ndarray:
    """Euler angles (radians) -> rotation matrix.

    Lower-case ``seq`` means extrinsic (fixed) axes applied in order, upper-case intrinsic
    (moving) axes, as in scipy: ``"xyz"`` gives ``Rz @ Ry @ Rx``, ``"XYZ"`` gives ``Rx @ Ry @ Rz``.
    """
    if len(seq) != 3 or seq.lower().strip("xyz") != "":
        raise ValueError(f"Euler sequence {seq!r} must be three of x, y, z")
    mats = [_axis_rot(a.lower(), float(t)) for a, t in zip(seq, angles)]
    if seq.islower():
        return mats[2] @ mats[1] @ mats[0]
    if seq.isupper():
        return mats[0] @ mats[1] @ mats[2]
    raise ValueError(f"Euler sequence {seq!r} mixes intrinsic and extrinsic axes")


def euler_from_matrix(R: np.ndarray, seq: str = "xyz") -> np.ndarray:
    """Inverse of :func:`matrix_from_euler` for Tait-Bryan sequences (all three axes distinct)."""
    if len(set(seq.lower())) != 3:
        raise ValueError("only Tait-Bryan sequences (three distinct axes) are supported")
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler(seq)


def _axis_rots(axis: int, angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations by ``angle`` (...) about axis 0, 1 or 2."""
    c, s = np.cos(angle), np.sin(angle)
    j, k = (axis + 1) % 3, (axis + 2) % 3
    out = np.zeros(angle.shape + (3, 3))
    out[..., axis, axis] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., k, j] = s
    out[..., j, k] = -s
    return out


def euler_left_jacobian(R: np.ndarray, seq: str) -> np.ndarray:
    """``E`` (..., 3, 3) with ``R(angles + d) ~ exp(E d) R(angles)`` to first order, for the Euler
    angles of ``R`` (..., 3, 3) in the Tait-Bryan sequence ``seq`` (scipy's naming: lower case
    extrinsic, upper case intrinsic); the columns are in the order of ``seq``'s angles. It maps
    Euler-angle noise to the left tangent space."""
    if len(seq) != 3 or len(set(seq.lower())) != 3 or seq.lower().strip("xyz"):
        raise ValueError(f"Euler sequence {seq!r} must be three distinct axes of x, y, z")
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    ang = euler_from_matrix(flat, seq)
    ax = ["xyz".index(a) for a in seq.lower()]
    M = [_axis_rots(a, ang[:, i]) for i, a in enumerate(ax)]
    e = np.eye(3)
    E = np.empty((flat.shape[0], 3, 3))
    if seq.islower():  # extrinsic: R = M2 M1 M0
        E[:, :, 0] = M[2] @ M[1] @ e[ax[0]]
        E[:, :, 1] = M[2] @ e[ax[1]]
        E[:, :, 2] = e[ax[2]]
    else:  # intrinsic: R = M0 M1 M2
        E[:, :, 0] = e[ax[0]]
        E[:, :, 1] = M[0] @ e[ax[1]]
        E[:, :, 2] = M[0] @ M[1] @ e[ax[2]]
    return E.reshape(R.shape)


# ---------------------------------------------------------------- SE(3) ----------------------------------
def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def T_from_pose6(p) -> np.ndarray:
    """``[x, y, z, rx, ry, rz]`` (metres, rotation vector: the UR pose format) -> 4x4."""
    p = np.asarray(p, dtype=float)
    if p.ndim == 2:
        out = np.tile(np.eye(4), (len(p), 1, 1))
        out[:, :3, :3] = exp_so3(p[:, 3:6])
        out[:, :3, 3] = p[:, :3]
        return out
    return make_T(exp_so3(p[3:6]), p[:3])


def pose6_from_T(T: np.ndarray) -> np.ndarray:
    """4x4 -> ``[x, y, z, rx, ry, rz]``."""
    T = np.asarray(T, dtype=float)
    if T.ndim == 3:
        return np.stack([pose6_from_T(t) for t in T])
    return np.concatenate([T[:3, 3], log_so3(T[:3, :3])])


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Twist ``[rho, phi]`` -> 4x4."""
    xi = np.asarray(xi, dtype=float)
    rho, phi = xi[:3], xi[3:]
    return make_T(exp_so3(phi), left_jacobian_so3(phi) @ rho)


def log_se3(T: np.ndarray) -> np.ndarray:
    """4x4 -> twist ``[rho, phi]``; exact inverse of :func:`exp_se3`."""
    T = np.asarray(T, dtype=float)
    phi = log_so3(T[:3, :3])
    rho = left_jacobian_inv_so3(phi) @ T[:3, 3]
    return np.concatenate([rho, phi])


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint for the ``[rho, phi]`` ordering: ``T exp(xi) T^-1 = exp(Ad_T xi)``."""
    R, t = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[:3, 3:] = hat(t) @ R
    return Ad


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> bool:
    """True when ``T`` is a finite 4x4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0, 0, 0, 1], atol=tol)
    )


def parse_rigid(value, tol: float = 1e-6) -> np.ndarray:
    """A rigid transform written as nested lists: 4x4, or 3x4 with the last row [0, 0, 0, 1]
    implied. Raises ``ValueError`` saying what is wrong (shape, rotation, last row); each layer
    wraps it in its own error with the key's name."""
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("is not a matrix of numbers") from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"must be a 4x4 matrix of finite numbers, got shape {list(T.shape)}")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise ValueError(f"has the last row {T[3].tolist()}; a rigid transform's is [0, 0, 0, 1]")
    if not is_rigid(T, tol):
        raise ValueError("has a rotation part that is not orthonormal with determinant +1")
    return T


def transform_points(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Apply 4x4 ``T`` to ``(N, 3)`` points."""
    P = np.asarray(P, dtype=float)
    return P @ T[:3, :3].T + T[:3, 3]


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """The seed paper's error metrics (Eq. 29-30): rotation angle of ``R_est R_true^T`` (radians)
    and ``|t_est - t_true|`` (metres)."""
    dR = T_est[:3, :3] @ T_true[:3, :3].T
    return float(rotation_angle(dR)), float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))

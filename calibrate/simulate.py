"""The seed paper's simulation (Section IV, Tables I and II) at the pose level.

A UR5 (the nominal :data:`kinematics.UR5`, flange = TCP) makes ``per_group`` moves per board pose;
the wrist camera sees the board from 0.35-0.6 m at 15-40 degrees from a straight view around
varied axes, the fixed camera sees it from 0.55-0.75 m, and the board moves between groups.
A (the robot) is exact; B and C get the paper's noise: Gaussian on the three Euler angles of
each rotation (sequence :data:`EULER_SEQ`) and on each translation component.

The forward and inverse kinematics are the ground floor's (:mod:`hybrid_handeye.kinematics`), the
same the simulated robot of drivers/ uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hybrid_handeye import kinematics as kin
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.posedata import PoseData
from hybrid_handeye.calibrate.solvers.noise import NoiseModel

# The Euler convention of the paper's noise model: extrinsic x-y-z (roll about base x, then pitch
# about y, then yaw about z: R = Rz(yaw) Ry(pitch) Rx(roll)), scipy's "xyz". The paper does not
# say which; the Cramer-Rao bound of the study uses the same constant.
EULER_SEQ = "xyz"

# Table II: (Euler-angle sigma in degrees, translation sigma per component in mm).
NOISE_LEVELS = {"high": (0.2, 2.0), "medium": (0.1, 1.0), "low": (0.01, 0.1)}

# Table I, translations in mm.
_X_TRUE = [[-1, 0, 0, 0], [0, -1, 0, 20], [0, 0, 1, -50]]
_Y_TRUE = [[0, 0, -1, -100], [1, 0, 0, -300], [0, -1, 0, 100]]
_X_INIT = [[-0.9525, 0.1851, -0.2419, 3], [-0.1081, -0.9478, -0.2998, 22], [-0.2848, -0.2594, 0.9228, -48]]
_Y_INIT = [[-0.4044, -0.0298, -0.9141, -105], [0.9018, 0.1536, -0.4040, -294], [0.1524, -0.9877, -0.0352, 96]]


def _table_T(rows) -> np.ndarray:
    M = np.asarray(rows, dtype=float)
    T = np.eye(4)
    T[:3, :3] = tf.orthonormalize(M[:, :3])
    T[:3, 3] = M[:, 3] / 1000.0
    return T


def paper_truth() -> tuple[np.ndarray, np.ndarray]:
    """Table I's true X = T_tcp_wrist and Y = T_base_fixed (metres)."""
    return _table_T(_X_TRUE), _table_T(_Y_TRUE)


def paper_initial_guess() -> tuple[np.ndarray, np.ndarray]:
    """Table I's initial values X0, Y0 (metres; rotations orthonormalised, the table rounds them)."""
    return _table_T(_X_INIT), _table_T(_Y_INIT)


def paper_noise_model(noise="medium") -> NoiseModel | None:
    """The paper's noise (a level name or ``(deg, mm)``) as a solver :class:`NoiseModel`."""
    s = _noise_sigmas(noise)
    if s is None:
        return None
    rot, t = np.radians(s[0]), s[1] / 1000.0
    return NoiseModel(rot, t, rot, t, euler_seq=EULER_SEQ)


def _noise_sigmas(noise) -> tuple[float, float] | None:
    if noise is None:
        return None
    if isinstance(noise, str):
        if noise not in NOISE_LEVELS:
            raise ValueError(f"noise level {noise!r} is not one of {sorted(NOISE_LEVELS)}")
        return NOISE_LEVELS[noise]
    deg, mm = noise
    return float(deg), float(mm)


# A joint configuration with the tool pointing away from the base along -x (toward the fixed
# camera's view), the seed of every IK solve.
_Q_SEED = np.array([0.0, -2.0, 1.9, -1.47, -1.5708, 0.0])


# ---------------------------------------------------------------- noise -----------------------------------
def add_paper_noise(T: np.ndarray, sigma_rot_deg: float, sigma_t_mm: float, rng: np.random.Generator):
    """Table II's noise on transform(s) ``T`` (..., 4, 4): Gaussian with sigma ``sigma_rot_deg``
    on each of the Euler angles (:data:`EULER_SEQ`) and ``sigma_t_mm`` on each translation
    component (metres in, metres out)."""
    T = np.asarray(T, dtype=float)
    flat = T.reshape(-1, 4, 4)
    ang = tf.euler_from_matrix(flat[:, :3, :3], EULER_SEQ)
    ang = ang + np.radians(sigma_rot_deg) * rng.standard_normal(ang.shape)
    out = flat.copy()
    out[:, :3, :3] = [tf.matrix_from_euler(a, EULER_SEQ) for a in ang]
    out[:, :3, 3] += sigma_t_mm / 1000.0 * rng.standard_normal((flat.shape[0], 3))
    return out.reshape(T.shape)


# ---------------------------------------------------------------- the simulation --------------------------
@dataclass
class SimulatedPoses:
    data: PoseData  # noisy B and C, exact A
    X: np.ndarray  # true T_tcp_wrist
    Y: np.ndarray  # true T_base_fixed
    T_base_board: np.ndarray  # (n_groups, 4, 4) true board pose per group
    B_true: np.ndarray  # (N, 4, 4) noise-free T_wrist_board
    C_true: np.ndarray  # (N, 4, 4) noise-free T_fixed_board
    q: np.ndarray  # (N, 6) UR5 joint angles of each sample
    noise: tuple[float, float] | None  # (Euler sigma deg, translation sigma mm), None = noise-free

    @property
    def noise_model(self) -> NoiseModel | None:
        return paper_noise_model(self.noise)


def _random_axes(rng, n) -> np.ndarray:
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _board_pose_in_fixed(rng) -> np.ndarray:
    """A board pose C for a new group: 0.55-0.75 m in front of the fixed camera, facing it
    (tilted 5-25 degrees, any roll)."""
    roll = tf.exp_so3(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
    tilt_axis = np.array([*(_random_axes(rng, 1)[0, :2]), 0.0])
    tilt_axis /= np.linalg.norm(tilt_axis)
    R = tf.exp_so3(tilt_axis * np.radians(rng.uniform(5.0, 25.0))) @ roll
    t = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.55, 0.75)])
    return tf.make_T(R, t)


BOARD_CENTRE = np.array([0.12, 0.08, 0.0])  # the centre of a 7x5, 40 mm board in its own frame


def simulate_paper(n_groups: int, per_group: int = 10, noise="medium", rng=None, X=None, Y=None,
                   max_tries: int = 50) -> SimulatedPoses:
    """The paper's data: ``n_groups`` board poses x ``per_group`` UR5 moves.

    ``noise``: a Table II level name, ``(deg, mm)`` or None (noise-free). ``rng``: a
    numpy Generator or a seed. ``X``/``Y`` default to Table I's truths."""
    rng = np.random.default_rng(rng)
    X0, Y0 = paper_truth()
    X = X0 if X is None else np.asarray(X, dtype=float)
    Y = Y0 if Y is None else np.asarray(Y, dtype=float)
    sig = _noise_sigmas(noise)
    X_inv = tf.inv_T(X)
    W_all, A_all, q_all, g_all = [], [], [], []
    for j in range(n_groups):
        W = Y @ _board_pose_in_fixed(rng)
        centre = tf.transform_points(W, BOARD_CENTRE[None])[0]
        A_g, q_g = [], []
        for _ in range(max_tries):
            need = per_group - len(A_g)
            if need <= 0:
                break
            m = 2 * need
            # Camera orientation: the straight view of the board, turned 15-40 degrees about a
            # random axis (the view direction and the roll both change).
            ang = np.radians(rng.uniform(15.0, 40.0, m))
            R_cam = tf.exp_so3(_random_axes(rng, m) * ang[:, None]) @ W[:3, :3]
            dist = rng.uniform(0.35, 0.6, m)
            t_cam = centre[None] - dist[:, None] * R_cam[:, :, 2]
            T_cam = np.tile(np.eye(4), (m, 1, 1))
            T_cam[:, :3, :3] = R_cam
            T_cam[:, :3, 3] = t_cam
            A_target = T_cam @ X_inv
            q, err = kin.ik_numeric(A_target, _Q_SEED)
            A = kin.fk(q)
            # The board centre in the wrist camera as reached (A is what the IK achieved).
            depth = np.einsum("nij,j->ni", tf.inv_T(A @ X), np.append(centre, 1.0))[:, :3]
            off_axis = np.degrees(np.arctan2(np.linalg.norm(depth[:, :2], axis=1), depth[:, 2]))
            ok = (err < 1e-3) & (depth[:, 2] > 0.25) & (depth[:, 2] < 0.8) & (off_axis < 20.0)
            for i in np.flatnonzero(ok)[:need]:
                A_g.append(A[i])
                q_g.append(q[i])
        if len(A_g) < per_group:
            raise RuntimeError("simulate_paper: could not find reachable UR5 poses for a board pose")
        A_all += A_g
        q_all += q_g
        W_all.append(W)
        g_all += [j] * per_group
    A = np.array(A_all)
    groups = np.array(g_all, dtype=np.int64)
    W = np.array(W_all)
    B_true = X_inv[None] @ tf.inv_T(A) @ W[groups]
    C_true = tf.inv_T(Y)[None] @ W[groups]
    if sig is None:
        B, C = B_true.copy(), C_true.copy()
    else:
        B = add_paper_noise(B_true, sig[0], sig[1], rng)
        C = add_paper_noise(C_true, sig[0], sig[1], rng)
    return SimulatedPoses(
        data=PoseData(A=A, B=B, C=C, groups=groups), X=X.copy(), Y=Y.copy(), T_base_board=W,
        B_true=B_true, C_true=C_true, q=np.array(q_all), noise=sig)

"""Six-joint arm kinematics with explicit Denavit-Hartenberg parameters: forward kinematics,
the UR family's analytic inverse and a damped least-squares numeric inverse.

An arm's geometry is a frozen :class:`DHParameters` (per joint ``a``, ``d``, ``alpha`` and the
joint zero offset ``theta0``; metres and radians). Link ``i`` is the standard DH transform
``Rz(q_i + theta0_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; the chain gives ``T_base_flange``.
:data:`UR5` is the UR5's published table::

    d = [0.089159, 0, 0, 0.10915, 0.09465, 0.0823]
    a = [0, -0.425, -0.39225, 0, 0, 0]
    alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]
    theta0 = [0, 0, 0, 0, 0, 0]

At ``q = 0`` its flange sits at ``(a2 + a3, -(d4 + d6), d1 - d5)`` with
``R = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]``.

Every function takes the parameter set (default :data:`UR5`), so one arm can be modelled with
several: the published nominal one, the factory-calibrated one a controller computes with (the
nominal one with small deltas) and a perturbed "true" one.

- :func:`fk`, :func:`joint_frames` and :func:`link_transforms`, batched over ``q (..., 6)``: every
  joint of every configuration in one NumPy pass; :func:`jacobian`, the geometric Jacobian in
  closed form from the joint frames;
- :func:`ik_numeric`: damped least squares (Newton steps through :func:`jacobian`) from a seed,
  batched, for any parameter set; :func:`ik_branches`: the UR structure's closed form for many
  poses and all eight branches at once (what a path follows);
- :class:`ArmErrorModel`: how a real arm departs from its nominal model: the true parameter set is the
  nominal one perturbed once per arm (:meth:`ArmErrorModel.perturb`), and every pose reading carries
  fresh noise (:meth:`ArmErrorModel.read`);
- :class:`ArmKinematics`: a TCP offset (``[x, y, z, rx, ry, rz]`` in the flange frame, like the
  controller's ``get_tcp_offset``: ``T_base_tcp = T_base_flange @ T_flange_tcp``) and joint
  limits on top of a parameter set, with the closed-form inverse for arms of the UR structure
  (three parallel shoulder/elbow/wrist-1 axes; shoulder left/right x wrist up/down x elbow
  up/down: up to 8 solutions, each checked by forward kinematics). A table near that structure
  (a controller's calibrated one, a perturbed one: small twist and offset deltas) gets the same
  solutions: the closed form of its UR-structure part (:func:`ur_structure_part`), each refined
  by :func:`ik_numeric` through the table itself.

The ground floor: numpy and :mod:`hybrid_handeye.transforms` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from hybrid_handeye import transforms as tf

_UR_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True)
class DHParameters:
    """Standard DH parameters of a six-joint arm (metres, radians), one value per joint."""

    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]
    theta0: tuple[float, ...] = (0.0,) * 6

    def __post_init__(self):
        for name in ("a", "d", "alpha", "theta0"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 6 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"DH parameter {name} must be six finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, values)

    @property
    def ur_structure(self) -> bool:
        """Whether the closed-form inverse applies: the UR family's twists and zero entries
        (a1 = a4 = a5 = a6 = 0, d2 = d3 = 0); lengths and zero offsets are free."""
        return (self.alpha == _UR_ALPHA and self.a[0] == self.a[3] == self.a[4] == self.a[5] == 0.0
                and self.d[1] == self.d[2] == 0.0)


UR5 = DHParameters(a=(0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
                   d=(0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823),
                   alpha=_UR_ALPHA)


def ur_structure_part(params: DHParameters) -> DHParameters:
    """``params`` with the UR structure imposed (the UR's twists, ``a1 = a4 = a5 = a6 = 0``,
    ``d2 = d3 = 0``; the other lengths and the zero offsets kept): for a table near that
    structure, the one whose closed-form inverse starts the numeric one."""
    a, d = list(params.a), list(params.d)
    a[0] = a[3] = a[4] = a[5] = 0.0
    d[1] = d[2] = 0.0
    return DHParameters(a=a, d=d, alpha=_UR_ALPHA, theta0=params.theta0)


@dataclass(frozen=True)
class ArmErrorModel:
    """A pose error model of a real arm, in metres and radians (standard deviations, zero-mean
    Gaussian): ``link_m`` of every DH length ``a_i`` and ``d_i``, ``twist_rad`` of every twist
    ``alpha_i``, ``joint_zero_rad`` of every joint zero offset ``theta0_i`` (drawn once per arm),
    and per reading ``translation_m`` / ``rotation_rad`` per axis of the reported TCP pose (the
    position shifted, the orientation turned about the TCP, both along base-frame axes). The
    defaults are zero, a perfect arm; the simulated robot's settings carry a UR5's typical values."""

    link_m: float = 0.0
    twist_rad: float = 0.0
    joint_zero_rad: float = 0.0
    translation_m: float = 0.0
    rotation_rad: float = 0.0

    def __post_init__(self):
        for name in ("link_m", "twist_rad", "joint_zero_rad", "translation_m", "rotation_rad"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"arm error {name} must be a finite number >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    @property
    def kinematic(self) -> bool:
        return bool(self.link_m or self.twist_rad or self.joint_zero_rad)

    @property
    def noisy(self) -> bool:
        return bool(self.translation_m or self.rotation_rad)

    def scaled(self, k: float) -> ArmErrorModel:
        """Every standard deviation times ``k``."""
        return ArmErrorModel(*(float(k) * v for v in (self.link_m, self.twist_rad, self.joint_zero_rad,
                                                  self.translation_m, self.rotation_rad)))

    def perturb(self, params: DHParameters, rng) -> DHParameters:
        """A "true" parameter set: ``params`` with every length, twist and zero offset perturbed
        (the nominal set itself when the kinematic error is zero; ``rng`` is not drawn from)."""
        if not self.kinematic:
            return params
        rng = np.random.default_rng(rng)
        dev = rng.normal(size=(4, 6)) * np.array([[self.link_m], [self.link_m], [self.twist_rad],
                                                  [self.joint_zero_rad]])
        return DHParameters(a=np.add(params.a, dev[0]), d=np.add(params.d, dev[1]),
                            alpha=np.add(params.alpha, dev[2]), theta0=np.add(params.theta0, dev[3]))

    def read(self, T, rng) -> np.ndarray:
        """A reading of the pose ``T`` (4x4, or (..., 4, 4)): rotation ``exp(w) @ R``, position
        ``p + t`` (``w``, ``t`` drawn per reading, base-frame axes); ``T`` itself (copied) without
        noise (``rng`` is then not drawn from)."""
        T = np.array(T, dtype=float)
        if not self.noisy:
            return T
        rng = np.random.default_rng(rng)
        shape = T.shape[:-2]
        w = rng.normal(size=shape + (3,)) * self.rotation_rad
        t = rng.normal(size=shape + (3,)) * self.translation_m
        out = T.copy()
        R = tf.exp_so3(w.reshape(-1, 3)).reshape(shape + (3, 3))
        out[..., :3, :3] = R @ T[..., :3, :3]
        out[..., :3, 3] = T[..., :3, 3] + t
        return out


# A factory-calibrated UR5's typical residual error (drivers/sim/robot_settings.py gives the
# sources and the resulting TCP error, ~0.75 mm RMS): the simulated robot's defaults, and the
# shape the tests' offline generator (tests/support/synthetic.py) scales to a chosen error level.
UR5_TYPICAL_ERROR = ArmErrorModel(link_m=0.2e-3, twist_rad=math.radians(0.01), joint_zero_rad=math.radians(0.02),
                             translation_m=0.02e-3, rotation_rad=math.radians(0.001))

# How far a UR controller's factory-calibrated table departs from the nominal one, as small DH
# deltas (drawn once per simulated arm, drivers/sim/robot_settings.py: sized so that the nominal
# table misses the calibrated one's poses as three published real calibrations do, 2-4 mm over
# +-0.3 rad of every joint, 6-10 mm over +-1.5).
UR_FACTORY_CALIBRATION = ArmErrorModel(link_m=0.8e-3, twist_rad=math.radians(0.25), joint_zero_rad=math.radians(0.04))

UR5_JOINT_LIMITS = np.array([[-2 * np.pi, 2 * np.pi]] * 6)

_IK_CHECK_TOL = 1e-6  # metres / radians: an analytic solution whose FK misses by more is dropped
_REFINE_ITERATIONS = 20  # numeric steps from the UR-structure part's solution (a few converge from mm away)


# ---------------------------------------------------------------- forward ---------------------------------
def link_transforms(q, params: DHParameters = UR5) -> np.ndarray:
    """The six link transforms ``T_{i-1}_i`` for joints ``q`` (..., 6): shape (..., 6, 4, 4), every
    joint of every configuration in one pass."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise ValueError(f"six-joint kinematics needs 6 joint angles, got shape {q.shape}")
    theta = q + np.asarray(params.theta0)
    ct, st = np.cos(theta), np.sin(theta)
    alpha = np.asarray(params.alpha)
    ca, sa = np.cos(alpha), np.sin(alpha)
    a, d = np.asarray(params.a), np.asarray(params.d)
    out = np.zeros(q.shape + (4, 4))
    out[..., 0, 0] = ct
    out[..., 0, 1] = -st * ca
    out[..., 0, 2] = st * sa
    out[..., 0, 3] = a * ct
    out[..., 1, 0] = st
    out[..., 1, 1] = ct * ca
    out[..., 1, 2] = -ct * sa
    out[..., 1, 3] = a * st
    out[..., 2, 1] = sa
    out[..., 2, 2] = ca
    out[..., 2, 3] = d
    out[..., 3, 3] = 1.0
    return out


def joint_frames(q, params: DHParameters = UR5) -> np.ndarray:
    """The frames of the chain for joints ``q`` (..., 6): (..., 7, 4, 4) (base, after joint 1, ...,
    the flange), the product of :func:`link_transforms` taken over all configurations at once."""
    links = link_transforms(q, params)
    out = np.empty(links.shape[:-3] + (7, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    out[..., 1, :, :] = links[..., 0, :, :]
    for i in range(1, 6):
        out[..., i + 1, :, :] = out[..., i, :, :] @ links[..., i, :, :]
    return out


def fk(q, params: DHParameters = UR5, frames: bool = False):
    """``T_base_flange`` for joints ``q`` (..., 6): (..., 4, 4); with ``frames`` also the joint
    frames (..., 7, 4, 4) (base, after joint 1, ..., flange)."""
    F = joint_frames(q, params)
    T = F[..., 6, :, :]
    return (T, F) if frames else T.copy()


def _wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------- numeric inverse -------------------------
def jacobian(q, params: DHParameters = UR5, tcp_in_flange=None, frames=None) -> tuple[np.ndarray, np.ndarray]:
    """The geometric Jacobian at joints ``q`` (..., 6), in closed form from the joint frames (joint
    ``i`` turns about its frame's z axis ``z_i`` through ``p_i``: the tool point moves at
    ``z_i x (p - p_i)``, the tool turns at ``z_i``): ``(J (..., 6, 6), T (..., 4, 4))``, rows
    ``[v; w]`` in the base frame (``[dp, dphi]`` with ``R = exp(dphi) R0``), columns the joints, for
    the flange or the point ``tcp_in_flange`` (3,) of the flange frame; ``T`` is T_base_flange.
    ``frames``: :func:`joint_frames` of ``q`` when the caller has them."""
    F = joint_frames(q, params) if frames is None else frames
    T = F[..., 6, :, :]
    p = T[..., :3, 3] if tcp_in_flange is None else T[..., :3, :3] @ np.asarray(tcp_in_flange, float) + T[..., :3, 3]
    z = F[..., :6, :3, 2]  # joint axes (..., 6, 3)
    Jv = np.cross(z, p[..., None, :] - F[..., :6, :3, 3])
    return np.swapaxes(np.concatenate([Jv, z], axis=-1), -1, -2), T


def ik_numeric(T_target, q_seed, params: DHParameters = UR5, iterations: int = 100, damping: float = 1e-3,
               groups=None):
    """Damped least-squares inverse of :func:`fk` (the flange), batched, Newton steps through the
    closed-form :func:`jacobian`: ``(q (N, 6), pose error (N,))``, the error being |dp| (m) +
    |dphi| (rad) of the last iterate; ``q`` wrapped to [-pi, pi). ``groups`` (N,) ints: the rows
    of a group stop together once all of them have converged, as each group would in a call of
    its own (default: all rows one group)."""
    T_target = np.asarray(T_target, dtype=float).reshape(-1, 4, 4)
    q = np.broadcast_to(np.asarray(q_seed, dtype=float), (T_target.shape[0], 6)).copy()
    err = np.full(T_target.shape[0], np.inf)
    groups = np.zeros(len(q), int) if groups is None else np.asarray(groups)
    rows = np.arange(len(q))
    for _ in range(iterations):
        J, T = jacobian(q[rows], params)
        dp = T_target[rows, :3, 3] - T[:, :3, 3]
        dphi = tf.log_so3(T_target[rows, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2))
        e = np.concatenate([dp, dphi], axis=1)
        err[rows] = np.linalg.norm(dp, axis=1) + np.linalg.norm(dphi, axis=1)
        going = np.isin(groups[rows], groups[rows][~(err[rows] < 1e-10)])
        if not going.any():
            break
        rows, J, e = rows[going], J[going], e[going]
        JJt = J @ J.transpose(0, 2, 1) + damping**2 * np.eye(6)
        dq = np.einsum("nji,nj->ni", J, np.linalg.solve(JJt, e[..., None])[..., 0])
        step = np.linalg.norm(dq, axis=1, keepdims=True)
        q[rows] = q[rows] + dq * np.minimum(1.0, 0.5 / np.maximum(step, 1e-12))
    return _wrap(q), err


# ---------------------------------------------------------------- analytic inverse ------------------------
def ik_analytic(T_base_flange, params: DHParameters = UR5, q6_hint: float = 0.0) -> np.ndarray:
    """All (up to 8) joint solutions of an arm of the UR structure for ``T_base_flange``, each
    wrapped to [-pi, pi); shape (n, 6), n = 0 when the pose is out of reach. At a wrist
    singularity (sin q5 = 0) q6 is free: the solutions take ``q6 = q6_hint``."""
    T06 = np.asarray(T_base_flange, dtype=float)
    q, ok = ik_branches(T06, params, q6_hint)
    return _solutions_reaching(q[ok], T06, params)


def ik_branches(T_base_flange, params: DHParameters = UR5, q6_hint: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The closed-form inverse of an arm of the UR structure for poses ``T_base_flange``
    (..., 4, 4), every branch of every pose at once: ``(q (..., 8, 6), valid (..., 8))``, branch
    ``b`` = shoulder (``b // 4``: +psi, -psi) x wrist (``b // 2 % 2``: q5 >= 0, < 0) x elbow
    (``b % 2``: q3 >= 0, < 0), wrapped to [-pi, pi); ``valid`` False where the pose is out of
    reach on that branch (its ``q`` is then meaningless). Unchecked by forward kinematics; a
    branch followed along a path changes continuously except through a singularity."""
    if not params.ur_structure:
        raise ValueError("the analytic inverse needs an arm of the UR structure "
                         "(see DHParameters.ur_structure); use ik_numeric")
    T06 = np.asarray(T_base_flange, dtype=float)
    shape = T06.shape[:-2]
    T06 = T06.reshape(-1, 1, 4, 4)
    d4, d6 = params.d[3], params.d[5]
    a2, a3 = params.a[1], params.a[2]
    p06 = T06[..., :3, 3]
    p05 = p06 - d6 * T06[..., :3, 2]
    r = np.hypot(p05[..., 0], p05[..., 1])
    ok = r >= abs(d4) - 1e-12
    phi = np.arctan2(p05[..., 1], p05[..., 0])
    psi = np.arccos(np.clip(d4 / np.where(ok, r, 1.0), -1.0, 1.0))
    s1, s5, s3 = (np.array([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0]),
                  np.array([1.0, 1.0, -1.0, -1.0] * 2), np.array([1.0, -1.0] * 4))
    q1 = phi + s1 * psi + np.pi / 2
    c1, sn1 = np.cos(q1), np.sin(q1)
    c5 = (p06[..., 0] * sn1 - p06[..., 1] * c1 - d4) / d6
    ok = ok & (np.abs(c5) <= 1.0 + 1e-9)
    q5 = s5 * np.arccos(np.clip(c5, -1.0, 1.0))
    sn5 = np.sin(q5)
    T60 = tf.inv_T(T06[:, 0])[:, None]
    X, Y = T60[..., :3, 0], T60[..., :3, 1]
    singular = np.abs(sn5) < 1e-10
    sn5s = np.where(singular, 1.0, sn5)
    q6 = np.where(singular, q6_hint + params.theta0[5],
                  np.arctan2((-X[..., 1] * sn1 + Y[..., 1] * c1) / sn5s, (X[..., 0] * sn1 - Y[..., 0] * c1) / sn5s))
    T14 = tf.inv_T(_link_at(params, 0, q1)) @ T06 @ tf.inv_T(_link_at(params, 4, q5) @ _link_at(params, 5, q6))
    px, py = T14[..., 0, 3], T14[..., 1, 3]  # joints 2-4 move in frame 1's x-y plane
    c3 = (px * px + py * py - a2 * a2 - a3 * a3) / (2 * a2 * a3)
    ok = ok & (np.abs(c3) <= 1.0 + 1e-9)
    q3 = s3 * np.arccos(np.clip(c3, -1.0, 1.0))
    q2 = np.arctan2(py, px) - np.arctan2(a3 * np.sin(q3), a2 + a3 * np.cos(q3))
    T34 = tf.inv_T(_link_at(params, 1, q2) @ _link_at(params, 2, q3)) @ T14
    q4 = np.arctan2(T34[..., 1, 0], T34[..., 0, 0])
    q = _wrap(np.stack([q1, q2, q3, q4, q5, q6], axis=-1) - np.asarray(params.theta0))
    return q.reshape(shape + (8, 6)), ok.reshape(shape + (8,))


def _link_at(params: DHParameters, i: int, angle) -> np.ndarray:
    """Link ``i``'s transform at DH angles ``angle`` (..., the joint zero offset included): (..., 4, 4)."""
    ct, st = np.cos(angle), np.sin(angle)
    ca, sa = math.cos(params.alpha[i]), math.sin(params.alpha[i])
    out = np.zeros(np.shape(angle) + (4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2], out[..., 0, 3] = ct, -st * ca, st * sa, params.a[i] * ct
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2], out[..., 1, 3] = st, ct * ca, -ct * sa, params.a[i] * st
    out[..., 2, 1], out[..., 2, 2], out[..., 2, 3] = sa, ca, params.d[i]
    out[..., 3, 3] = 1.0
    return out


def _solutions_reaching(q: np.ndarray, T06: np.ndarray, params: DHParameters) -> np.ndarray:
    """The joint vectors of ``q`` (n, 6) whose forward kinematics reach ``T06`` within
    ``_IK_CHECK_TOL``, each once (equal modulo 2 pi: the first kept), in their order."""
    if not len(q):
        return q
    return _distinct(q[_reaching(q, T06, params)])


def _reaching(q: np.ndarray, T06: np.ndarray, params: DHParameters) -> np.ndarray:
    """Whether each of ``q`` (..., 6) reaches its ``T06`` (broadcast to (..., 4, 4)) within ``_IK_CHECK_TOL``."""
    Tc = fk(q, params)
    return ((np.max(np.abs(Tc[..., :3, 3] - T06[..., :3, 3]), axis=-1) < _IK_CHECK_TOL)
            & (np.max(np.abs(Tc[..., :3, :3] - T06[..., :3, :3]), axis=(-2, -1)) < _IK_CHECK_TOL))


def _distinct(q: np.ndarray) -> np.ndarray:
    """The joint vectors of ``q`` (n, 6) each once (equal modulo 2 pi: the first kept), in their order."""
    if not len(q):
        return q.reshape(0, 6)
    same = np.max(np.abs(_wrap(q[:, None] - q[None])), axis=2) < 1e-9  # (n, n)
    first = ~np.any(np.tril(same, k=-1), axis=1)  # not equal to an earlier one
    return q[first].reshape(-1, 6)


class ArmKinematics:
    """Forward/inverse kinematics of an arm (``params``, default :data:`UR5`) with a TCP offset
    and joint limits.

    ``joint_limits`` is a (6, 2) array ``[[lo, hi], ...]`` in radians, inside +-2 pi;
    ``tcp_offset`` is ``[x, y, z, rx, ry, rz]`` of the TCP in the flange frame.
    """

    def __init__(self, tcp_offset=None, joint_limits=None, params: DHParameters = UR5):
        if not isinstance(params, DHParameters):
            raise ValueError(f"params must be DHParameters, got {type(params).__name__}")
        self.params = params
        self.tcp_offset = np.zeros(6) if tcp_offset is None else np.asarray(tcp_offset, dtype=float).ravel()
        if self.tcp_offset.shape != (6,):
            raise ValueError("tcp_offset must be [x, y, z, rx, ry, rz]")
        self.T_flange_tcp = tf.T_from_pose6(self.tcp_offset)
        self.T_tcp_flange = tf.inv_T(self.T_flange_tcp)
        lim = UR5_JOINT_LIMITS.copy() if joint_limits is None else np.asarray(joint_limits, dtype=float)
        if lim.shape != (6, 2) or np.any(lim[:, 0] >= lim[:, 1]):
            raise ValueError("joint_limits must be six [low, high] pairs with low < high (radians)")
        if np.any(lim[:, 0] < UR5_JOINT_LIMITS[:, 0] - 1e-9) or np.any(lim[:, 1] > UR5_JOINT_LIMITS[:, 1] + 1e-9):
            raise ValueError("joint_limits must lie inside the UR5's +-2 pi")
        self.joint_limits = lim
        self._ur_part = params if params.ur_structure else ur_structure_part(params)

    # ------------------------------------------------------------------ forward
    def fk(self, q) -> np.ndarray:
        """T_base_tcp for joints ``q`` (6,)."""
        q = np.asarray(q, dtype=float).ravel()
        if q.shape != (6,):
            raise ValueError(f"six-joint kinematics needs 6 joint angles, got shape {q.shape}")
        return fk(q, self.params) @ self.T_flange_tcp

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.joint_limits[:, 0] - tol) and np.all(q <= self.joint_limits[:, 1] + tol))

    # ------------------------------------------------------------------ inverse
    def ik_all(self, T_base_tcp, q6_hint: float = 0.0) -> np.ndarray:
        """All (up to 8) joint solutions for ``T_base_tcp`` (see :func:`ik_analytic`); for a table
        off the UR structure, those of its UR-structure part refined through the table (the
        module docstring), each reaching the pose within ``_IK_CHECK_TOL``."""
        T = np.asarray(T_base_tcp, dtype=float) @ self.T_tcp_flange
        if self.params.ur_structure:
            return ik_analytic(T, self.params, q6_hint)
        seeds = ik_analytic(T, self._ur_part, q6_hint)
        if not len(seeds):
            return seeds
        q, _ = ik_numeric(np.repeat(T[None], len(seeds), axis=0), seeds, self.params, iterations=_REFINE_ITERATIONS)
        return _solutions_reaching(q, T, self.params)

    def ik(self, T_base_tcp, near=None) -> np.ndarray | None:
        """The solution inside the joint limits nearest (max-norm) to ``near`` (default: zeros),
        considering every +-2 pi equivalent of each joint; ``None`` when unreachable."""
        near = np.zeros(6) if near is None else np.asarray(near, dtype=float).ravel()
        return self._nearest(self.ik_all(T_base_tcp, q6_hint=float(near[5])), near)

    def ik_path(self, T_base_tcp, near) -> np.ndarray:
        """:meth:`ik` along a path of poses ``T_base_tcp`` (N, 4, 4), each sample's solution the
        one nearest the previous sample's (the first's nearest ``near``), the same joints as N
        calls of :meth:`ik` give, with the inverses of all samples computed in one batch: (k, 6),
        the samples before the first unreachable one (k = N when every sample is reachable)."""
        T = np.asarray(T_base_tcp, dtype=float) @ self.T_tcp_flange
        q = np.asarray(near, dtype=float).ravel()
        part = self._ur_part
        branches, ok = ik_branches(T, part, float(q[5]))
        seeds = [_distinct(b[k]) for b, k in zip(branches, ok & _reaching(branches, T[:, None], part))]
        # a wrist singularity frees q6: there the solution takes the previous sample's q6 (below)
        s5 = np.abs(np.sin(branches[..., 4] + part.theta0[4]))
        singular = np.any(ok & (s5 < 1e-8), axis=1)
        sols = seeds
        if not self.params.ur_structure and sum(map(len, seeds)):
            group = np.concatenate([np.full(len(x), i) for i, x in enumerate(seeds)])
            refined, _ = ik_numeric(T[group], np.concatenate(seeds), self.params,
                                    iterations=_REFINE_ITERATIONS, groups=group)
            good = _reaching(refined, T[group], self.params)
            sols = [_distinct(refined[(group == i) & good]) for i in range(len(T))]
        out = []
        for i, Ti in enumerate(T_base_tcp):
            q = self._nearest(self.ik_all(Ti, q6_hint=float(q[5])) if singular[i] else sols[i], q)
            if q is None:
                break
            out.append(q)
        return np.array(out).reshape(-1, 6)

    def _nearest(self, sols: np.ndarray, near: np.ndarray) -> np.ndarray | None:
        """The solution of ``sols`` (n, 6), at its +-2 pi equivalents inside the limits, nearest
        (max-norm) to ``near``; ``None`` when there is none."""
        q = self._nearest_equivalents(sols, near)
        if not len(q):
            return None
        d = np.abs(q - near)
        cost = np.max(d, axis=1) + 1e-3 * np.sum(d, axis=1)
        return q[int(np.argmin(cost))].copy()

    def reachable(self, T_base_tcp) -> bool:
        return self.ik(T_base_tcp) is not None

    def _nearest_equivalents(self, sols: np.ndarray, near: np.ndarray) -> np.ndarray:
        """Each solution of ``sols`` (n, 6) with every joint at its +-2 pi equivalent inside the
        limits nearest ``near``; solutions with a joint that has none are dropped: (m, 6)."""
        cands = sols[:, :, None] + 2 * np.pi * np.arange(-2, 3)  # (n, 6, 5)
        lo, hi = self.joint_limits[:, 0, None], self.joint_limits[:, 1, None]
        inside = (cands >= lo - 1e-9) & (cands <= hi + 1e-9)
        gap = np.where(inside, np.abs(cands - near[:, None]), np.inf)
        pick = np.argmin(gap, axis=2)
        ok = np.all(inside.any(axis=2), axis=1)
        return np.take_along_axis(cands, pick[..., None], axis=2)[..., 0][ok]

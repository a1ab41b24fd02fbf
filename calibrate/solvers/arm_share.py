"""The robot's kinematic accuracy in a pose-level solution's covariance.

The pose-level solve (:mod:`calibrate.solvers.ml`) takes the arm's reported poses ``A_i`` as
exact. A real arm stands at ``FK(q_i; DH + delta)`` while it reports ``FK(q_i; DH)``: one error
``delta`` (per joint ``a``, ``d``, ``alpha``, ``theta0``) for the whole session, with the robot's
stated kinematic accuracy as its zero-mean prior ``P``
(:class:`calibrate.bundle.kinematic.KinematicAccuracy`). Correlated across samples, it leaves a
bias in X and Y that the residuals do not show, so it enters the covariance as a consider
parameter (Schmidt): ``cov += B P B^T`` with ``B = d(X, Y) / d delta``.

``B`` by linearising the solver's normal equations at its solution: ``delta``'s k-th unit moves
every true pose by ``L_i e_k`` (``L_i``: the tool-frame sensitivity of the arm at ``q_i``,
:meth:`ArmModel.sensitivities`); the arm that really stood there and reported ``A_i`` is the same
as a reported pose moved by ``L_i e_k``, which changes the residuals by ``dr_k`` (central
differences). At a solution the gradient vanishes, so the first-order change of the unknowns is
``-H^-1 J^T D dr_k`` (``H = J^T D J``, the solve's own whitening and robust weights ``D``): the
X, Y part of it, with the board poses free, is column k of ``B``. One normal matrix, 2k residual
evaluations and k block solves: milliseconds for 50 samples.

Which truth the sigma is about: the physical transforms (as the bundle adjustment's, see
calibrate/bundle/kinematic.py), so a constant part of the arm error that X or Y absorbs counts.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.kinematic import KinematicAccuracy, arm_model
from hybrid_handeye.calibrate.posedata import PoseData
from hybrid_handeye.calibrate.solvers import ml
from hybrid_handeye.calibrate.solvers.solution import PoseSolution

_H = 1e-6  # central-difference step of delta (m, rad): residual changes of ~1e-6, far above rounding


@dataclass(frozen=True)
class ArmShare:
    """What the arm adds to a pose-level solution's covariance."""

    covariance: np.ndarray | None  # 12x12 over [dt_X, dphi_X, dt_Y, dphi_Y]; None: the arm is taken as exact
    why_not: str = ""  # why the arm is taken as exact (short), when it is
    model: str = ""  # the robot model whose DH table was used


@dataclass
class _Arm:
    """The part of a :class:`calibrate.dataset.Dataset` that :func:`arm_model` reads."""

    samples: dict[int, tuple[int, np.ndarray]]
    joints: dict[int, np.ndarray]
    robot: dict = field(default_factory=dict)


def _whitening(sol: PoseSolution, prob) -> list[np.ndarray]:
    """The sensor covariances the solve whitened with (per sensor block)."""
    noise = sol.noise
    if noise is not None and noise.euler_seq:
        return ml._sample_covariances(noise, prob)
    if sol.noise_covariances is not None:
        return list(np.asarray(sol.noise_covariances, dtype=float))
    s = noise.as_array()
    return [np.eye(3) * v**2 for v in s]


def _moved(prob, A: np.ndarray, u: np.ndarray):
    """``prob`` with the arm poses ``A`` moved by ``u`` (N, 6) in the tool frame:
    ``t + R u[:3]``, ``R exp(u[3:])``."""
    out = copy.copy(prob)
    R = A[:, :3, :3]
    out.RA = R @ tf.exp_so3(u[:, 3:])
    out.tA = A[:, :3, 3] + np.einsum("nij,nj->ni", R, u[:, :3])
    return out


def sensitivity(data: PoseData, sol: PoseSolution, dA: np.ndarray) -> np.ndarray:
    """(12, k): the first-order change of ``[dt_X, dphi_X, dt_Y, dphi_Y]`` (the covariance's
    parametrisation) of the ``ml`` solution ``sol`` of ``data`` per unit of each of k
    perturbations of the arm's poses, ``dA`` (N, 6, k): per sample the tool-frame
    ``[translation, rotation]`` the pose moves by (``t + R v``, ``R exp(w)``); the board poses
    follow freely."""
    if sol.T_base_board is None or sol.covariance is None:
        raise ValueError("the sensitivity needs the maximum-likelihood solution (method ml)")
    prob = ml._Problem(data)
    if sol.group_labels is not None and not np.array_equal(prob.labels, sol.group_labels):
        raise ValueError("the solution's board poses are not those of this data's groups")
    prob.set_whitening(_whitening(sol, prob))
    X, Y, W = (np.asarray(T, dtype=float) for T in (sol.X, sol.Y, sol.T_base_board))
    r, J = prob.evaluate(X, Y, W)
    rw, Jw = prob.whiten(r, J)
    wts, _ = ml._huber_weights(rw, ml.HUBER_K)
    normal = prob.normal_equations(Jw, rw, wts)  # H (its gradient is not used)
    sw = np.sqrt(wts)[:, :, None]
    Js = (Jw * sw[..., None]).reshape(prob.N, 12, 18)
    dA = np.asarray(dA, dtype=float).reshape(prob.N, 6, -1)
    out = np.zeros((12, dA.shape[2]))
    for c in range(dA.shape[2]):
        plus = _moved(prob, data.A, _H * dA[:, :, c]).evaluate(X, Y, W, jacobian=False)[0]
        minus = _moved(prob, data.A, -_H * dA[:, :, c]).evaluate(X, Y, W, jacobian=False)[0]
        dr = prob.whiten((plus - minus) / (2 * _H))[0]
        gs = np.einsum("nrp,nr->np", Js, (dr * sw).reshape(prob.N, 12))
        g = np.concatenate([gs[:, :12].sum(axis=0), prob.group_sum(gs[:, 12:]).reshape(-1)])
        out[:, c] = -normal.solve(g)[:12]
    return out


def arm_share(data: PoseData, sol: PoseSolution, joints, robot: dict | None,
              accuracy: KinematicAccuracy | None = None) -> ArmShare:
    """The covariance the arm's kinematic accuracy adds to ``sol`` (the ``ml`` solution of
    ``data``). ``joints``: (N, 6) the joint angles of ``data``'s samples (None: not recorded);
    ``robot``: the recording's robot metadata (``model``, ``tcp_offset``); ``accuracy``: the
    robot's stated accuracy (None: the robot section's ``rig.kinematic_accuracy``, else a
    typical UR5's). Where the kinematic model does not apply the share is None and says why."""
    if sol.covariance is None or sol.T_base_board is None:
        return ArmShare(None, f"the {sol.method} method gives no covariance")
    n = len(data)
    Q = None if joints is None else np.asarray(joints, dtype=float)
    if Q is None or Q.shape != (n, 6) or not np.all(np.isfinite(Q)):
        return ArmShare(None, "no joint angles recorded")
    arm = _Arm(samples={i: (int(g), A) for i, (g, A) in enumerate(zip(data.groups, data.A, strict=True))},
               joints=dict(enumerate(Q)), robot=dict(robot or {}))
    model, why = arm_model(arm, accuracy)
    if model is None:
        return ArmShare(None, why.rsplit(": ", 1)[0])
    B = sensitivity(data, sol, model.sensitivities(range(n)))
    cov = (B * model.sigma**2) @ B.T
    return ArmShare(0.5 * (cov + cov.T), model=model.model)


def with_arm_share(sol: PoseSolution, share: ArmShare) -> PoseSolution:
    """``sol`` with the arm's share added to its covariance (``sol`` itself when there is none)."""
    if share.covariance is None or sol.covariance is None:
        return sol
    return replace(sol, covariance=sol.covariance + share.covariance)

"""The bundle adjustment's rounds: Levenberg-Marquardt (calibrate/bundle/problem.py), then the noise
levels re-estimated by variance components and the robust loss's scale from the residuals, the
outlier views, corners and arm poses flagged and left out, until nothing changes; the kinematic
correction's ``auto`` decided once that solve has settled; the robot levels the data do not
support dropped at the end (calibrate/bundle/robot.py). :func:`run_rounds` returns a
:class:`Rounds`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from hybrid_handeye.calibrate.bundle.convergence import SolveInfo
from hybrid_handeye.calibrate.bundle.diagnostics import flag_outliers
from hybrid_handeye.calibrate.bundle.kinematic import ArmModel, initial_mode, supports_estimation
from hybrid_handeye.calibrate.bundle.noise import (
    INITIAL_NOISE,
    ROBOT_FLOOR,
    NoiseLevels,
    decide_pooling,
    initial_pooling,
)
from hybrid_handeye.calibrate.bundle.pose_field import PoseField
from hybrid_handeye.calibrate.bundle.problem import Problem
from hybrid_handeye.calibrate.bundle.robot import PINNED_SHARE, drop_unsupported

# a sample whose pose correction is beyond this many of the robot's sigmas (and 3x the median), 6 dof:
# its reported pose contradicts its images (a bumped board, a pose from another moment): flagged
SAMPLE_Z = 6.0


@dataclass(frozen=True)
class KinematicDecision:
    """The kinematic correction (calibrate/bundle/kinematic.py): the mode, the arm model (None:
    off), why, whether ``auto`` was still undecided when the rounds ended, and the cameras through
    the nominal kinematics when ``auto`` turned the estimation on (else None)."""

    mode: str
    model: ArmModel | None
    why: str
    pending: bool
    uncorrected: dict[str, np.ndarray] | None


@dataclass(frozen=True)
class Rounds:
    """The rounds' outcome: ``prob`` the last problem, solved (its ``state`` the solution); the
    views it could use (``candidates``: usable, with an initial board pose), those it used
    (``active``), the views flagged as outliers, the corners kept per view that lost
    some, every round's solve and the loss scale it ran at, per dataset view the last round's RMS
    without its outlier corners, and the kinematic decision."""

    prob: Problem
    candidates: np.ndarray
    active: np.ndarray
    flagged: np.ndarray
    keep: dict[int, np.ndarray]
    history: tuple[SolveInfo, ...]
    loss_scales: tuple[float, ...]
    rms: np.ndarray
    kinematics: KinematicDecision


def _update_noise(prob: Problem, noise: NoiseLevels) -> tuple[NoiseLevels, bool]:
    """``(noise, moved)``: the variance components of the last solve (within NOISE_BOUNDS), and
    whether any moved by more than NOISE_TOL (not counting a falling, pinned robot level); a kind
    pooled on trial whose axes the data tell apart is estimated per axis from then on
    (noise.decide_pooling), a move."""
    prob.covariance()
    est = prob.variance_components()
    if est is None:
        return noise, False
    new = est.clipped()
    decided = decide_pooling(new.pooled, prob.arm_bartlett_p)
    if decided != new.pooled:
        return dataclasses.replace(new, pooled=decided), True
    return new, new.moved_from(noise, prob.vc_share, PINNED_SHARE)


def _solve_round(prob: Problem, opts, round_: int, progress) -> SolveInfo:
    what = f"bundle adjustment, round {round_ + 1}"
    step = None if progress is None else (
        lambda it, rms: progress.count(what, it, None, f"iterations, RMS {rms:.3f} px", plain=False))
    info = prob.solve(opts.max_iterations, step)
    if progress is not None:
        progress.line(f"{what}: {info.iterations} iterations, RMS {info.initial_rms_px:.3f} -> "
                      f"{info.final_rms_px:.3f} px")
    return info


def _new_scale(prob: Problem, opts, scale: float, last: bool) -> tuple[float, bool]:
    """The robust loss's scale from the residuals (3 sigma within 0.3-5 px), when it is not given
    and moved by more than a quarter."""
    if opts.loss_scale_px:
        return scale, False
    new_scale = float(np.clip(3.0 * prob.robust_sigma(), 0.3, 5.0))
    moved = abs(new_scale - scale) > 0.25 * scale and not last
    return (new_scale if moved else scale), moved


def _outliers(prob: Problem, views, usable, active, flagged, keep, noise, opts, last: bool):
    """``(rms, new_flag, changed)`` after a round: the views' RMS without their outlier corners,
    the views newly flagged (their RMS far above their camera's median, their arm pose contradicted
    by their images, or too few corners left) and whether a view lost corners (``keep`` updated)."""
    sigma_hat = prob.robust_sigma()
    exclude = opts.exclude_outliers and not last
    bad, bad_obs = prob.corner_outliers(max(opts.corner_outlier_px, 5.0 * sigma_hat)) if exclude else ({}, None)
    rms = prob.view_rms_all(usable, bad_obs)  # judged without its outlier corners
    new_flag = flag_outliers(views, rms, active, opts) & ~flagged
    if prob.eiv and exclude:  # arm poses their images contradict
        far = set(prob.tcp_outliers(noise, SAMPLE_Z))
        new_flag |= np.array([v.sample in far for v in views]) & active & ~flagged
    changed = False
    for i, mask in bad.items():
        if new_flag[i]:
            continue
        k = keep.get(i, np.ones(views[i].count, dtype=bool)) & ~mask
        if k.sum() < max(opts.min_corners, 0.75 * views[i].count):
            new_flag[i] = True
        else:
            keep[i] = k
        changed = True
    return rms, new_flag, changed


def run_rounds(dataset, opts, usable: np.ndarray, init, P_all: np.ndarray, progress=None) -> Rounds:
    """The rounds from ``init`` (calibrate/bundle/initialise.py) over the ``usable`` views."""
    views = dataset.views
    state = init.copy_state()
    flagged = np.zeros(len(views), dtype=bool)
    active = usable & init.view_ok
    keep: dict[int, np.ndarray] = {}  # view -> corners kept (only views that lost some)
    history, scales = [], []
    kin_mode, kin_model, kin_why = initial_mode(dataset, opts)
    # a pose field is estimated after the solve through the reported poses has settled, as ``auto``
    # does: that solve's cameras are the ones deployed (they go with the poses the controller reports)
    field_first = kin_mode == "estimate" and isinstance(kin_model, PoseField)
    if kin_mode == "estimate" and not field_first:
        state.kin = np.zeros(len(kin_model.index))
    kin_pending = kin_mode == "auto" or field_first  # decided once the solve with the correction held at 0 has settled
    uncorrected = None
    max_rounds = (12 + 3 * kin_pending) if opts.robot_error else 6
    scale = float(opts.loss_scale_px) if opts.loss_scale_px else 1.0
    noise = dataclasses.replace(INITIAL_NOISE, pooled=initial_pooling(opts.arm_noise)) if opts.robot_error else None
    for round_ in range(max_rounds):
        prob = Problem(dataset, opts, active, state, P_all, scale, keep, noise=noise)
        history.append(_solve_round(prob, opts, round_, progress))
        scales.append(scale)
        state = prob.state
        last = round_ == max_rounds - 1
        rescale = False
        if noise is not None and not last:
            noise, rescale = _update_noise(prob, noise)
        scale, moved = _new_scale(prob, opts, scale, last)
        rescale = rescale or moved
        rms, new_flag, changed = _outliers(prob, views, usable, active, flagged, keep, noise, opts, last)
        if np.any(new_flag):
            flagged |= new_flag
            if opts.exclude_outliers and not last:
                active = usable & init.view_ok & ~flagged
                state.drop_unobserved(views, active)
                changed = True
        if not (changed or rescale):
            if kin_pending and not last and prob.kin is not None:
                kin_pending = False
                applied, kin_why = (True, kin_why) if field_first else supports_estimation(prob)
                if applied:
                    uncorrected = {n: T.copy() for n, T in state.cams.items()}  # through the nominal kinematics
                    state.kin = np.zeros(len(prob.kin.index))
                    state = state.copy_state()
                    continue
            break
        state = state.copy_state()
    if prob.eiv:  # robot levels the data do not support: dropped to the floor (the arm exact there)
        prob = drop_unsupported(prob, lambda nz, p=prob: Problem(dataset, opts, active, p.state.copy_state(), P_all,
                                                                  p.scale, keep, noise=nz),
                                ROBOT_FLOOR, opts.max_iterations)
    return Rounds(prob=prob, candidates=usable & init.view_ok, active=active, flagged=flagged, keep=keep,
                  history=tuple(history), loss_scales=tuple(scales), rms=rms,
                  kinematics=KinematicDecision(kin_mode, kin_model, kin_why, kin_pending, uncorrected))

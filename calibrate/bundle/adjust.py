"""The image-level solve: one bundle adjustment over every detected corner in every view.

:func:`bundle_adjust` runs the stages, each handing the next a typed result: the usable views
(:class:`Usable`) -> the initial values (calibrate/bundle/initialise.py) -> the rounds of solve
and outlier rejection (calibrate/bundle/rounds.py, :class:`Rounds`) -> the covariance and the
checks of calibrate/bundle/diagnostics.py (:class:`Checked`) -> the arm's kinematic share of
the covariance (:class:`KinematicShare`) -> the jackknife's inflation of the 1-sigma
(:class:`Uncertainty`) -> the :class:`BundleResult`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from hybrid_handeye.calibrate.bundle.convergence import BundleConvergence
from hybrid_handeye.calibrate.bundle.diagnostics import (
    board_scale,
    check_board_scale,
    check_rig,
    degeneracy_message,
    intrinsics_check,
    single_pose_warnings,
)
from hybrid_handeye.calibrate.bundle.empirical import (
    JackknifeFold,
    disagreement_warnings,
    empirical_sigma,
    inflate,
    inflation_factors,
    inflation_warning,
    jackknife,
)
from hybrid_handeye.calibrate.bundle.initialise import initialise
from hybrid_handeye.calibrate.bundle.kinematic import kinematic_summary
from hybrid_handeye.calibrate.bundle.noise import NoiseEstimate
from hybrid_handeye.calibrate.bundle.options import BundleOptions
from hybrid_handeye.calibrate.bundle.pose_field import FieldCorrection, PoseField
from hybrid_handeye.calibrate.bundle.result import BundleResult
from hybrid_handeye.calibrate.bundle.rounds import Rounds, run_rounds
from hybrid_handeye.calibrate.errors import CalibrationInputError, DegenerateDataError
from hybrid_handeye.calibrate.result import sigma_of_covariance

SCALE_PASSES = 4  # --estimate-board-scale: solves with the board re-scaled, at most


def bundle_adjust(dataset, options: BundleOptions | None = None, initial: dict[str, np.ndarray] | None = None,
                  progress=None, **kw) -> BundleResult:
    """Solve the image-level problem for every camera of ``dataset`` (a calibrate.dataset.Dataset).

    ``initial`` optionally maps camera names to initial poses (skips the closed forms for them).
    Keyword arguments override ``options`` fields (``board_mount="tool"``, ``refine_intrinsics=True``...).
    ``progress``: a calibrate.progress.Progress shown the solver's iterations (None: silent).
    """

    opts = options or BundleOptions()
    if kw:
        opts = dataclasses.replace(opts, **kw)
    opts.validate()
    if not opts.estimate_board_scale:
        return _adjust(dataset, opts, initial, progress=progress)
    factor, initial = 1.0, dict(initial or {})
    for _ in range(SCALE_PASSES):  # the board's points scaled by the estimate, solved again
        res = _adjust(dataset, opts, initial, factor, progress=progress)
        ds, sd = res.board_scale.pop("step") if res.board_scale else (0.0, float("nan"))
        factor *= 1 + ds
        initial = dict(res.cameras)
        if not abs(ds) > 0.05 * sd:
            break
    sq = float(dataset.board.square_length_m)
    res.board_scale = {"factor": factor, "sigma": sd, "square_length_m": factor * sq, "estimated": True}
    res.warnings.append(f"board scale estimated from the arm's motion (--estimate-board-scale): factor {factor:.5f} "
                        f"+- {sd:.5f} (1-sigma), squares {factor * sq * 1e3:.3f} +- {sd * sq * 1e3:.3f} mm against "
                        f"the rig file's {sq * 1e3:.3f} mm; the camera translations use the estimated size.")
    return res




@dataclass(frozen=True)
class Usable:
    """Per dataset view whether the solve can use it (its camera in the rig, enough corners on the
    board), and the warnings about corner ids that are not on the board."""

    mask: np.ndarray
    warnings: tuple[str, ...]


def usable_views(dataset, opts: BundleOptions, P_all: np.ndarray) -> Usable:
    for n, c in dataset.cameras.items():
        if c.intrinsics is None:
            raise CalibrationInputError(f"camera '{n}' has no intrinsics; add cameras.{n}.intrinsics to the rig file.")
    warnings = []
    usable = np.zeros(len(dataset.views), dtype=bool)
    for i, v in enumerate(dataset.views):
        ok_ids = (v.corner_ids >= 0) & (v.corner_ids < len(P_all))
        if not np.all(ok_ids):
            warnings.append(f"camera {v.camera} sample {v.sample}: {int((~ok_ids).sum())} corner ids are not on "
                            "the board; ignored.")
        usable[i] = v.camera in dataset.cameras and ok_ids.sum() >= opts.min_corners
    check_rig(dataset, opts, usable)
    return Usable(usable, tuple(warnings))


@dataclass(frozen=True)
class Checked:
    """At the solution: the covariance blocks (``("cam" | "intr" | "board", name)``), the corner
    noise they rest on (px), the board's scale by the arm's motion (its step when estimated, else
    the check; None: neither) and the intrinsics check (calibrate/bundle/diagnostics.py)."""

    covariance: dict
    sigma_px: float
    board_scale: dict | None
    intrinsics_check: dict


def covariance_and_checks(dataset, opts: BundleOptions, rounds: Rounds, P_all, warnings: list) -> Checked:
    """The covariance (refused as degenerate when the normal system is rank deficient) and the
    checks after the solve; their warnings appended to ``warnings``."""
    prob = rounds.prob
    cov, sigma_px, H_ok = prob.covariance()
    if not H_ok:
        raise DegenerateDataError(degeneracy_message(prob))
    if opts.estimate_board_scale:
        step = board_scale(prob)
        scale_info = {"step": step} if step is not None else None
    else:
        scale_info = check_board_scale(prob, dataset, warnings) if opts.check_board_scale else None
    if opts.board_mount == "static":
        warnings += single_pose_warnings(prob, dataset.views, rounds.active)
    intr_check = {}
    if not opts.refine_intrinsics and opts.check_intrinsics and not any("board.square_length_m" in w for w in warnings):
        intr_check = intrinsics_check(dataset, opts, rounds.active, prob.state, P_all, prob.scale, rounds.keep,
                                      warnings, noise=prob.noise)
    return Checked(cov, float(sigma_px), scale_info, intr_check)


def _view_warnings(dataset, opts: BundleOptions, rounds: Rounds, warnings: list) -> None:
    """Cameras every view of which was flagged (dropped from the solution's cameras) and the
    flagged views, into ``warnings``."""
    views, flagged, state = dataset.views, rounds.flagged, rounds.prob.state
    for n in [n for n in state.cams if n not in rounds.prob.cam_names]:
        warnings.append(f"camera '{n}' (mount: {dataset.cameras[n].mount}): every view was flagged as an outlier, "
                        "so it is not calibrated; check its mount in the rig file (a camera on the arm is mount: "
                        "wrist, one standing in the cell mount: fixed) and its intrinsics.")
        del state.cams[n]
    considered = int(rounds.candidates.sum())
    if flagged.sum() > 0.25 * max(1, considered):
        warnings.append(f"{int(flagged.sum())} of {considered} views were flagged: check the "
                        "rig file's intrinsics and board, or try --refine-intrinsics.")
    n_out = int(flagged.sum())
    if n_out:
        warnings.append(f"{n_out} view(s) flagged as outliers (RMS above {opts.outlier_factor:g}x their camera's "
                        "median): " + ", ".join(f"{views[i].camera}/sample {views[i].sample}"
                                                for i in np.nonzero(flagged)[0][:10]) + (" ..." if n_out > 10 else ""))


@dataclass(frozen=True)
class KinematicShare:
    """The arm's kinematic error in the covariance (calibrate/bundle/kinematic.py): per camera the
    6x6 share the DH parameters add and the part of it a jackknife can see, and the summary for the
    result (mode, applied, why, prior, correction ...)."""

    shares: dict[str, np.ndarray]
    seen: dict[str, np.ndarray]
    info: dict


def kinematic_share(rounds: Rounds, warnings: list) -> KinematicShare:
    prob, kin = rounds.prob, rounds.kinematics
    if prob.kin is None:
        return KinematicShare({}, {}, {"mode": "off", "applied": False,
                                       "why": kin.why or "no view depends on the arm's pose"})
    why = kin.why
    if kin.pending:
        why = "auto: the solve did not settle before the correction could be decided; not estimated"
    shares, seen, info = kinematic_summary(prob, kin.mode, why)
    warnings += [info["warning"]] if "warning" in info else []
    if kin.uncorrected is not None and prob.kin_estimate:
        info["uncorrected"] = {n: T.tolist() for n, T in kin.uncorrected.items() if n in prob.state.cams}
    if isinstance(prob.kin, PoseField):  # its frame: what a reader needs to apply it (pose_field.correction_of)
        info["field"] = {"center_m": [float(v) for v in prob.kin.center], "span_m": float(prob.kin.span)}
    return KinematicShare(shares, seen, info)


@dataclass(frozen=True)
class Uncertainty:
    """Per camera: the reported covariance (the model's, with the kinematic share, inflated where
    the jackknife is significantly larger: calibrate/bundle/empirical.py), the model's, the
    inflation test per block, and the jackknife's empirical 1-sigma."""

    covariance: dict[str, np.ndarray]
    model_covariance: dict[str, np.ndarray]
    inflation: dict[str, dict]
    empirical: dict[str, dict]
    folds: tuple[JackknifeFold, ...] = ()  # the jackknife's solves (empirical.JackknifeFold)


def jackknife_inflation(cams_cov: dict, jk: dict, kin: KinematicShare, warnings: list) -> Uncertainty:
    """``cams_cov``: the model's covariance per camera without the kinematic share; ``jk`` the
    jackknife (empirical.jackknife, {}: none)."""
    emp = empirical_sigma(jk)
    # the jackknife sees no session-wide kinematic bias: compared with the share it can see
    visible = {n: c + kin.seen.get(n, 0.0) for n, c in cams_cov.items()}
    for n in emp:  # what the jackknife is compared with (the disagreement warning's test)
        if n in visible:
            emp[n]["model_seen"] = sigma_of_covariance(visible[n])
    warnings += disagreement_warnings(emp, visible)
    cams_cov = {n: c + kin.shares[n] if n in kin.shares else c for n, c in cams_cov.items()}
    model_cov, inflation = dict(cams_cov), {}
    for n, j in jk.items():  # a jackknife significantly above the model: the visible part inflated to it
        if n in visible:
            f = inflation_factors(j["cov"], visible[n], j["units"])
            inflation[n] = f
            if any(b["factor"] > 1 for b in f.values()):
                cams_cov[n] = inflate(visible[n], f) + (model_cov[n] - visible[n])
                warnings.append(inflation_warning(n, model_cov[n], cams_cov[n], j["units"], j["by"], visible[n]))
    return Uncertainty(cams_cov, model_cov, inflation, emp)


def _adjust(dataset, opts: BundleOptions, initial, factor: float = 1.0, progress=None) -> BundleResult:
    """One solve with the board's points scaled by ``factor`` (1: the rig file's size); ``progress``
    as in :func:`bundle_adjust`."""
    from hybrid_handeye.calibrate.board import object_points

    t0 = time.perf_counter()
    P_all = object_points(dataset.board)[1] * factor
    usable = usable_views(dataset, opts, P_all)
    warnings = list(usable.warnings)
    intr = {n: c.intrinsics for n, c in dataset.cameras.items()}
    init = initialise(dataset, opts, usable.mask, intr, P_all, initial or {}, warnings)
    initial_cams = {k: v.copy() for k, v in init.state.cams.items()}
    rounds = run_rounds(dataset, opts, usable.mask, init, P_all, progress)
    checked = covariance_and_checks(dataset, opts, rounds, P_all, warnings)
    _view_warnings(dataset, opts, rounds, warnings)
    prob = rounds.prob
    convergence = BundleConvergence.of(rounds.history, rounds.loss_scales, time.perf_counter() - t0,
                                       prob.repeat_rho)
    r = prob._final[2]  # the final RMS of the problem that gave the answer (drop_unsupported may re-solve)
    convergence = dataclasses.replace(convergence, final_rms_px=float(np.sqrt(np.mean(np.sum(r * r, axis=1)))))
    jk, folds = jackknife(dataset, prob, rounds.active, P_all, rounds.keep) if opts.empirical_sigma else ({}, ())
    kin = kinematic_share(rounds, warnings)
    unc = jackknife_inflation({n: checked.covariance[("cam", n)] for n in prob.state.cams}, jk, kin, warnings)
    unc = dataclasses.replace(unc, folds=folds)
    res = _result(dataset, opts, rounds, checked, unc, kin, convergence, initial_cams, warnings + init.warnings)
    _final_rms(res, dataset, opts, usable.mask, rounds, P_all)
    return res


def _noise_estimate(prob, sigma_px: float) -> NoiseEstimate:
    if not prob.eiv:
        return NoiseEstimate(pixel_px=sigma_px)
    return prob.noise.estimate(sigma_px)


def _result(dataset, opts, rounds: Rounds, checked: Checked, unc: Uncertainty, kin: KinematicShare,
            convergence: BundleConvergence, initial_cams: dict, warnings: list) -> BundleResult:
    state, views, flagged = rounds.prob.state, dataset.views, rounds.flagged
    cov = checked.covariance
    isig = {n: {"fx": s[0], "fy": s[1], "cx": s[2], "cy": s[3], "dist": list(s[4:])}
            for (kind, n), s in cov.items() if kind == "intr"}
    used_samples = {views[i].sample for i in np.nonzero(rounds.active)[0]}
    res = BundleResult(
        cameras=dict(state.cams), mounts={n: dataset.cameras[n].mount for n in state.cams},
        covariance=unc.covariance, board_poses=dict(state.boards) if opts.board_mount == "static" else {},
        T_tcp_board=state.boards.get("tool") if opts.board_mount == "tool" else None,
        board_covariance={k[1]: v for k, v in cov.items() if k[0] == "board"}, intrinsics=dict(state.intr),
        intrinsics_sigma=isig, view_rms=rounds.rms, view_flagged=flagged, camera_rms={}, sigma_px=checked.sigma_px,
        convergence=convergence, options=opts, warnings=warnings, initial=initial_cams,
        samples_used=len(used_samples), corner_keep={i: m for i, m in rounds.keep.items() if not flagged[i]},
        board_scale=checked.board_scale, intrinsics_check=checked.intrinsics_check,
        noise=_noise_estimate(rounds.prob, checked.sigma_px), empirical_sigma=unc.empirical,
        kinematics=kin.info, model_covariance=unc.model_covariance, sigma_inflation=unc.inflation,
        arm_correction=_field_correction(rounds.prob), jackknife_folds=unc.folds)
    n_rej = sum(int((~m).sum()) for m in res.corner_keep.values())
    if n_rej:
        res.warnings.append(f"{n_rej} outlier corner(s) in {len(res.corner_keep)} view(s) were left out.")
    return res


def _field_correction(prob) -> FieldCorrection | None:
    if isinstance(prob.kin, PoseField) and prob.kin_estimate and prob.state.kin is not None:
        return FieldCorrection(prob.kin, prob.state.kin.copy())
    return None


def _final_rms(res: BundleResult, dataset, opts, usable: np.ndarray, rounds: Rounds, P_all) -> None:
    """Every usable view's RMS at the solution (also the excluded ones) and each camera's over
    every corner the solution used, into ``res``."""
    views, keep, state = dataset.views, rounds.keep, rounds.prob.state
    res.view_reprojected = rounds.prob.view_reprojections()  # the views the solve used, through its own state
    for i, v in enumerate(views):
        key = "tool" if opts.board_mount == "tool" else v.group
        if i in res.view_reprojected:
            sel, px = res.view_reprojected[i]
            res.view_rms[i] = float(np.sqrt(np.mean(np.sum((px - v.corners_px[sel]) ** 2, axis=1))))
        elif usable[i] and v.camera in state.cams and key in state.boards:  # excluded: through the arm's pose
            px = res.reproject(v, P_all)
            res.view_reprojected[i] = (np.arange(len(px)), px)
            res.view_rms[i] = float(np.sqrt(np.mean(np.sum((px - v.corners_px) ** 2, axis=1))))
    for n in state.cams:
        num = den = 0.0
        for i, v in enumerate(views):
            if v.camera == n and rounds.active[i] and np.isfinite(res.view_rms[i]):
                m = int(keep[i].sum()) if i in keep else v.count
                num += res.view_rms[i] ** 2 * m
                den += m
        res.camera_rms[n] = float(np.sqrt(num / den)) if den else float("nan")

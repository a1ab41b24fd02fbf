"""The image-level solve: one bundle adjustment over every detected corner in every view.

Rounds of Levenberg-Marquardt (calibrate/bundle/problem.py), each followed by the robust loss's
scale re-estimated from the residuals and the outlier views and corners flagged and left out,
until nothing changes; then the covariance and the checks of calibrate/bundle/diagnostics.py.
"""

from __future__ import annotations

import time

import numpy as np
from hybrid_handeye.calibrate.bundle.diagnostics import (
    board_scale,
    check_board_scale,
    check_rig,
    degeneracy_message,
    flag_outliers,
    intrinsics_check,
    single_pose_warnings,
)
from hybrid_handeye.calibrate.bundle.empirical import (
    disagreement_warnings,
    empirical_sigma,
    inflate,
    inflation_factors,
    inflation_warning,
    jackknife,
)
from hybrid_handeye.calibrate.bundle.initialise import initialise
from hybrid_handeye.calibrate.bundle.kinematic import initial_mode, kinematic_summary, supports_estimation
from hybrid_handeye.calibrate.bundle.kinematic_scale import SCALE_BOUNDS
from hybrid_handeye.calibrate.bundle.options import BundleOptions
from hybrid_handeye.calibrate.bundle.problem import Problem
from hybrid_handeye.calibrate.bundle.result import BundleResult
from hybrid_handeye.calibrate.bundle.robot import PINNED_SHARE, drop_unsupported
from hybrid_handeye.calibrate.errors import CalibrationInputError, DegenerateDataError
from hybrid_handeye.calibrate.result import sigma_of_covariance

# errors in variables: the first pass's noise levels (pixels; robot m and rad per tool axis; the scale of
# the kinematic prior, estimated only with the DH corrections: calibrate/bundle/kinematic_scale.py), then estimated
INITIAL_NOISE = (0.5, np.full(3, 1e-3), np.full(3, np.radians(0.05)), 1.0)
NOISE_BOUNDS = ((1e-3, 20.0), (1e-6, 0.05), (1e-6, 0.05), SCALE_BOUNDS)
SCALE_PASSES = 4  # --estimate-board-scale: solves with the board re-scaled, at most
NOISE_TOL = 0.05  # relative change of every noise level below which the variance components have converged
# a robot noise level still falling while the pixels hold less than PINNED_SHARE of its information:
# the prior already pins the corrections, stop there (drop_unsupported then tests it against zero)
# a sample whose pose correction is beyond this many of the robot's sigmas (and 3x the median), 6 dof:
# its reported pose contradicts its images (a bumped board, a pose from another moment): flagged
SAMPLE_Z = 6.0


def _update_noise(prob, noise):
    """``(noise, moved)``: the variance components of the last solve (within NOISE_BOUNDS), and
    whether any moved by more than NOISE_TOL (not counting a falling, pinned robot level)."""
    prob.covariance()
    est = prob.variance_components()
    if est is None:
        return noise, False
    new = tuple(np.clip(v, lo, hi) for v, (lo, hi) in zip(est, NOISE_BOUNDS))
    new = (float(new[0]), np.broadcast_to(new[1], 3).copy(), np.broadcast_to(new[2], 3).copy(), float(new[3]))
    moved = any(bool(np.any((np.abs(a - b) > NOISE_TOL * b) & ~((a < b) & (np.asarray(share) < PINNED_SHARE))))
                for a, b, share in zip(new, noise, prob.vc_share))
    return new, moved


def bundle_adjust(dataset, options: BundleOptions | None = None, initial: dict[str, np.ndarray] | None = None,
                  progress=None, **kw) -> BundleResult:
    """Solve the image-level problem for every camera of ``dataset`` (a calibrate.dataset.Dataset).

    ``initial`` optionally maps camera names to initial poses (skips the closed forms for them).
    Keyword arguments override ``options`` fields (``board_mount="tool"``, ``refine_intrinsics=True``...).
    ``progress``: a calibrate.progress.Progress shown the solver's iterations (None: silent).
    """

    opts = options or BundleOptions()
    if kw:
        opts = BundleOptions(**{**opts.__dict__, **kw})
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


def _adjust(dataset, opts: BundleOptions, initial, factor: float = 1.0, progress=None) -> BundleResult:
    """One solve with the board's points scaled by ``factor`` (1: the rig file's size); ``progress``
    as in :func:`bundle_adjust`."""
    from hybrid_handeye.calibrate.board import object_points

    t0 = time.perf_counter()
    ids_all, P_all = object_points(dataset.board)
    P_all = P_all * factor
    warnings: list[str] = []
    mounts = {n: c.mount for n, c in dataset.cameras.items()}
    for n, c in dataset.cameras.items():
        if c.intrinsics is None:
            raise CalibrationInputError(f"camera '{n}' has no intrinsics; add cameras.{n}.intrinsics to the rig file.")
    views = dataset.views
    usable = np.zeros(len(views), dtype=bool)
    for i, v in enumerate(views):
        ok_ids = (v.corner_ids >= 0) & (v.corner_ids < len(P_all))
        if not np.all(ok_ids):
            warnings.append(f"camera {v.camera} sample {v.sample}: {int((~ok_ids).sum())} corner ids are not on "
                            "the board; ignored.")
        usable[i] = v.camera in mounts and ok_ids.sum() >= opts.min_corners
    check_rig(dataset, opts, usable)

    intr = {n: c.intrinsics for n, c in dataset.cameras.items()}
    init = initialise(dataset, opts, usable, intr, P_all, initial or {}, warnings)
    state = init.copy_state()
    initial_cams = {k: v.copy() for k, v in state.cams.items()}

    flagged = np.zeros(len(views), dtype=bool)
    active = usable & init.view_ok
    keep: dict[int, np.ndarray] = {}  # view -> corners kept (only views that lost some)
    history = []
    kin_mode, kin_model, kin_why = initial_mode(dataset, opts)
    if kin_mode == "estimate":
        state.kin = np.zeros(len(kin_model.index))
    kin_pending = kin_mode == "auto"  # decided once the solve with the correction held at 0 has settled
    uncorrected = None
    max_rounds = (12 + 3 * kin_pending) if opts.robot_error else 6
    scale = float(opts.loss_scale_px) if opts.loss_scale_px else 1.0
    noise = INITIAL_NOISE if opts.robot_error else None
    for round_ in range(max_rounds):
        prob = Problem(dataset, opts, active, state, P_all, scale, keep, noise=noise)
        what = f"bundle adjustment, round {round_ + 1}"
        step = None if progress is None else (
            lambda it, rms, what=what: progress.count(what, it, None, f"iterations, RMS {rms:.3f} px", plain=False))
        info = prob.solve(opts.max_iterations, step)
        if progress is not None:
            progress.line(f"{what}: {info['iterations']} iterations, RMS {info['initial_rms_px']:.3f} -> "
                          f"{info['final_rms_px']:.3f} px")
        state = prob.state
        info["round"] = round_
        info["loss_scale_px"] = scale
        history.append(info)
        last = round_ == max_rounds - 1
        sigma_hat = prob.robust_sigma()
        rescale = False
        if noise is not None and not last:
            noise, moved = _update_noise(prob, noise)
            rescale = rescale or moved
        if not opts.loss_scale_px:
            new_scale = float(np.clip(3.0 * sigma_hat, 0.3, 5.0))
            moved = abs(new_scale - scale) > 0.25 * scale and not last
            scale = new_scale if moved else scale
            rescale = rescale or moved
        bad, bad_obs = ({}, None)
        if opts.exclude_outliers and not last:
            bad, bad_obs = prob.corner_outliers(max(opts.corner_outlier_px, 5.0 * sigma_hat))
        rms = prob.view_rms_all(usable, bad_obs)  # judged without its outlier corners
        new_flag = flag_outliers(views, rms, active, opts) & ~flagged
        if prob.eiv and opts.exclude_outliers and not last:  # arm poses their images contradict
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
        if np.any(new_flag):
            flagged |= new_flag
            if opts.exclude_outliers and not last:
                active = usable & init.view_ok & ~flagged
                state.drop_unobserved(views, active)
                changed = True
        if not (changed or rescale):
            if kin_pending and not last and prob.kin is not None:
                kin_pending = False
                applied, kin_why = supports_estimation(prob)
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
                                (NOISE_BOUNDS[1][0], NOISE_BOUNDS[2][0]), opts.max_iterations)
        state = prob.state
    cov, sigma_px, H_ok = prob.covariance()
    if not H_ok:
        raise DegenerateDataError(degeneracy_message(prob))
    if opts.estimate_board_scale:
        step = board_scale(prob)
        board_scale_info = {"step": step} if step is not None else None
    else:
        board_scale_info = check_board_scale(prob, dataset, warnings) if opts.check_board_scale else None
    if opts.board_mount == "static":
        warnings += single_pose_warnings(prob, views, active)
    intr_check = {}
    if not opts.refine_intrinsics and opts.check_intrinsics and not any("board.square_length_m" in w for w in warnings):
        intr_check = intrinsics_check(dataset, opts, active, state, P_all, prob.scale, keep, warnings, noise=prob.noise)
    for n in [n for n in state.cams if n not in prob.cam_names]:
        warnings.append(f"camera '{n}' (mount: {mounts[n]}): every view was flagged as an outlier, so it is not "
                        "calibrated; check its mount in the rig file (a camera on the arm is mount: wrist, one "
                        "standing in the cell mount: fixed) and its intrinsics.")
        del state.cams[n]
    if flagged.sum() > 0.25 * max(1, (usable & init.view_ok).sum()):
        warnings.append(f"{int(flagged.sum())} of {int((usable & init.view_ok).sum())} views were flagged: check the "
                        "rig file's intrinsics and board, or try --refine-intrinsics.")
    camera_rms: dict[str, float] = {}  # filled below from the final per-view residuals
    n_out = int(flagged.sum())
    if n_out:
        warnings.append(f"{n_out} view(s) flagged as outliers (RMS above {opts.outlier_factor:g}x their camera's "
                        "median): " + ", ".join(f"{views[i].camera}/sample {views[i].sample}"
                                                for i in np.nonzero(flagged)[0][:10]) + (" ..." if n_out > 10 else ""))
    convergence = {
        "iterations": int(sum(h["iterations"] for h in history)),
        "rounds": len(history),
        "converged": bool(history[-1]["converged"]),
        "initial_rms_px": float(history[0]["initial_rms_px"]),
        "final_rms_px": float(history[-1]["final_rms_px"]),
        "loss_scale_px": float(history[-1]["loss_scale_px"]),
        "cost_history": [float(c) for h in history for c in h["cost_history"]],
        "round_iterations": [int(h["iterations"]) for h in history],
        "seconds": round(time.perf_counter() - t0, 4),
        # fixed cameras: correlation of a corner's residuals over a group's repeated views (1: identical
        # frames); the covariance counts those views as the independent information they hold
        "repeat_correlation": {n: round(v, 4) for n, v in prob.repeat_rho.items()},
    }
    noise_levels = {"pixel_px": float(sigma_px)}
    if prob.eiv:
        st_, sr = np.broadcast_to(prob.noise[1], 3), np.broadcast_to(prob.noise[2], 3)
        noise_levels.update(robot_translation_mm=float(np.sqrt(np.mean(st_ ** 2)) * 1e3),
                            robot_rotation_deg=float(np.degrees(np.sqrt(np.mean(sr ** 2)))),
                            robot_translation_mm_tool_xyz=[float(v * 1e3) for v in st_],
                            robot_rotation_deg_tool_xyz=[float(np.degrees(v)) for v in sr])
    cams_cov = {n: cov[("cam", n)] for n in state.cams}
    jk = jackknife(dataset, prob, active, P_all, keep) if opts.empirical_sigma else {}
    emp = empirical_sigma(jk)
    kin_info, seen = {"mode": "off", "applied": False, "why": kin_why or "no view depends on the arm's pose"}, {}
    if prob.kin is not None:  # the kinematic parameters' share (consider covariance or posterior)
        if kin_pending:
            kin_why = "auto: the solve did not settle before the correction could be decided; not estimated"
        shares, seen, kin_info = kinematic_summary(prob, kin_mode, kin_why)
        warnings += [kin_info["warning"]] if "warning" in kin_info else []
        if uncorrected is not None and prob.kin_estimate:
            kin_info["uncorrected"] = {n: T.tolist() for n, T in uncorrected.items() if n in state.cams}
    # the jackknife sees no session-wide kinematic bias: compared with the share it can see
    visible = {n: c + seen.get(n, 0.0) for n, c in cams_cov.items()}
    for n in emp:  # what the jackknife is compared with (the disagreement warning's test)
        if n in visible:
            emp[n]["model_seen"] = sigma_of_covariance(visible[n])
    warnings += disagreement_warnings(emp, visible)
    if prob.kin is not None:
        cams_cov = {n: c + shares[n] if n in shares else c for n, c in cams_cov.items()}
    model_cov, inflation = dict(cams_cov), {}
    for n, j in jk.items():  # a jackknife significantly above the model: the visible part inflated to it
        if n in visible:
            f = inflation_factors(j["cov"], visible[n], j["units"])
            inflation[n] = f
            if any(b["factor"] > 1 for b in f.values()):
                cams_cov[n] = inflate(visible[n], f) + (model_cov[n] - visible[n])
                warnings.append(inflation_warning(n, model_cov[n], cams_cov[n], j["units"], j["by"], visible[n]))
    board_cov = {k[1]: v for k, v in cov.items() if k[0] == "board"}
    isig = {n: {"fx": s[0], "fy": s[1], "cx": s[2], "cy": s[3], "dist": list(s[4:])}
            for (kind, n), s in cov.items() if kind == "intr"}
    used_samples = {views[i].sample for i in np.nonzero(active)[0]}
    res = BundleResult(
        cameras=dict(state.cams), mounts={n: mounts[n] for n in state.cams}, covariance=cams_cov,
        board_poses=dict(state.boards) if opts.board_mount == "static" else {},
        T_tcp_board=state.boards.get("tool") if opts.board_mount == "tool" else None,
        board_covariance=board_cov, intrinsics=dict(state.intr), intrinsics_sigma=isig,
        view_rms=rms, view_flagged=flagged, camera_rms=camera_rms, sigma_px=sigma_px, convergence=convergence,
        options=opts, warnings=warnings + init.warnings, initial=initial_cams, samples_used=len(used_samples),
        corner_keep={i: m for i, m in keep.items() if not flagged[i]}, board_scale=board_scale_info,
        intrinsics_check=intr_check, noise=noise_levels, empirical_sigma=emp, kinematics=kin_info,
        model_covariance=model_cov, sigma_inflation=inflation)
    n_rej = sum(int((~m).sum()) for m in res.corner_keep.values())
    if n_rej:
        res.warnings.append(f"{n_rej} outlier corner(s) in {len(res.corner_keep)} view(s) were left out.")
    res.view_reprojected = prob.view_reprojections()  # the views the solve used, through its own state
    for i, v in enumerate(views):  # every usable view, also the excluded ones, at the solution
        key = "tool" if opts.board_mount == "tool" else v.group
        if i in res.view_reprojected:
            sel, px = res.view_reprojected[i]
            res.view_rms[i] = float(np.sqrt(np.mean(np.sum((px - v.corners_px[sel]) ** 2, axis=1))))
        elif usable[i] and v.camera in state.cams and key in state.boards:  # excluded: through the arm's pose
            e2 = np.sum((res.reproject(v, P_all) - v.corners_px) ** 2, axis=1)
            res.view_reprojected[i] = (np.arange(len(e2)), res.reproject(v, P_all))
            res.view_rms[i] = float(np.sqrt(np.mean(e2)))
    for n in state.cams:  # RMS over every corner the solution used
        num = den = 0.0
        for i, v in enumerate(views):
            if v.camera == n and active[i] and np.isfinite(res.view_rms[i]):
                m = int(keep[i].sum()) if i in keep else v.count
                num += res.view_rms[i] ** 2 * m
                den += m
        camera_rms[n] = float(np.sqrt(num / den)) if den else float("nan")
    r = prob._final[2]  # the final RMS of the problem that gave the answer (drop_unsupported may re-solve)
    res.convergence["final_rms_px"] = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    return res


"""The checks after the image-level solve and their messages to the user: can the rig be solved
at all, which views are outliers, which unknowns the views leave undetermined, does the board's
size agree with the arm's motion, do the rig file's intrinsics fit the images."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hybrid_handeye.calibrate.bundle.options import (
    FOCAL_REL_GIVEN,
    SCALE_EXPLAINED_Z,
    SCALE_WARNING,
)
from hybrid_handeye.calibrate.bundle.problem import Problem
from hybrid_handeye.calibrate.errors import CalibrationInputError, DegenerateDataError
from hybrid_handeye.calibrate.lsq import null_direction


def intrinsics_check(dataset, opts, active, state, P_all, scale, keep, warnings, noise=None) -> dict:
    """With the intrinsics held fixed: one Gauss-Newton step of the problem with them free, from
    the solution. A camera whose pose that step moves by more than 3 of its (refined-intrinsics)
    sigmas, with an intrinsics change beyond 5 sigma, gets a warning: the rig file's intrinsics do
    not fit the images (0.3 % of focal length moves a camera by ~1 mm, with the reprojection
    error hardly changed). Returns {camera: {shift_mm, sigma_mm, fx_percent, ...}}."""
    ropts = replace(opts, refine_intrinsics=True)
    p = Problem(dataset, ropts, active, state, P_all, scale, keep, noise=noise)
    p._final = (None, None, None)
    try:
        cov, _, ok = p.covariance()
    except np.linalg.LinAlgError:
        return {}
    if not ok:
        return {}
    dx = p._final[0].step()
    out = {}
    for n in p.cam_names:
        o, oi = p.cam_off[n], p.intr_off[n]
        shift = float(np.linalg.norm(dx[o:o + 3]))
        sig_t = float(np.sqrt(max(np.trace(cov[("cam", n)][:3, :3]), 0.0)))
        m = 4 + p.n_dist[n]
        dth, sth = dx[oi:oi + m], np.maximum(np.asarray(cov[("intr", n)][:m]), 1e-300)
        K = state.intr[n].K
        info = {"shift_mm": shift * 1e3, "sigma_mm": sig_t * 1e3, "fx_percent": 100 * dth[0] / K[0, 0],
                "fy_percent": 100 * dth[1] / K[1, 1], "cx_px": float(dth[2]), "cy_px": float(dth[3]),
                "max_z": float(np.max(np.abs(dth / sth)))}
        out[n] = info
        if shift > 3 * sig_t and info["max_z"] > 5:
            warnings.append(
                f"camera '{n}': the images do not fit the rig file's intrinsics: refining them would change fx by "
                f"{info['fx_percent']:+.2f} %, fy by {info['fy_percent']:+.2f} %, cx, cy by {info['cx_px']:+.1f}, "
                f"{info['cy_px']:+.1f} px and move the camera by {shift * 1e3:.2f} mm ({shift / sig_t:.0f}x its "
                f"1-sigma of {sig_t * 1e3:.2f} mm). Check cameras.{n}.intrinsics (calibrated at this resolution "
                "and focus?) or calibrate with --refine-intrinsics.")
    return out


def flag_outliers(views, rms, active, opts) -> np.ndarray:
    flag = np.zeros(len(views), dtype=bool)
    cams = {v.camera for v in views}
    for c in cams:
        idx = np.array([i for i, v in enumerate(views) if v.camera == c and active[i] and np.isfinite(rms[i])])
        if len(idx) < 3:
            continue
        med = float(np.median(rms[idx]))
        thr = max(opts.outlier_factor * med, opts.outlier_min_px)
        flag[idx[rms[idx] > thr]] = True
    return flag


# ---------------------------------------------------------------------------------------------- solvability

def check_rig(dataset, opts, usable) -> None:
    mounts = {n: c.mount for n, c in dataset.cameras.items()}
    seen = {v.camera for v, u in zip(dataset.views, usable) if u}
    if not seen:
        raise CalibrationInputError(f"no camera of {dataset.source or 'the input'} saw the board in any view (with "
                                    f">= {opts.min_corners} corners); check the board settings in the rig file "
                                    "(type, squares, dictionary, legacy_pattern) and the images.")
    wrist = [n for n in seen if mounts[n] == "wrist"]
    fixed = [n for n in seen if mounts[n] == "fixed"]
    silent = sorted(n for n, m in mounts.items() if m == "wrist" and n not in seen)
    if opts.board_mount == "static" and not wrist and silent:
        raise CalibrationInputError(
            f"wrist camera(s) {', '.join(silent)} of {dataset.source or 'the input'} gave no view of the board "
            "(no images of them, or the board not found in any), and without a wrist camera's "
            f"views the fixed cameras cannot be calibrated with the board standing still. Add the images of "
            f"{', '.join(silent)} (a capture folder: images/<camera>/<sample>.png), or check that they show the "
            "board.")
    if opts.board_mount == "static" and not wrist:
        raise DegenerateDataError(
            "only fixed cameras saw the board, and with the board standing still in each group a fixed camera's "
            "pose and the board's pose cannot be told apart. Attach the board to the tool and calibrate with "
            "--board-mount tool, or add a wrist camera that sees the board.")
    if opts.board_mount == "tool" and wrist:
        raise DegenerateDataError(
            f"wrist camera(s) {', '.join(sorted(wrist))} see the board, but with the board on the tool a wrist "
            "camera never moves relative to it, so its pose is not observable. Calibrate wrist cameras with the "
            "board standing still (--board-mount static), or leave them out of this session.")
    if opts.board_mount == "tool" and not fixed:
        raise DegenerateDataError("with the board on the tool a fixed camera must see it; none did.")


def scale_message(dataset, k: float, what: str, explained: dict | None = None) -> str:
    s = float(dataset.board.square_length_m)
    beyond = "" if explained is None else (
        f" That is more than the robot's and the intrinsics' errors can explain (at most "
        f"{100 * SCALE_EXPLAINED_Z * explained['total']:.2g} %: {SCALE_EXPLAINED_Z:g}x the combined 1-sigma of the "
        f"arm's scale {100 * explained['robot']:.2g} %, the focal length's {100 * explained['focal']:.2g} % and "
        f"the measurement's {100 * explained['measurement']:.2g} %).")
    return (f"{what}: the board poses the camera sees and the arm's motion disagree in scale by a factor of {k:.4g}: "
            f"the board's squares measure {k * s * 1e3:.3f} mm by the arm's motion, but board.square_length_m in the "
            f"rig file says {s * 1e3:.3f} mm.{beyond} Measure a printed square (printers often scale a page to fit) "
            "and set board.square_length_m (and marker_length_m) to the measured size in metres. If the board is "
            "right, the camera's intrinsics are off (focal length: check the rig file's K or use "
            "--refine-intrinsics) or the arm poses (T_base_tcp) are not in metres. If the board, intrinsics and poses "
            "are right and the arm's own motion is what is off (its kinematics), go on with --no-board-scale-check: "
            "the solve then keeps the rig file's board size and the translations carry the arm's scale error; or let "
            "the solve estimate the board's size from the arm's motion with --estimate-board-scale (reported with "
            "its 1-sigma).")


def board_scale(prob: Problem) -> tuple[float, float] | None:
    """``(ds, sigma)``: the relative change of the board's size (all board points scaled by
    ``1 + ds``) that best fits the inlier corners, every other unknown re-fitted, by one
    Gauss-Newton step from the solution; None when it is not determined. The arm's
    translations fix the scale, so ``ds`` far from 0 means a wrong square length."""
    normal = prob._final[0]
    r, parts, wts = prob._ne  # the covariance's evaluation at the solution, same weights as normal
    w = np.einsum("mij,mj->mi", np.array([prob.state.boards[k][:3, :3] for k in prob.board_keys])[prob.bi], prob.P)
    Jr = parts[1][:, :, :3]  # d pixel / d board translation = d pixel / d point in the board's parent
    js = np.einsum("mij,mj->mi", Jr, w)  # points scaled about the board origin: dp = ds * R_b P
    jw = js * wts[:, None]
    h = prob.column_vector(jw, parts)
    hss = float(np.sum(jw * js))
    gs = float(np.sum(jw * r))
    Hih = normal.solve(h)
    schur = hss - float(h @ Hih)
    if not np.isfinite(schur) or schur <= 1e-9 * max(hss, 1e-300):
        return None
    ds = -(gs - float(Hih @ normal.gradient())) / schur
    dof = 2 * int(wts.sum()) - prob.n_params - 1
    s2 = prob.noise.pixel_px ** 2 if prob.eiv else float(np.sum(wts * np.sum(r * r, axis=1)) / max(dof, 1))
    return float(ds), float(np.sqrt(s2 / schur))


def degeneracy_message(prob: Problem) -> str:
    normal = prob._final[0]
    bad_b, v = normal.deficiency()
    names = []
    for j in bad_b:
        k = prob.board_keys[j]
        names.append("the board on the tool" if k == "tool" else f"the board of group {k}")
    if not len(bad_b):
        v = np.abs(null_direction(normal.reduce()[0]) if v is None else v)
        for n, o in prob.cam_off.items():
            if v[o:o + 6].max() > 0.2:
                names.append(f"camera '{n}'")
        for n, o in prob.intr_off.items():
            if v[o:o + 4 + prob.n_dist[n]].max() > 0.2:
                names.append(f"the intrinsics of '{n}'")
    what = ", ".join(names) or "the unknowns"
    return (f"the views do not determine {what} (the problem is degenerate: e.g. all arm rotations about one "
            "axis, a camera seen in one pose only, or too few views for intrinsics refinement). Add arm moves "
            "that rotate the tool about different axes and tilt the board relative to the cameras.")


def explainable_scale(prob: Problem, dataset, sd: float, ds: float = 0.0) -> dict:
    """The relative scale discrepancy (1-sigma) between the board and the arm's motion that is no
    mistake in the board's size: ``{robot, focal, measurement, total}`` (total: their root sum of
    squares).

    - robot: the arm's kinematics. Nominal kinematics err by a pose-dependent amount the solve
      measures as the robot's translation noise ``s_t`` (errors in variables); over motions that
      span ``L`` (RMS distance of the tcp positions from their centroid) such an error shifts the
      apparent length of the motions, hence the board's scale, by up to ``s_t / L``. (Its random
      share over the samples is already in the measurement's sigma; this is the systematic part.)
      A scale discrepancy ``ds`` itself misfits the arm's translations by up to ``|ds| L``, which
      the corrections absorb and ``s_t`` grows by: that part is no explanation and is taken out,
      ``sqrt(max(s_t^2 - (ds L)^2, 0)) / L`` (a 3 % mis-sized print raised ``s_t`` from 0 to 1.1 mm).
    - focal: a focal length error scales every board translation the camera sees by the same
      fraction: FOCAL_REL_GIVEN for intrinsics given in the rig file; 0 when they are refined (the
      scale's sigma then already carries the focal length's uncertainty).
    - measurement: ``sd``, the scale's own 1-sigma from the pixel (and random robot) noise.
    """
    robot = 0.0
    if prob.eiv and len(dataset.samples) >= 2:
        t = np.array([A[:3, 3] for _, A in dataset.samples.values()])
        span = float(np.sqrt(np.mean(np.sum((t - t.mean(axis=0)) ** 2, axis=1))))
        s_t = float(np.sqrt(np.mean(np.square(prob.noise.robot_translation_m))))
        robot = float(np.sqrt(max(s_t ** 2 - (ds * span) ** 2, 0.0))) / span if span > 0 else 0.0
    focal = 0.0 if prob.opts.refine_intrinsics else FOCAL_REL_GIVEN
    return {"robot": robot, "focal": focal, "measurement": float(sd),
            "total": float(np.sqrt(robot ** 2 + focal ** 2 + sd ** 2))}


def check_board_scale(prob: Problem, dataset, warnings: list) -> dict | None:
    """The board's size by the arm's motion (:func:`board_scale`) as ``{factor, sigma,
    square_length_m, explainable}`` (None: not determined). A discrepancy beyond SCALE_EXPLAINED_Z
    times what the robot's and the intrinsics' errors explain (:func:`explainable_scale`; and 5
    sigma) is an error: the board's size is wrong (exit 2, the message names the ways on); one
    beyond SCALE_WARNING and 5 sigma but within that is a warning appended to ``warnings``."""
    scale = board_scale(prob)
    if scale is None:
        return None
    ds, sd = scale
    sq = float(dataset.board.square_length_m)
    explained = explainable_scale(prob, dataset, sd, ds)
    out = {"factor": 1 + ds, "sigma": sd, "square_length_m": (1 + ds) * sq, "explainable": explained}
    if abs(ds) > max(SCALE_EXPLAINED_Z * explained["total"], 5 * sd):
        raise CalibrationInputError(scale_message(dataset, 1 + ds, "the image-level solve", explained))
    if abs(ds) > max(SCALE_WARNING, 5 * sd):
        warnings.append(f"the arm's motion puts the board's squares at {(1 + ds) * sq * 1e3:.3f} mm (+-"
                        f"{sd * sq * 1e3:.3f}), not the rig file's {sq * 1e3:.3f} mm (board.square_length_m): a "
                        f"{abs(ds) * 100:.2g} % scale discrepancy, within what the arm's kinematics and the "
                        f"intrinsics can explain ({SCALE_EXPLAINED_Z:g}x {100 * explained['total']:.2g} %), so the "
                        "answer is written with the rig file's size. It biases the translations by about that "
                        "fraction of the camera-board distance. Measure a printed square: if it is off, fix "
                        "board.square_length_m; if it is right, the focal length (--refine-intrinsics) or the "
                        "arm's kinematics are, and --estimate-board-scale lets the arm's motion set the scale.")
    return out


def single_pose_warnings(prob: Problem, views, active) -> list[str]:
    """Static board: a warning per fixed camera that saw the board in one group only."""
    out = []
    for n in prob.cam_names:
        poses = {views[i].group for i in np.nonzero(active)[0] if views[i].camera == n}
        if prob.mounts[n] == "fixed" and len(poses) == 1:
            out.append(f"camera '{n}' saw the board in one group only: its pose rests on a single board "
                       "pose (its 1-sigma says how well); move the board to 3 or more poses for a better "
                       "fixed-camera result.")
    return out

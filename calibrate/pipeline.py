"""``calibrate_path``: an .mcap recording or a capture folder -> ``DIR/calibration.yaml`` (+ report).

``method="auto"`` runs the image-level bundle adjustment (calibrate.bundle) over every corner
of every view. ``ml``, ``closed-form``, ``paper`` and ``two-step`` run the pose-level solvers
(calibrate.solvers) on PnP board poses of the first wrist and fixed camera instead (the names:
calibrate.methods).

The options are a :class:`calibrate.solve_options.SolveOptions` (the command line parses them).
Every solve attaches a :class:`calibrate.solve_record.SolveRecord` to its result for the report.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from hybrid_handeye.calibrate.errors import CalibrationInputError, DegenerateDataError
from hybrid_handeye.calibrate.methods import AUTO, METHODS, resolve
from hybrid_handeye.calibrate.solvers.two_step import DEFAULT_HANDEYE_METHOD


def calibrate_path(input_path, out_dir, method: str = AUTO, initial_guess=None, options=None, progress=None,
                   guess_source: str | None = None):
    """Solve ``input_path`` (an .mcap recording, a capture folder, a ROS 2 bag or a pose table
    ``.csv``: the one entry point for every input kind), write ``out_dir/calibration.yaml`` and,
    when ``options.report``, the report, all written aside and swapped in together
    (:mod:`calibrate.output`). Returns the CalibrationResult.

    ``initial_guess``: optional ``(X0, Y0)`` 4x4 for the first wrist and first fixed camera
    (``guess_source``: the file it came from, for messages).
    ``options``: a SolveOptions (None: the defaults). ``progress``: a calibrate.progress.Progress
    (board detection per view, the solver's iterations) or None (silent).
    """
    from hybrid_handeye.calibrate.dataset import load_dataset
    from hybrid_handeye.calibrate.output import staged_output
    from hybrid_handeye.calibrate.report import prepare
    from hybrid_handeye.calibrate.result import write_calibration_yaml
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    if method not in METHODS:
        raise CalibrationInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}.")
    opts = options or SolveOptions()
    if Path(input_path).suffix.lower() == ".csv" and not Path(input_path).is_dir():  # a pose table: pose level
        from hybrid_handeye.calibrate.pose_table_run import calibrate_pose_table

        return calibrate_pose_table(Path(input_path), Path(out_dir), method, opts, initial_guess, guess_source)
    method = resolve(method, images=True)
    dataset = load_dataset(input_path, opts.load, progress)
    if progress is not None:
        progress.line(f"board found in {len(dataset.views)} views of {len(dataset.samples)} samples")
    opts.frames.check(dataset.cameras)  # before the solve: a typo costs no work
    full, split = dataset, None
    if opts.validate:
        dataset, split = _hold_out(dataset, opts, progress)
    cache = None
    if opts.solve_cache:
        from hybrid_handeye.calibrate.solve_cache import SolveCache

        cache = SolveCache(input_path, method, initial_guess, opts)
    result = None if cache is None else cache.load()
    if result is not None and progress is not None:
        progress.line("the same input, options and software as an earlier solve: its result is reused "
                      "(--no-cache solves again)")
    if result is None:
        result = _solve(dataset, full, split, method, initial_guess, opts, progress)
        if cache is not None:
            cache.store(result)
    result.extra = {"input": str(input_path), **result.extra}
    if cache is not None and progress is not None:
        for note in cache.notes:
            progress.line(note)
    result.warnings = list(dataset.warnings) + list(result.warnings)
    data = prepare(result, dataset)  # the derived warnings and the verdict, before anything is written
    with staged_output(out_dir) as stage:  # swapped in whole: never mixed with an older result
        write_calibration_yaml(result, stage)
        if opts.report:
            from hybrid_handeye.calibrate.report import write_report

            if progress is not None:
                progress.line("writing the report")
            write_report(result, dataset, stage, frames=opts.frames, data=data)
    return result


def _solve(dataset, full, split, method, initial_guess, opts, progress):
    """The result of ``method`` on ``dataset``, with the held-out prediction of ``split`` (of ``full``)."""
    if method == AUTO:
        result = solve_image_level(dataset, initial_guess, replace(opts.bundle, min_corners=opts.load.min_corners),
                                   progress, choose_arm_model=opts.arm_model == "choose")
    else:
        result = solve_pose_level(dataset, method, initial_guess, opts.handeye_method)
    if split is not None:
        from hybrid_handeye.calibrate.validation import predict_held_out

        mount = opts.bundle.board_mount if method == AUTO else "static"
        result.extra["validation"] = predict_held_out(full, split, result, mount).to_dict()
    return result


def _hold_out(dataset, opts, progress):
    """``(training dataset, split)``: ``opts.validate`` samples held out of the solve (calibrate.validation)."""
    from hybrid_handeye.calibrate.validation import choose_held_out, subset

    split = choose_held_out(dataset, opts.validate, opts.validate_seed)
    if progress is not None:
        progress.line(f"validation: {len(split.held_out)} samples held out of the solve: "
                      f"{', '.join(map(str, sorted(split.held_out)))}")
    return subset(dataset, split.training), split


def _first(dataset, mount: str) -> str | None:
    counts = {}
    for v in dataset.views:
        if dataset.cameras[v.camera].mount == mount:
            counts[v.camera] = counts.get(v.camera, 0) + 1
    return max(counts, key=counts.get) if counts else None


IMAGE_SOLVER = "image-level bundle adjustment"


def solve_image_level(dataset, initial_guess=None, options=None, progress=None, choose_arm_model: bool = False):
    """The bundle adjustment of every camera (``options``: a calibrate.bundle.BundleOptions, None:
    its defaults); ``initial_guess`` ``(X0, Y0)`` seeds the first wrist and fixed camera; with
    ``choose_arm_model`` the arm's error model is chosen by each candidate's cross-validated
    prediction (calibrate/bundle/model_choice.py ``choose_by_jackknife``; the choice and its reason
    in ``extra["arm_model_choice"]``)."""
    from hybrid_handeye.calibrate.bundle import BundleOptions
    from hybrid_handeye.calibrate.bundle.model_choice import ModelChoice, choose_by_jackknife

    opts = options or BundleOptions()
    initial = _initial(dataset, opts, initial_guess)
    choice = None
    if choose_arm_model and not opts.empirical_sigma:
        choice = ModelChoice("errors-in-variables", (), 0, "not chosen: --no-empirical-sigma (each model is judged by "
                             "its jackknife's prediction of the samples it left out)")
        opts = replace(opts, robot_error=True, pose_field=False)
    if choose_arm_model and choice is None:
        def solve(o):
            if progress is not None:
                progress.line(f"arm model {'errors-in-variables' if o.robot_error else 'exact'}:")
            return _solve_once(dataset, o, initial, progress)

        choice, out = choose_by_jackknife(opts, solve)
        if choice is None:
            choice = ModelChoice("errors-in-variables", (), 0, "not chosen: too few samples for a jackknife")
        elif progress is not None:
            progress.line(f"arm model: {choice.chosen}")
    else:
        out, _ = _solve_once(dataset, opts, initial, progress)
    if choice is not None:
        out.extra["arm_model_choice"] = choice.to_dict()
    return out


def _initial(dataset, opts, initial_guess) -> dict:
    """The seeds ``(X0, Y0)`` of the first wrist and fixed camera, per camera name."""
    initial = {}
    if initial_guess is not None:
        X0, Y0 = initial_guess
        w, f = _first(dataset, "wrist"), _first(dataset, "fixed")
        if w and opts.board_mount == "static":
            initial[w] = np.asarray(X0, dtype=float)
        if f:
            initial[f] = np.asarray(Y0, dtype=float)
    return initial


def _solve_once(dataset, opts, initial: dict, progress):
    """``(CalibrationResult deployed with the reported poses, its cross-validated prediction or
    None)`` of one bundle adjustment; the prediction is also the result's ``cross_validation``."""
    from hybrid_handeye.calibrate.bundle import bundle_adjust
    from hybrid_handeye.calibrate.result import deploy_with_reported_poses
    from hybrid_handeye.calibrate.validation import cross_validated

    res = bundle_adjust(dataset, opts, initial=initial, progress=progress)
    out = res.to_calibration_result(dataset, method=AUTO)
    out.extra = {"solver": IMAGE_SOLVER, **out.extra}
    out.record = bundle_record(res, dataset)
    deploy_with_reported_poses(out)  # matrix: the transforms that go with the controller's reported poses
    cv = cross_validated(dataset, res.jackknife_folds, out, res.cameras, opts.board_mount)
    if cv is not None:
        out.extra["cross_validation"] = cv.to_dict()
    return out, cv


def bundle_record(res, dataset):
    """The report's typed view (calibrate.solve_record) of a calibrate.bundle.BundleResult."""
    from hybrid_handeye.calibrate.solve_record import Convergence, SolveRecord, ViewStat

    proj = res.view_reprojected
    views = tuple(ViewStat(camera=v.camera, sample=int(v.sample), group=int(v.group), corners=int(v.count),
                           rms_px=float(rms) if np.isfinite(rms) else None, outlier=bool(flag),
                           corner_index=proj[i][0] if i in proj else None,
                           reprojected_px=proj[i][1] if i in proj else None)
                  for i, (v, rms, flag) in enumerate(zip(dataset.views, res.view_rms, res.view_flagged)))
    c, nz = res.convergence, res.noise
    conv = Convergence(costs=c.cost_history, iterations=c.iterations, rounds=c.rounds, converged=c.converged,
                       initial_rms_px=c.initial_rms_px, final_rms_px=c.final_rms_px, seconds=c.seconds,
                       round_iterations=c.round_iterations)
    noise = {"corner_px": float(res.sigma_px)}
    if nz is not None and nz.robot_translation_mm is not None:
        noise.update(robot_translation_mm=nz.robot_translation_mm, robot_rotation_deg=nz.robot_rotation_deg)
    return SolveRecord(solver=IMAGE_SOLVER, board_poses={int(g): np.asarray(T, dtype=float)
                                                         for g, T in res.board_poses.items()},
                       T_tcp_board=None if res.T_tcp_board is None else np.asarray(res.T_tcp_board, dtype=float),
                       views=views, noise=noise, convergence=conv)


def pnp_pose_data(dataset, wrist: str | None = None, fixed: str | None = None):
    """``(PoseData, wrist, fixed)``: per sample where both cameras have a PnP board pose,
    A = T_base_tcp, B = T_wrist_board, C = T_fixed_board (the pose-level pipeline's input)."""
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.calibrate.posedata import PoseData
    from hybrid_handeye.recordings.model import Detection

    wrist = wrist or _first(dataset, "wrist")
    fixed = fixed or _first(dataset, "fixed")
    if wrist is None or fixed is None:
        raise DegenerateDataError(
            "the pose-level methods (ml, closed-form, paper, two-step) need a wrist and a fixed camera that both "
            "saw the board; use --method auto for wrist-only or fixed-only rigs.")
    poses: dict[str, dict[int, np.ndarray]] = {wrist: {}, fixed: {}}
    for v in dataset.views:
        if v.camera not in poses:
            continue
        intr = dataset.cameras[v.camera].intrinsics
        r = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), dataset.board, intr.K,
                          intr.dist)
        if r is not None:
            poses[v.camera][v.sample] = r[0]
    common = sorted(set(poses[wrist]) & set(poses[fixed]))
    if len(common) < 3:
        raise DegenerateDataError(f"only {len(common)} samples have a board pose in both '{wrist}' and '{fixed}'; "
                                  "the pose-level methods need at least 3 (several per group).")
    A = np.array([dataset.samples[s][1] for s in common])
    B = np.array([poses[wrist][s] for s in common])
    C = np.array([poses[fixed][s] for s in common])
    groups = np.array([dataset.samples[s][0] for s in common])
    return PoseData(A=A, B=B, C=C, groups=groups), wrist, fixed


def solve_pose_level(dataset, method: str, initial_guess=None, handeye_method: str = DEFAULT_HANDEYE_METHOD):
    """A pose-level solver on PnP board poses (``handeye_method``: two-step's OpenCV method)."""
    from hybrid_handeye.calibrate.solvers import solve, to_result

    data, wrist, fixed = pnp_pose_data(dataset)
    sol = solve(data, method=method, initial_guess=initial_guess, handeye_method=handeye_method)
    solver = f"pose level ({method}) on PnP board poses"
    result = to_result(sol, wrist_name=wrist, fixed_name=fixed, solver=solver)
    result.extra = {"solver": solver, **result.extra}
    return result

"""A pose table (``.csv``) through ``handeye calibrate``: read, the pose-level solve with its
checks, the derived warnings and verdict, then ``calibration.yaml`` and the report staged into
the output folder (calibrate.output) as a recording's are. Reached through
:func:`calibrate.pipeline.calibrate_path`, the one entry point for every input kind."""

from __future__ import annotations

from pathlib import Path

from hybrid_handeye.calibrate.methods import ML


def calibrate_pose_table(path: Path, out_dir: Path, method: str, options, guess, guess_path: str | None):
    """Solve the table at ``path`` and write the result (and, with ``options.report``, the report)
    into ``out_dir``; returns the result."""
    from hybrid_handeye.calibrate.output import staged_output
    from hybrid_handeye.calibrate.report import prepare_poses
    from hybrid_handeye.calibrate.result import write_calibration_yaml

    result, data = solve_pose_table(path, method, options, guess, guess_path)
    prepare_poses(result, data, source=str(path))  # the derived warnings and the verdict, before writing
    with staged_output(out_dir) as stage:  # swapped in whole: never mixed with an older result
        write_calibration_yaml(result, stage)
        if options.report:
            _write_report(result, data, stage, path, options.frames)
    return result


def solve_pose_table(path: Path, method: str, options, guess, guess_path: str | None):
    """``(result, pose data)``: the pose-level solve of the table at ``path`` with its checks
    (consistency, suspicious samples, the paper method's convergence from a guess)."""
    from hybrid_handeye.calibrate.errors import CalibrationInputError, InconsistentPosesError, PoseTableError
    from hybrid_handeye.calibrate.posetable import read_pose_table
    from hybrid_handeye.calibrate.solvers import solve, to_result
    from hybrid_handeye.calibrate.solvers.consistency import check_consistency, suspicious_samples

    options.frames.check(("wrist", "fixed"))
    data = read_pose_table(path)
    try:
        sol = solve(data, method=method, initial_guess=guess, handeye_method=options.handeye_method)
    except CalibrationInputError as exc:
        raise PoseTableError(exc, path) from exc
    if sol.method == "paper" and not sol.converged and guess is not None:
        res = sol.residuals
        raise CalibrationInputError(
            f"{path}: the paper method did not converge from the initial guess in {guess_path} "
            f"({len(sol.iterations)} iterations; AXB vs YC residual {res['loop_rotation_deg_rms']:.3g} deg RMS), "
            "so its answer would be wrong. Check that the file's X is T_tcp_wrist and Y is T_base_fixed "
            "(rotation and metres), drop --initial-guess (the closed form then gives the start), or use "
            "--method auto.")
    try:
        check_consistency(data, sol.X, sol.Y, source=str(path))
    except InconsistentPosesError as exc:
        if sol.method == ML or exc.mixups:  # ml down-weights already; a mix-up has its own fix
            raise
        raise PoseTableError(exc, hint="(--method auto also down-weights a few bad samples.)") from exc
    if sol.outliers:
        sol.warnings.append(f"the down-weighted samples are on {data.describe(sol.outliers[:20])} of {path}.")
    elif sol.method != ML:
        odd = suspicious_samples(data, sol.X, sol.Y)
        if odd:
            sol.warnings.append(f"{path}, {data.describe(odd[:20])}: fits far worse than the other samples (a "
                                "wrong pose or group label?) and pulls this method's answer; check it, or use "
                                "--method auto, which down-weights such samples.")
    if guess is not None and sol.method in ("closed-form", "two-step"):
        sol.warnings.append(f"{sol.method} does not use an initial guess; {guess_path} was ignored "
                            "(only --method paper, ml and auto start from it).")
    result = to_result(sol, wrist_name="wrist", fixed_name="fixed")
    result.extra = {"input": str(path), **result.extra,
                    "robot_kinematics": {"mode": "off", "applied": False,
                                         "why": "a pose table has no joint angles: the robot's kinematic error is "
                                                "not modelled (nor in the 1-sigma)"}}
    return result, data


def _write_report(result, data, out_dir: Path, path: Path, frames) -> Path | None:
    """report.html (and the exports) next to calibration.yaml; calibration.yaml stands on its own,
    so a report that cannot be written is a warning."""
    from hybrid_handeye.calibrate.report import write_pose_report

    try:
        return write_pose_report(result, data, out_dir, source=str(path), frames=frames)
    except OSError as exc:
        from hybrid_handeye.calibrate.output import drop_report

        drop_report(out_dir)  # no half report beside the result
        result.warnings.append(f"the report could not be written to {out_dir} ({exc.strerror or exc}); "
                               "calibration.yaml is complete.")
        return None

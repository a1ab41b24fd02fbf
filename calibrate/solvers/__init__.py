"""Pose-level AXB = YC solvers behind one function.

    from hybrid_handeye.calibrate.solvers import solve
    sol = solve(data)                      # PoseData -> PoseSolution (method "ml")

Methods (:data:`METHODS`, named in calibrate.methods; ``auto`` is ``ml`` here, as on a pose table):

- ``closed-form``: the robot-world hand-eye form A X = Y (C B^-1), linear in the rotations
  (Kronecker null space + projection) then linear translation; no initial guess; exact on
  noise-free data.
- ``paper``: the seed paper's iterative linearisation (Eq. 12-20) from ``initial_guess`` (else
  the closed form), then its translation least squares (Eq. 21-28); iteration log.
- ``two-step``: AX = XB inside each group (OpenCV calibrateHandEye), then Y averaged.
- ``ml`` (default): closed form, then the maximum-likelihood refinement of calibrate.solvers.ml
  (board pose per group, robust loss, estimated or given noise, covariance).

Imports scipy/OpenCV lazily; cheap to import.
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.methods import ML, POSE_METHODS, resolve
from hybrid_handeye.calibrate.posedata import PoseData, validate_pose_data
from hybrid_handeye.calibrate.solvers.noise import NoiseModel
from hybrid_handeye.calibrate.solvers.solution import PoseSolution, pose_residuals, to_result
from hybrid_handeye.calibrate.solvers.two_step import DEFAULT_HANDEYE_METHOD

METHODS = POSE_METHODS
WEAK_SIGMA_DEG = 0.5  # ml warns when a camera's 1-sigma rotation exceeds this...
WEAK_SIGMA_MM = 5.0  # ...or its 1-sigma translation exceeds this

__all__ = ["METHODS", "NoiseModel", "PoseSolution", "solve", "to_result"]


def solve(data: PoseData, method: str = ML, initial_guess=None, noise: NoiseModel | None = None,
          max_iterations: int | None = None, tol: float | None = None, handeye_method: str = DEFAULT_HANDEYE_METHOD,
          check: bool = True) -> PoseSolution:
    """Solve A X B = Y C for X = T_tcp_wrist and Y = T_base_fixed.

    ``method``: one of :data:`METHODS` (``auto`` is taken as ``ml``). ``initial_guess``:
    ``(X0, Y0)`` 4x4 (used by ``paper``; ``ml`` starts from whichever of it and the closed form
    fits better). ``noise``: the sensors' noise (``ml`` only; None = estimate from the
    residuals). ``max_iterations``/``tol``: the iteration limit and stopping step (``paper``:
    |dr| in rad, default 1e-10; ``ml``: Gauss-Newton step, default 1e-10).
    ``handeye_method``: OpenCV's AX = XB method for ``two-step``. ``check``: run the input
    validation and degeneracy checks (raise CalibrationInputError / DegenerateDataError).
    """
    from hybrid_handeye.calibrate.solvers.degeneracy import check_pose_data

    method = resolve(method, images=False)
    if method not in METHODS:
        raise CalibrationInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}.")
    warnings: list[str] = []
    if check:
        validate_pose_data(data)
        warnings += check_pose_data(data, method)
    guess = None
    if initial_guess is not None:
        guess = tuple(np.asarray(T, dtype=float) for T in initial_guess)
        if len(guess) != 2 or any(T.shape != (4, 4) or not np.all(np.isfinite(T)) for T in guess):
            raise CalibrationInputError("initial guess must be two finite 4x4 matrices (X, Y).")
    n = len(data)

    if method == "closed-form":
        from hybrid_handeye.calibrate.solvers.closed_form import solve_closed_form

        X, Y = solve_closed_form(data)
        sol = PoseSolution(X=X, Y=Y, method=method)
    elif method == "paper":
        from hybrid_handeye.calibrate.solvers import paper
        from hybrid_handeye.calibrate.solvers.closed_form import solve_closed_form

        if guess is None:
            guess = solve_closed_form(data)
            warnings.append("paper: no initial guess given; started from the closed-form solution.")
        X, Y, log, ok = paper.solve_paper(data, guess[0], guess[1],
                                          max_iterations=max_iterations or paper.MAX_ITERATIONS,
                                          tol=paper.STOP_DR_RAD if tol is None else tol)
        sol = PoseSolution(X=X, Y=Y, method=method, iterations=log, converged=ok)
        if not ok:
            warnings.append(f"paper: not converged after {len(log)} iterations (last |dr| = "
                            f"{log[-1]['dr_norm_rad']:.3g} rad); the initial guess may be too far off.")
    elif method == "two-step":
        from hybrid_handeye.calibrate.solvers.two_step import solve_two_step

        X, Y, w = solve_two_step(data, handeye_method)
        warnings += w
        sol = PoseSolution(X=X, Y=Y, method=method)
    else:
        sol = _solve_ml(data, guess, noise, max_iterations, tol, warnings)
    sol.samples_used = n
    sol.warnings = warnings + sol.warnings
    if not sol.residuals:
        sol.residuals = pose_residuals(data, sol.X, sol.Y)
    return sol


def _solve_ml(data, guess, noise, max_iterations, tol, warnings) -> PoseSolution:
    from hybrid_handeye.calibrate.solvers import ml
    from hybrid_handeye.calibrate.solvers.closed_form import solve_closed_form

    X0, Y0 = solve_closed_form(data)
    if guess is not None:
        r_cf = pose_residuals(data, X0, Y0)
        r_g = pose_residuals(data, guess[0], guess[1])
        if r_g["loop_translation_mm_rms"] < r_cf["loop_translation_mm_rms"]:
            X0, Y0 = guess
    res = ml.solve_ml(data, X0, Y0, noise=noise, max_iterations=max_iterations or ml.MAX_ITERATIONS,
                      tol=ml.STOP_STEP if tol is None else tol)
    sol = PoseSolution(X=res.X, Y=res.Y, method=ML, iterations=res.iterations, converged=res.converged,
                       covariance=res.covariance, T_base_board=res.W, group_labels=res.labels, noise=res.noise,
                       noise_covariances=res.noise_covariances, outliers=res.outliers)
    if res.rank_deficient:
        sol.warnings.append("ml: the information matrix is (nearly) singular; some directions of X or Y are "
                            "not determined by this data and the uncertainty is unreliable.")
    for name, label in (("X", "the wrist camera (X)"), ("Y", "the fixed camera (Y)")):
        rot_deg, t_mm = sol.sigma(name)
        if rot_deg > WEAK_SIGMA_DEG or t_mm > WEAK_SIGMA_MM:
            sol.warnings.append(f"ml: {label} is weakly determined (1-sigma {t_mm:.2f} mm, {rot_deg:.3f} deg); "
                                "add arm moves with larger rotations about different axes, and more board poses.")
    if not res.converged:
        sol.warnings.append("ml: the refinement did not converge to the stopping threshold.")
    if res.outliers:
        sol.warnings.append(f"ml: {len(res.outliers)} sample(s) disagree with the others by more than "
                            f"{ml.OUTLIER_SIGMA:g} sigma and were down-weighted: {res.outliers[:20]}.")
    sol.residuals = pose_residuals(data, sol.X, sol.Y)
    s = res.noise
    sol.residuals.update({"noise_" + k: v for k, v in s.to_dict().items()})
    return sol

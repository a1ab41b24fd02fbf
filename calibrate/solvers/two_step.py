"""The classical two-step baseline the seed paper compares with.

Step 1, X: inside each board-pose group the board is static, so the wrist camera's relative motions
give AX = XB; OpenCV's ``calibrateHandEye`` solves it per group (method :data:`HANDEYE_METHODS`,
Park-Martin by default); the groups' X are averaged (rotation: Karcher mean, translation: mean;
weighted by group size). Groups with fewer than 3 samples, or whose arm rotations are too small or share one axis,
cannot constrain AX = XB and are skipped.

Tsai-Lenz (``tsai``) parametrises rotations by 2 sin(angle/2) * axis and degrades when X turns
by nearly 180 degrees, as Table I's X does (a warning says so).

Step 2, Y: every sample gives Y_i = A_i X B_i C_i^-1; Y is their rotation average and mean
translation.
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.errors import DegenerateDataError
from hybrid_handeye.calibrate.posedata import PoseData
from hybrid_handeye.calibrate.solvers.degeneracy import MIN_ROTATION_DEG, MIN_SECOND_AXIS_DEG, rotation_spread

HANDEYE_METHODS = ("park", "tsai", "horaud", "andreff", "daniilidis")
DEFAULT_HANDEYE_METHOD = "park"


def _cv_method(name: str) -> int:
    import cv2

    table = {"park": cv2.CALIB_HAND_EYE_PARK, "tsai": cv2.CALIB_HAND_EYE_TSAI,
             "horaud": cv2.CALIB_HAND_EYE_HORAUD, "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
             "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
    if name not in table:
        raise ValueError(f"hand-eye method {name!r} is not one of {HANDEYE_METHODS}")
    return table[name]


def solve_two_step(data: PoseData, handeye_method: str = "park") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``(X, Y, warnings)``."""
    flag = _cv_method(handeye_method)
    labels, index = data.group_index()
    Xs, weights, skipped, failed = [], [], [], []
    for k, g in enumerate(labels):
        sel = np.flatnonzero(index == k)
        if sel.size < 3:
            skipped.append(int(g))
            continue
        largest, second = rotation_spread(data.A[sel, :3, :3])
        if largest < MIN_ROTATION_DEG or second < MIN_SECOND_AXIS_DEG:
            skipped.append(int(g))
            continue
        X_g = _group_handeye(data.A[sel], data.B[sel], flag)
        if X_g is None:
            failed.append(int(g))
            continue
        Xs.append(X_g)
        weights.append(sel.size)
    if failed and not Xs and handeye_method != DEFAULT_HANDEYE_METHOD:
        X, Y, warnings = solve_two_step(data, DEFAULT_HANDEYE_METHOD)
        return X, Y, [f"two-step: OpenCV's {handeye_method} hand-eye method failed on every group (a singular "
                      f"system: OpenCV found no rotation for groups {failed}); X is the "
                      f"{DEFAULT_HANDEYE_METHOD} method's instead. Leave out --handeye-method, or use --method "
                      "auto.", *warnings]
    if not Xs:
        raise DegenerateDataError(
            "the two-step method needs at least one board-pose group with 3 or more arm moves rotating about "
            "two different axes (AX = XB inside a group, where the board is static); no group has that. "
            "Record about 10 arm moves per board pose, or use --method auto, which uses every sample.")
    Xs = np.array(Xs)
    w = np.asarray(weights, dtype=float)
    X = tf.make_T(tf.average_rotations(Xs[:, :3, :3], w), np.average(Xs[:, :3, 3], axis=0, weights=w))
    Ys = data.A @ X @ data.B @ tf.inv_T(data.C)
    Y = tf.make_T(tf.average_rotations(Ys[:, :3, :3]), Ys[:, :3, 3].mean(axis=0))
    warnings = []
    if handeye_method == "tsai" and np.degrees(tf.rotation_angle(X[:3, :3])) > 150.0:
        warnings.append("two-step: Tsai-Lenz parametrises X's rotation by 2 sin(angle/2) * axis, which loses "
                        "accuracy as the angle nears 180 degrees (this X turns "
                        f"{np.degrees(tf.rotation_angle(X[:3, :3])):.0f} degrees); prefer --handeye-method park.")
    if skipped:
        warnings.append(f"two-step: groups {skipped} have fewer than 3 samples or no rotation about two axes; "
                        "they were not used for X.")
    if failed:
        warnings.append(f"two-step: OpenCV's {handeye_method} hand-eye method failed on groups {failed} (a singular "
                        "system); they were not used for X.")
    if handeye_method != DEFAULT_HANDEYE_METHOD:
        warnings += _worse_than_default(data, X, handeye_method)
    return X, Y, warnings


def _group_handeye(A: np.ndarray, B: np.ndarray, flag: int) -> np.ndarray | None:
    """One group's X from OpenCV's AX = XB solver, or None where its system is singular (Andreff
    on motions OpenCV 5 cannot orthonormalise: ``determinant(R) is null``) or its answer is not
    finite."""
    import cv2

    try:
        R, t = cv2.calibrateHandEye(list(A[:, :3, :3]), list(A[:, :3, 3:4]), list(B[:, :3, :3]),
                                    list(B[:, :3, 3:4]), method=flag)
    except cv2.error:
        return None
    R, t = np.asarray(R, dtype=float), np.asarray(t, dtype=float).reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or abs(np.linalg.det(R) - 1.0) > 1e-3:
        return None
    return tf.make_T(R, t)


WORSE_CHI2 = 25.0  # excess of the motion residual's sum of squares, in units of its noise (chi-square, 6 dof: p ~ 3e-4)
WORSE_MM = 1.0  # ... and this far from the default method's X, is worth a warning


def motion_residuals_mm(data: PoseData, X: np.ndarray) -> np.ndarray:
    """Translation (mm) of A_ij X - X B_ij for consecutive sample pairs inside each group."""
    labels, index = data.group_index()
    errs = []
    for k in range(len(labels)):
        sel = np.flatnonzero(index == k)
        for i, j in zip(sel[:-1], sel[1:], strict=True):
            A = tf.inv_T(data.A[i]) @ data.A[j]
            B = data.B[i] @ tf.inv_T(data.B[j])
            errs.append(np.linalg.norm((A @ X - X @ B)[:3, 3]) * 1e3)
    return np.asarray(errs, dtype=float)


def _worse_than_default(data: PoseData, X: np.ndarray, method: str) -> list[str]:
    """A warning when ``method``'s X fits the relative motions clearly worse than the default's:
    its sum of squares exceeds the default's by more than :data:`WORSE_CHI2` times the default's
    per-pair noise, and the two X are more than :data:`WORSE_MM` apart."""
    try:
        X_ref, _, _ = solve_two_step(data, DEFAULT_HANDEYE_METHOD)
    except DegenerateDataError:
        return []
    mine, ref = motion_residuals_mm(data, X), motion_residuals_mm(data, X_ref)
    if not ref.size:
        return []
    noise = max(float(np.mean(ref ** 2)), 1e-12)
    excess = (float(np.sum(mine ** 2)) - float(np.sum(ref ** 2))) / noise
    off = float(np.linalg.norm(X[:3, 3] - X_ref[:3, 3]) * 1e3)
    if excess > WORSE_CHI2 and off > WORSE_MM:
        rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
        return [f"two-step: the {method} hand-eye method's X fits the arm's and the camera's relative motions "
                f"clearly worse than {DEFAULT_HANDEYE_METHOD}'s ({rms(mine):.2f} mm RMS against {rms(ref):.2f} mm over "
                f"{ref.size} motions) and lies {off:.1f} mm from it, so it is the less accurate answer here; prefer "
                f"--handeye-method {DEFAULT_HANDEYE_METHOD} (the default) or --method auto."]
    return []

"""Does the data fit A X B = Y C at all?

Sensor noise leaves loop residuals of a fraction of a degree and a few millimetres; a pose table
whose frames are mixed up (T_board_wrist instead of T_wrist_board, the b* and c* columns swapped,
T_tcp_base instead of T_base_tcp) leaves tens of degrees and centimetres whatever X and Y are.
Solvers then still return *an* answer, and the auto solver even calls it "weakly determined";
:func:`check_consistency` refuses it instead and, by trying the usual mix-ups, says which one fits.
The median over samples is used so that a few outliers (which the auto solver down-weights) do
not trip it.
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.errors import InconsistentPosesError
from hybrid_handeye.calibrate.posedata import PoseData
from hybrid_handeye.calibrate.solvers.solution import loop_errors

MAX_MEDIAN_ROTATION_DEG = 2.0  # far above any camera's board-pose noise (~0.01-0.3 deg)
MAX_MEDIAN_TRANSLATION_MM = 20.0  # ... (~0.1-5 mm)


def fits(data: PoseData, X: np.ndarray, Y: np.ndarray) -> tuple[bool, float, float]:
    """``(consistent, median rotation deg, median translation mm)`` of the loop residuals."""
    rot, tr = loop_errors(data, X, Y)
    r, t = float(np.median(rot)), float(np.median(tr))
    return (r <= MAX_MEDIAN_ROTATION_DEG and t <= MAX_MEDIAN_TRANSLATION_MM), r, t


def _variants(data: PoseData):
    A, B, C, g = data.A, data.B, data.C, data.groups
    Ai, Bi, Ci = tf.inv_T(A), tf.inv_T(B), tf.inv_T(C)
    yield "the b* columns are T_board_wrist (the inverse of T_wrist_board)", PoseData(A, Bi, C, g)
    yield "the c* columns are T_board_fixed (the inverse of T_fixed_board)", PoseData(A, B, Ci, g)
    yield ("the b* and c* columns are camera-from-board inverses (T_board_wrist, T_board_fixed)",
           PoseData(A, Bi, Ci, g))
    yield "the b* and c* columns are swapped (b* must be the wrist camera's, c* the fixed camera's)", \
        PoseData(A, C, B, g)
    yield "the b* and c* columns are swapped and inverted", PoseData(A, Ci, Bi, g)
    yield "the a* columns are T_tcp_base (the inverse of the robot's T_base_tcp)", PoseData(Ai, B, C, g)


def diagnose(data: PoseData) -> list[str]:
    """The usual frame mix-ups under which ``data`` fits AXB = YC (some are equivalent: with
    T_tcp_base for A, swapping b* and c* fits too, with X and Y exchanged)."""
    from hybrid_handeye.calibrate.solvers.closed_form import solve_closed_form

    found = []
    for what, d in _variants(data):
        X, Y = solve_closed_form(d)
        if fits(d, X, Y)[0]:
            found.append(what)
    return found


def check_consistency(data: PoseData, X: np.ndarray, Y: np.ndarray, source: str = "pose data") -> None:
    """Raise InconsistentPosesError when the solution (X, Y) leaves loop residuals no sensor noise
    explains, naming the frame mix-up that fits when one does."""
    ok, r, t = fits(data, X, Y)
    if ok:
        return
    found = diagnose(data)
    head = (f"{source}: the samples do not fit A X B = Y C (median loop residual {r:.3g} deg, {t:.3g} mm; "
            "sensor noise gives well under 1 deg and a few mm), so no X and Y explain them.")
    if found:
        what = found[0] if len(found) == 1 else "one of these holds: " + "; or ".join(found)
        raise InconsistentPosesError(f"{head} They do fit if {what}. Fix those columns and run again.", tuple(found))
    raise InconsistentPosesError(
        f"{head} Check the frames: a* = T_base_tcp (the robot's pose), b* = T_wrist_board (the board in the "
        "wrist camera), c* = T_fixed_board (the board in the fixed camera), in metres and radians; that each "
        "row's three poses were taken at the same moment; and that the board did not move within a group.")


SUSPICIOUS_FACTOR = 6.0  # a sample this many times the median loop residual...
SUSPICIOUS_MIN_MM, SUSPICIOUS_MIN_DEG = 5.0, 0.5  # ...and above these fits worse than noise explains


def suspicious_samples(data: PoseData, X: np.ndarray, Y: np.ndarray) -> list[int]:
    """Samples whose loop residual is far above the others' (a wrong pose, a mislabelled group):
    the methods without a robust loss let them pull X and Y."""
    rot, tr = loop_errors(data, X, Y)
    bad = ((tr > SUSPICIOUS_FACTOR * np.median(tr)) & (tr > SUSPICIOUS_MIN_MM)) | \
        ((rot > SUSPICIOUS_FACTOR * np.median(rot)) & (rot > SUSPICIOUS_MIN_DEG))
    return [int(i) for i in np.flatnonzero(bad)]

"""Proof on fresh moves: a session ends with ``plan.validation_moves`` moves the solve does not use.

After the last group, with its board still in place, the arm visits that many more poses of the
geometric planner's candidates (checked as every move is), each the candidate farthest from every
pose the group already took (position in metres + 0.3 m per radian of turn, the planner's travel
measure). They are recorded in that group and named by a ``note`` event whose data holds
``validation_samples`` (sample numbers): ``calibrate.dataset.load_recording`` leaves them out of
every solve unless asked (:attr:`calibrate.dataset.LoadOptions.use_validation_samples`), and the
live estimate never sees them. Then the session solves the image-level model on the training
samples alone and predicts each validation view's corners from its reported arm pose
(:func:`calibrate.validation.predict_held_out`): the RMS misfit in px and in mm at the board,
beside what the 1-sigma predicts for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from hybrid_handeye import transforms as tf

if TYPE_CHECKING:
    from hybrid_handeye.acquire.session import Session

NOTE = "validation moves: not used by the solve"


def _distance(T1: np.ndarray, T2: np.ndarray) -> float:
    return float(np.linalg.norm(T1[:3, 3] - T2[:3, 3]) + 0.3 * tf.rotation_angle(T1[:3, :3] @ T2[:3, :3].T))


def farthest(candidates: list[np.ndarray], taken: list[np.ndarray], k: int) -> list[np.ndarray]:
    """``k`` of ``candidates``, each the one farthest from ``taken`` and those chosen before it."""
    left = list(candidates)
    have = list(taken)
    out = []
    while left and len(out) < k:
        d = [min((_distance(T, P) for P in have), default=0.0) for T in left]
        T = left.pop(int(np.argmax(d)))
        out.append(T)
        have.append(T)
    return out


def validation_moves(session: Session, gid: int, T_home: np.ndarray, home) -> list[int]:
    """Visits and records the validation moves in group ``gid``; their sample numbers."""
    k = session.plan_settings.validation_moves
    pool = session._plan(gid, T_home, home, max(session.plan_settings.candidates, 3 * k), 1)
    taken = [T_home] + [s.T_base_tcp for s in session.samples if s.group == gid]
    held = []
    for T in farthest(pool.targets, taken, len(pool.targets)):  # the farthest first, until k are recorded
        if len(held) == k:
            break
        if not session._move(T, gid):  # the motion gate's path check may refuse the way there
            continue
        cap = session.capture(gid, session.writer.next_sample_index, home.sharpness)
        if cap.complete:
            session.writer.write_sample(cap.sample)
            session.validation.append(cap.sample)
            held.append(int(cap.sample.index))
    session._move(T_home, gid)
    if held:
        session.event("note", gid, NOTE, {"validation_samples": held})
    return held


def validation_lines(session: Session) -> list[str]:
    """The validation views predicted by the result of the training samples, as printed lines."""
    from hybrid_handeye.calibrate.bundle import BundleOptions
    from hybrid_handeye.calibrate.dataset import LoadOptions, dataset_from_session
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.calibrate.pipeline import solve_image_level
    from hybrid_handeye.calibrate.validation import Split, predict_held_out, subset

    held = frozenset(int(s.index) for s in session.validation)
    samples = session.samples + session.validation
    try:
        ds = dataset_from_session(session.writer.meta, samples, options=LoadOptions(use_recorded_detections=True))
        training = frozenset(ds.samples) - held
        result = solve_image_level(subset(ds, training), None, BundleOptions(empirical_sigma=False))
        val = predict_held_out(ds, Split(training, held), result)
    except CalibrationInputError as exc:
        return [f"validation: no prediction ({str(exc).split('. ')[0]})"]
    session.summary.validation = val
    out = [f"validation on {len(held)} fresh moves the solve did not use (image-level solve of "
           f"{len(training)} samples):"]
    for c in val.cameras.values():
        pred = "" if c.predicted_rms_px is None else (f"; the 1-sigma predicts {c.predicted_rms_px:.2f} px / "
                                                      f"{c.predicted_rms_mm:.2f} mm (ratio {c.ratio:.2f})")
        out.append(f"  {c.camera}: {c.views} views, corners predicted to {c.rms_px:.2f} px RMS, "
                   f"{c.rms_mm:.2f} mm at the board{pred}")
    return out

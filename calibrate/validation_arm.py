"""The arm's kinematic error at a held-out pose, for what the 1-sigma predicts of a held-out view
(calibrate/validation.py).

A held-out view is predicted from the arm's reported pose. With a real arm the pose is off by
the arm's kinematic error there (calibrate/bundle/kinematic.py: one DH error for the session,
the robot's stated accuracy as its prior), of which the solve absorbed what the training poses
share (a constant tool-frame error into X, a constant base-frame one into the board poses and
Y); the rest is fresh at a pose far from the training ones. The result's covariance holds the
same DH error's share in X and Y, so the prediction counts it once: at the pose, with the
camera covariance's share taken out. Measured at the 3 validation moves of 31 simulated sessions
(benchmarks/bench_planner.py, robot error and factory calibration on; benchmarks/README.md):
without it the wrist camera's error was up to 2.9x what the 1-sigma predicted (1.24x pooled over
the sessions), with it 0.37-1.49x (0.88x pooled); counted twice (the camera covariance's share
left in), down to 0.37x on 4 sessions where once gave 0.50.
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf


def kinematic_share(dataset, result, training) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Per sample, the arm's kinematic error at its joints beyond what the solve absorbed (6x6,
    tool frame ``[t, phi]``): ``R_s P R_s^T`` with ``R_s`` the part of the sample's sensitivity
    ``L_s`` to the DH parameters (:class:`calibrate.bundle.kinematic.ArmModel`) that the
    ``training`` samples' errors do not share through what the solve fits: a constant tool-frame
    error (X's) and a constant rigid base-frame one (least squares over the training samples, a
    radian weighed as 0.3 m); ``P`` the solve's prior (the stated accuracy) at its estimated scale. Two
    dicts: the base-frame constant per group (what a board pose absorbs: a view predicted
    through its group's board) and one for the session (Y's: a fixed camera's view predicted
    through the same sample's wrist view). Empty where the result models no DH error."""
    from hybrid_handeye.calibrate.bundle.kinematic import arm_model

    kin = result.extra.get("robot_kinematics") or {}
    model = arm_model(dataset)[0] if kin.get("prior_sigma") and kin.get("model") != "pose field" else None
    if model is None:
        return {}, {}
    scale = float((kin.get("prior_scale") or {}).get("factor") or 1.0)
    stated = kin["prior_sigma"]  # the solve's prior, per DH parameter (mm, deg)
    sigma = np.array([float(stated.get(model.label(k), 0.0)) * (1e-3 if k < 12 else np.radians(1.0))
                      for k in model.index])
    samples = sorted(dataset.samples)
    L = dict(zip(samples, model.sensitivities(samples)))
    P = (scale * sigma) ** 2
    w = np.r_[np.ones(3), np.full(3, 0.3)]  # a radian weighed as 0.3 m

    def share(key) -> dict[int, np.ndarray]:
        blocks = sorted({key(s) for s in samples})
        def rows(s):  # the absorbable errors' tool-frame effect at s: [X's 6 | the base frame's 6 per block]
            A = dataset.samples[s][1]
            RT = A[:3, :3].T
            M = np.zeros((6, 6 + 6 * len(blocks)))
            M[:, :6] = np.eye(6)
            j = 6 + 6 * blocks.index(key(s))
            M[:3, j:j + 3], M[:3, j + 3:j + 6], M[3:, j + 3:j + 6] = RT, -RT @ tf.hat(A[:3, 3]), RT
            return M
        fit = [s for s in samples if s in training]
        Phi = np.vstack([w[:, None] * rows(s) for s in fit])
        u = np.linalg.lstsq(Phi, np.vstack([w[:, None] * L[s] for s in fit]), rcond=None)[0]
        return {s: ((L[s] - rows(s) @ u) * P) @ (L[s] - rows(s) @ u).T for s in samples}

    return share(lambda s: int(dataset.samples[s][0])), share(lambda s: 0)


def without_kinematic_share(cov: np.ndarray, share: dict | None) -> np.ndarray:
    """A camera's covariance without the arm's kinematic share (``share``: its 1-sigma,
    ``sigma_robot_kinematics``), which the prediction counts at each pose instead
    (:func:`kinematic_share`): each 3 x 3 block (translation, rotation) scaled by the part of its
    variance that is not the share (the result keeps the share's 1-sigma, not its matrix)."""
    if not share:
        return cov
    out = cov.copy()
    for b, key, unit in ((slice(0, 3), "translation_mm", 1e-3), (slice(3, 6), "rotation_deg", np.radians(1.0))):
        total = float(np.trace(cov[b, b]))
        keep = 0.0 if total <= 0 else max(0.0, 1.0 - (float(share.get(key) or 0.0) * unit) ** 2 / total)
        f = np.full(6, 1.0)
        f[b] = np.sqrt(keep)
        out = out * np.outer(f, f)
    return out

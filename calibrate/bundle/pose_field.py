"""A smooth, pose-dependent model of the arm's error that needs no joint angles.

An arm's absolute error (its kinematics off, a scale error of its motion, a camera's focal length
off against the arm) is the same each time the arm comes to a pose and changes smoothly with the
pose; the errors-in-variables terms (calibrate/bundle/robot.py) treat it as independent per
sample, and their corrections then absorb it: the cameras come out fitted to the corrected
poses, and predict views from the poses the arm reports worse than with the arm taken as exact.

Here the arm's reported pose ``A = [R_A, t_A]`` is off by a field linear in its position over the
workspace, in the base frame: ``t = t_A + G_t u``, ``R = exp(G_r u) R_A``, ``u = (t_A - c) / s``
(``c`` the samples' mean position, ``s`` their RMS distance from it); ``G_t``, ``G_r`` are 3 x 3
(18 numbers: metres and radians per unit of ``u``). A constant offset is no part of it (the board
pose or a fixed camera absorbs it). The field enters as the mean of every sample's tool-frame
pose correction, like the DH corrections of calibrate/bundle/kinematic.py (same interface: the
kinematic terms estimate it with a zero-mean prior, :data:`PRIOR`, whose scale they estimate
from the data), and a result built with it predicts a view from the reported pose corrected by
the field (:meth:`PoseField.correct`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hybrid_handeye import transforms as tf

PRIOR = (1e-3, np.radians(0.05))  # the prior 1-sigma of G_t (m) and G_r (rad) per unit of u, before its scale
_AXES = "xyz"
NAMES = tuple(f"{kind}{_AXES[i]}/{_AXES[j]}" for kind in ("t", "r") for i in range(3) for j in range(3))


@dataclass
class PoseField:
    """The field's frame (``center`` m, ``span`` m), every sample's reported pose, and what the
    kinematic terms need: ``index`` into :data:`NAMES`, the prior ``sigma``, ``model``, ``note``."""

    center: np.ndarray
    span: float
    poses: dict[int, np.ndarray]
    index: np.ndarray
    sigma: np.ndarray
    model: str = "pose field"
    units: str = "t: mm, r: deg, per RMS distance of the arm's positions from their mean"
    note: str = ("a smooth pose field (the arm's error linear in its position over the workspace, no joints "
                 "needed: calibrate/bundle/pose_field.py)")

    @classmethod
    def of(cls, dataset) -> PoseField | None:
        """The field over ``dataset``'s samples (None: fewer than 4 samples or no spread)."""
        poses = {int(s): np.asarray(A, dtype=float) for s, (_, A) in dataset.samples.items()}
        if len(poses) < 4:
            return None
        t = np.array([A[:3, 3] for A in poses.values()])
        c = t.mean(axis=0)
        span = float(np.sqrt(np.mean(np.sum((t - c) ** 2, axis=1))))
        if not span > 1e-6:
            return None
        sigma = np.repeat(PRIOR, 9).astype(float)
        index = np.flatnonzero(sigma > 0)  # a zero prior holds that part of the field at zero
        return cls(c, span, poses, index, sigma[index])

    def _u(self, A: np.ndarray) -> np.ndarray:
        return (A[..., :3, 3] - self.center) / self.span

    def sensitivities(self, samples) -> np.ndarray:
        """(S, 6, k) d (tool-frame correction ``[R_A^T dt, R_A^T dphi]``) / d field."""
        A = np.array([self.poses[int(s)] for s in samples]).reshape(-1, 4, 4)
        RT = np.swapaxes(A[:, :3, :3], 1, 2)
        u = self._u(A)
        full = np.zeros((len(A), 6, 18))
        block = np.einsum("sai,sj->saij", RT, u).reshape(len(A), 3, 9)  # R_A^T[:, i] u_j at column 3 i + j
        full[:, :3, :9] = block
        full[:, 3:, 9:] = block
        return full[:, :, self.index]

    def correct(self, A: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The reported pose ``A`` corrected by the field ``delta`` (over :attr:`index`)."""
        g = np.zeros(18)
        g[self.index] = delta
        u = self._u(A)
        out = np.asarray(A, dtype=float).copy()
        out[:3, 3] = A[:3, 3] + g[:9].reshape(3, 3) @ u
        out[:3, :3] = tf.exp_so3(g[9:].reshape(3, 3) @ u) @ A[:3, :3]
        return out

    def label(self, k: int) -> str:
        return NAMES[k]

    def unit(self, k: int, v: float) -> float:
        """``v`` of parameter ``k`` in the result's units: mm (translation) or deg (rotation) per span."""
        return float(v * 1e3) if k < 9 else float(np.degrees(v))


@dataclass(frozen=True)
class FieldCorrection:
    """An estimated field: what a result applies to a reported arm pose before predicting a view."""

    field: PoseField
    delta: np.ndarray

    def __call__(self, A: np.ndarray) -> np.ndarray:
        return self.field.correct(A, self.delta)


def correction_of(kinematics: dict) -> FieldCorrection | None:
    """The field a result's ``robot_kinematics`` section holds (calibration.yaml; None: no pose
    field estimated), to correct reported arm poses with before predicting views from them."""
    if not kinematics or kinematics.get("model") != "pose field" or not kinematics.get("applied"):
        return None
    frame, corr = kinematics["field"], kinematics["correction"]
    index = np.array([NAMES.index(n) for n in corr])
    delta = np.array([corr[n]["value"] * (1e-3 if k < 9 else np.pi / 180) for n, k in zip(corr, index)])
    field = PoseField(np.asarray(frame["center_m"], dtype=float), float(frame["span_m"]), {}, index,
                      np.zeros(len(index)))
    return FieldCorrection(field, delta)

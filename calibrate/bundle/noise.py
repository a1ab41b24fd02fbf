"""The noise levels of the errors-in-variables bundle adjustment, typed.

:class:`NoiseLevels` is what a :class:`calibrate.bundle.problem.Problem` weighs its rows by (the
corner pixels, the arm's pose per tool axis, the scale of the kinematic prior) and what the
variance components re-estimate; :class:`NoiseEstimate` is what a solve reports (calibration.yaml's
``noise``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from hybrid_handeye.calibrate.bundle.kinematic_scale import SCALE_BOUNDS
from scipy.stats import chi2

# arm_noise "auto": the three tool axes of a kind share one level until Bartlett's test of their
# per-axis variance components (at the current levels) rejects that at this level (chi-square, 2
# degrees of freedom); from then on they have one each
POOL_ALPHA = 0.01
NOISE_TOL = 0.05  # relative change of every noise level below which the variance components have converged


@dataclass(frozen=True)
class NoiseLevels:
    """``pixel_px``: a corner's noise per coordinate; ``robot_translation_m``, ``robot_rotation_rad``:
    the arm's pose noise per tool axis (3,); ``kinematic_scale``: the scale of the kinematic prior
    (calibrate/bundle/kinematic_scale.py, 1: the stated accuracy); ``pooled``: per kind (translation,
    rotation) whether its three levels are estimated as one (:func:`pool_axes`; None: as one until
    the data tell its axes apart, :func:`decide_pooling`)."""

    pixel_px: float
    robot_translation_m: np.ndarray
    robot_rotation_rad: np.ndarray
    kinematic_scale: float = 1.0
    pooled: tuple[bool | None, bool | None] = (False, False)

    def __post_init__(self):
        object.__setattr__(self, "pixel_px", float(self.pixel_px))
        object.__setattr__(self, "robot_translation_m", np.broadcast_to(self.robot_translation_m, 3).astype(float))
        object.__setattr__(self, "robot_rotation_rad", np.broadcast_to(self.robot_rotation_rad, 3).astype(float))
        object.__setattr__(self, "kinematic_scale", float(self.kinematic_scale))

    @property
    def robot(self) -> np.ndarray:
        """(6,) the arm's levels: translation x y z (m), rotation x y z (rad), per tool axis."""
        return np.r_[self.robot_translation_m, self.robot_rotation_rad]

    def with_robot(self, robot6: np.ndarray) -> NoiseLevels:
        """The same levels with the arm's six replaced (the other components kept)."""
        return replace(self, robot_translation_m=np.asarray(robot6[:3]), robot_rotation_rad=np.asarray(robot6[3:6]))

    def components(self) -> tuple:
        """``(pixel_px, translation (3,), rotation (3,), kinematic_scale)``: in the order of
        :data:`NOISE_BOUNDS` and of a problem's ``vc_share``."""
        return self.pixel_px, self.robot_translation_m, self.robot_rotation_rad, self.kinematic_scale

    def clipped(self) -> NoiseLevels:
        """Every level within :data:`NOISE_BOUNDS`."""
        return NoiseLevels(*(np.clip(v, lo, hi) for v, (lo, hi) in zip(self.components(), NOISE_BOUNDS)),
                           pooled=self.pooled)

    def moved_from(self, old: NoiseLevels, share: tuple, pinned_share: float) -> bool:
        """Whether any level moved by more than NOISE_TOL from ``old``, not counting a falling level
        whose pixels' share of the information (``share``, per component) is below ``pinned_share``
        (the prior already pins it)."""
        return any(bool(np.any((np.abs(a - b) > NOISE_TOL * b) & ~((a < b) & (np.asarray(s) < pinned_share))))
                   for a, b, s in zip(self.components(), old.components(), share))

    def estimate(self, pixel_px: float) -> NoiseEstimate:
        """What a solve at these levels reports, with the pixels' level ``pixel_px`` (from the
        covariance, see BundleResult)."""
        return NoiseEstimate(pixel_px=pixel_px,
                             robot_translation_mm_tool_xyz=tuple(float(v * 1e3) for v in self.robot_translation_m),
                             robot_rotation_deg_tool_xyz=tuple(float(np.degrees(v)) for v in self.robot_rotation_rad),
                             robot_pooled=tuple(p is not False for p in self.pooled))


# the first pass's levels (pixels; robot m and rad per tool axis; the scale of the kinematic prior,
# estimated only with the DH corrections: calibrate/bundle/kinematic_scale.py), then estimated
INITIAL_NOISE = NoiseLevels(0.5, np.full(3, 1e-3), np.full(3, np.radians(0.05)), 1.0)
NOISE_BOUNDS = ((1e-3, 20.0), (1e-6, 0.05), (1e-6, 0.05), SCALE_BOUNDS)
ROBOT_FLOOR = (NOISE_BOUNDS[1][0], NOISE_BOUNDS[2][0])  # a level the data do not support is set here


@dataclass(frozen=True)
class NoiseEstimate:
    """The noise levels a solve rests on: the corners' (px) and, when the arm's poses are
    observations, the arm's per tool axis (None: taken as exact)."""

    pixel_px: float
    robot_translation_mm_tool_xyz: tuple[float, float, float] | None = None
    robot_rotation_deg_tool_xyz: tuple[float, float, float] | None = None
    robot_pooled: tuple[bool, bool] | None = None  # translation, rotation: one level for the three tool axes

    @property
    def robot_translation_mm(self) -> float | None:
        """RMS over the tool axes (mm)."""
        v = self.robot_translation_mm_tool_xyz
        return None if v is None else float(np.sqrt(np.mean(np.square(v))))

    @property
    def robot_rotation_deg(self) -> float | None:
        """RMS over the tool axes (deg)."""
        v = self.robot_rotation_deg_tool_xyz
        return None if v is None else float(np.sqrt(np.mean(np.square(v))))

    def to_dict(self) -> dict:
        """calibration.yaml's ``noise`` section."""
        out = {"pixel_px": float(self.pixel_px)}
        if self.robot_translation_mm_tool_xyz is not None:
            out.update(robot_translation_mm=self.robot_translation_mm, robot_rotation_deg=self.robot_rotation_deg,
                       robot_translation_mm_tool_xyz=list(self.robot_translation_mm_tool_xyz),
                       robot_rotation_deg_tool_xyz=list(self.robot_rotation_deg_tool_xyz))
            if self.robot_pooled is not None:
                out["robot_levels"] = {k: ("one for the tool axes" if p else "per tool axis")
                                       for k, p in zip(("translation", "rotation"), self.robot_pooled)}
        return out


def bartlett_p(ss: np.ndarray, red: np.ndarray) -> float:
    """Bartlett's test that variance components with square sums ``ss`` and redundancies ``red``
    (each above one degree of freedom) share one variance: its p-value (1: nothing to test)."""
    ok = red >= 1
    if np.count_nonzero(ok) < 2:
        return 1.0
    ss, red = ss[ok], red[ok]
    var, n, k = ss / red, red.sum(), len(red)
    if np.any(var <= 0):
        return 1.0
    stat = n * np.log(ss.sum() / n) - float(np.sum(red * np.log(var)))
    stat /= 1 + (np.sum(1 / red) - 1 / n) / (3 * (k - 1))
    return float(chi2.sf(stat, k - 1))


def pool_axes(ss: np.ndarray, red: np.ndarray, share: np.ndarray, pooled: tuple):
    """``(ss, red, share)`` of the arm's six components (translation x y z, rotation x y z), each
    kind whose ``pooled`` is not False pooled into one (its sums, its mean share, repeated per axis)."""
    out = [np.array(v, dtype=float) for v in (ss, red, share)]
    for sl, pool in zip((slice(0, 3), slice(3, 6)), pooled):
        if pool is not False:
            for o, v, n in zip(out, (ss, red, share), (1.0, 1.0, 3.0)):
                o[sl] = np.sum(v[sl]) / n
    return tuple(out)


def initial_pooling(mode: str) -> tuple:
    """NoiseLevels.pooled to start from for BundleOptions.arm_noise ``mode``; auto: None, one level
    per kind until the data tell its axes apart (:func:`decide_pooling`)."""
    return {"pooled": (True, True), "per-axis": (False, False)}.get(mode, (None, None))


def decide_pooling(pooled: tuple, p_values: tuple) -> tuple:
    """``pooled`` with each undecided kind (None) whose per-axis levels Bartlett's test tells apart
    (p below :data:`POOL_ALPHA`) set to per tool axis, for good."""
    return tuple(False if s is None and p < POOL_ALPHA else s for s, p in zip(pooled, p_values))

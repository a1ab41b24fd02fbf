"""What a solver hands the report, typed: board poses, per-view residuals and outlier flags,
the AXB = YC loop residuals, the noise estimate and the cost per iteration.

The pose-level solvers (:func:`calibrate.solvers.to_result`) and the image-level pipeline
(:func:`calibrate.pipeline.solve_image_level`) fill a :class:`SolveRecord` and attach it to the
:class:`calibrate.result.CalibrationResult` they return (``result.record``); the report reads
only it. ``calibration.yaml`` is written from ``result.extra`` and does not carry the record: a
result read back from the file has ``record = None`` and its report estimates the board poses.
The per-camera estimates (pose, 1-sigma, covariance) are the result's :class:`CameraResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ViewStat:
    """One camera view at the solution: its reprojection RMS (None: the view was not usable)."""

    camera: str
    sample: int
    group: int
    corners: int
    rms_px: float | None
    outlier: bool = False
    # the solve's own reprojection of the view (image level): the index within the view of each
    # corner it used and where the solution puts it (px); None: not reprojected by the solver
    corner_index: np.ndarray | None = field(default=None, compare=False)
    reprojected_px: np.ndarray | None = field(default=None, compare=False)


@dataclass(frozen=True)
class LoopResiduals:
    """Per-sample AXB = YC loop-closure residuals summarised: RMS and max, degrees and mm."""

    rotation_deg_rms: float
    rotation_deg_max: float
    translation_mm_rms: float
    translation_mm_max: float


@dataclass(frozen=True)
class Convergence:
    """The solver's cost per iteration and, where it reports them, its totals."""

    costs: tuple[float, ...] = ()
    iterations: int | None = None
    rounds: int | None = None
    converged: bool | None = None
    initial_rms_px: float | None = None
    final_rms_px: float | None = None
    seconds: float | None = None
    round_iterations: tuple[int, ...] = ()  # accepted steps per round (costs: 1 + steps per round)

    def facts(self) -> dict:
        """The totals the solver reported (for the report's caption), in a fixed order."""
        keys = ("iterations", "rounds", "converged", "initial_rms_px", "final_rms_px", "seconds")
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None}


@dataclass
class SolveRecord:
    solver: str  # what ran, e.g. "image-level bundle adjustment"
    board_poses: dict[int, np.ndarray] = field(default_factory=dict)  # group -> T_base_board (static board)
    T_tcp_board: np.ndarray | None = None  # the board on the tool
    views: tuple[ViewStat, ...] = ()  # image level: every view of the dataset
    outlier_samples: tuple[int, ...] = ()  # pose level: the samples the robust loss down-weighted
    loop: LoopResiduals | None = None  # pose level
    noise: dict[str, float] = field(default_factory=dict)  # the noise sigmas used (given or estimated)
    convergence: Convergence = field(default_factory=Convergence)  # the cost per iteration

    def outlier_views(self) -> set[tuple[str, int]]:
        """``(camera, sample)`` of every view the solver flagged."""
        return {(v.camera, v.sample) for v in self.views if v.outlier}

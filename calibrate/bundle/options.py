"""The bundle adjustment's options and the thresholds of its checks."""

from __future__ import annotations

from dataclasses import dataclass

from hybrid_handeye.calibrate.bundle.kinematic import KINEMATICS_MODES, KinematicAccuracy
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.lsq import LOSSES

BOARD_MOUNTS = ("static", "tool")
# the arm's noise levels: one for translation and one for rotation (pooled over the tool axes), one
# per tool axis (six variance components, themselves noisy from a few tens of samples), or per kind
# pooled unless the data reject it (auto: calibrate/bundle/noise.py pool_axes)
ARM_NOISE = ("auto", "pooled", "per-axis")
N_REFINED_DIST = 5  # k1 k2 p1 p2 k3 are refined; higher-order terms stay as given
# board size vs the arm's motion (relative; 1 % is ~4 mm at 0.4 m from the board): a warning above
# SCALE_WARNING and 5 sigma; exit 2 only beyond SCALE_EXPLAINED_Z times what the robot's error and the
# intrinsics can explain (calibrate.bundle.diagnostics.explainable_scale), and 5 sigma
SCALE_WARNING = 0.002
SCALE_EXPLAINED_Z = 3.0
# 1-sigma of a given (not refined) focal length, relative: a factory or a chessboard calibration is good
# to some 0.3-1 % (focus, temperature, another resolution); a focal error scales every PnP translation
FOCAL_REL_GIVEN = 0.005
# the board's size is judged from the arm's motion only where the motions fix the scale: the part of
# the scale column of the AX=XB translation system outside the span of the t_X columns (relative)
SCALE_OBSERVABLE = 0.05
ROTATION_MISFIT_DEG = 5.0  # median AX = XB rotation misfit of the closed form beyond which the poses are mixed up


@dataclass(frozen=True)
class BundleOptions:
    """How the bundle adjustment runs (``handeye calibrate``'s image-level flags build it in
    calibrate.solve_options; a variant is ``dataclasses.replace(opts, field=value)``)."""

    board_mount: str = "static"  # static | tool
    refine_intrinsics: bool = False
    loss: str = "huber"  # huber | cauchy | linear
    # residual norm (pixels) where the robust loss turns; None: 3x the corner noise estimated from
    # the residuals (median-based), kept within 0.3..5 px (first solve at 1 px)
    loss_scale_px: float | None = None
    outlier_factor: float = 3.0  # a view is flagged when its RMS > factor x its camera's median view RMS
    outlier_min_px: float = 1.0  # ... and > this many pixels
    exclude_outliers: bool = True  # drop flagged views (and outlier corners) and solve again
    # a corner is an outlier when its residual > max(this, 5 x the estimated corner noise); a view
    # losing more than a quarter of its corners that way is flagged as a whole
    corner_outlier_px: float = 1.0
    max_iterations: int = 100
    min_corners: int = 4
    # compare the board's size with the arm's motion (scale_message): exit 2 beyond what robot and
    # intrinsics error can explain
    check_board_scale: bool = True
    # with fixed intrinsics: warn when refining them would move a camera significantly (_intrinsics_check)
    check_intrinsics: bool = True
    # errors in variables: each T_base_tcp is an observation with its own noise (a 6-dof correction per
    # sample), the noise levels (pixels, robot translation and rotation) estimated from the data
    robot_error: bool = True
    arm_noise: str = "auto"  # auto | pooled | per-axis (ARM_NOISE)
    # estimate the board's scale factor (with its sigma) instead of trusting board.square_length_m
    estimate_board_scale: bool = False
    # beside the model's 1-sigma, an empirical one (jackknife over groups, or over blocks of samples)
    empirical_sigma: bool = True
    # the robot's kinematic error (calibrate/bundle/kinematic.py): auto | estimate | consider | off
    kinematics: str = "auto"
    # its prior (None: the rig file's robot.kinematic_accuracy, else a typical UR5's)
    kinematic_accuracy: KinematicAccuracy | None = None
    # the arm's error as a smooth field over the workspace (calibrate/bundle/pose_field.py), needing no
    # joints, in place of the DH corrections (with robot_error)
    pose_field: bool = False

    def validate(self) -> None:
        if self.board_mount not in BOARD_MOUNTS:
            raise CalibrationInputError(f"board mount {self.board_mount!r} is not one of {', '.join(BOARD_MOUNTS)} "
                                        "(static: the board stands still in each group; tool: the tool holds it).")
        if self.loss not in LOSSES:
            raise CalibrationInputError(f"loss {self.loss!r} is not one of {', '.join(LOSSES)}.")
        if self.arm_noise not in ARM_NOISE:
            raise CalibrationInputError(f"arm noise {self.arm_noise!r} is not one of {', '.join(ARM_NOISE)}.")
        if self.kinematics not in KINEMATICS_MODES:
            raise CalibrationInputError(f"kinematics {self.kinematics!r} is not one of {', '.join(KINEMATICS_MODES)}.")


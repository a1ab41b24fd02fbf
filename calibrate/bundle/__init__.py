"""Image-level calibration: one bundle adjustment over every detected corner in every view.

Unknowns: ``T_tcp_cam`` of every wrist camera, ``T_base_cam`` of every fixed camera, and the
board: ``T_base_board`` per group (``board_mount="static"``: the board still within a group; one
group is classic eye-in-hand) or one ``T_tcp_board`` (``board_mount="tool"``: the board held by
the tool, watched by fixed cameras). Optionally each camera's fx, fy, cx, cy and its first five
distortion coefficients. Residuals: reprojection error (pixels) of every corner, OpenCV's
distortion model (4, 5, 8, 12 or 14 coefficients), under a robust loss (Huber or Cauchy).

The solver is Levenberg-Marquardt on the normal equations with an analytic Jacobian for the
poses (intrinsics columns by central differences of the projection only), iteratively
reweighted for the robust loss. Views whose RMS residual is far above their camera's median
(a bumped board, wrong corner ids) are flagged, excluded, and the problem solved again.

The arm's poses are observations too (``robot_error``, the default): each sample's T_base_tcp
gets a 6-dof correction with a prior of the robot's noise per tool axis, and the noise levels
(pixels, robot translation, robot rotation) are estimated from the data by variance components
(calibrate/bundle/robot.py), so the solve goes from the plain bundle adjustment (pixel noise
dominates) to the pose-level maximum likelihood (robot error dominates) and the 1-sigma holds
the robot's share. Beside it an empirical 1-sigma (calibrate/bundle/empirical.py, a jackknife).
The robot's kinematic error (``kinematics``, calibrate/bundle/kinematic.py): from the recorded
joints, small DH corrections with a prior of the arm's stated accuracy, estimated where the data
support it, else only in the 1-sigma (consider parameters).

Pose perturbations follow calibrate/result.py: ``t = t_est + dt`` (additive, parent frame) and
``R = exp(dphi) R_est`` (left), so the 6x6 blocks of ``s^2 (J^T W J)^-1`` at the solution are
the covariances ``CameraResult.set_sigma_from_covariance`` takes.

Modules: ``camera`` (the projection), ``options``, ``initialise`` (PnP and the closed forms),
``problem`` (residuals, Jacobian, normal equations on calibrate/lsq.py, the LM solve), ``robot``
(the arm-pose terms of the problem), ``kinematic`` (the DH corrections), ``empirical`` (the jackknife 1-sigma),
``noise`` (the typed noise levels), ``convergence`` (the typed solve records), ``rounds`` (the
rounds of solve and outlier rejection), ``diagnostics`` (the checks after the solve and their
messages), ``result``, ``adjust`` (the stages, :func:`bundle_adjust`).
"""

from hybrid_handeye.calibrate.bundle.adjust import bundle_adjust
from hybrid_handeye.calibrate.bundle.camera import project_normalized, project_points
from hybrid_handeye.calibrate.bundle.initialise import solve_ax_xb
from hybrid_handeye.calibrate.bundle.options import BundleOptions
from hybrid_handeye.calibrate.bundle.result import BundleResult

__all__ = ["BundleOptions", "BundleResult", "bundle_adjust", "project_normalized", "project_points", "solve_ax_xb"]

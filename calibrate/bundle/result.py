"""What the bundle adjustment returns, and its conversion to a CalibrationResult."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.camera import project_points
from hybrid_handeye.calibrate.bundle.convergence import BundleConvergence
from hybrid_handeye.calibrate.bundle.noise import NoiseEstimate
from hybrid_handeye.calibrate.bundle.options import BundleOptions
from hybrid_handeye.calibrate.bundle.pose_field import FieldCorrection
from hybrid_handeye.recordings.rig import CameraIntrinsics


@dataclass
class BundleResult:
    cameras: dict[str, np.ndarray]  # T_tcp_cam (wrist) / T_base_cam (fixed)
    mounts: dict[str, str]
    covariance: dict[str, np.ndarray]  # 6x6 [dt, dphi] per camera
    board_poses: dict[int, np.ndarray]  # T_base_board per group (static board)
    T_tcp_board: np.ndarray | None  # board on the tool
    board_covariance: dict  # group (or "tool") -> 6x6
    intrinsics: dict[str, CameraIntrinsics]  # as used (refined when refine_intrinsics)
    intrinsics_sigma: dict[str, dict]  # refined cameras: 1-sigma of fx fy cx cy dist
    view_rms: np.ndarray  # per dataset view: RMS reprojection error (px) at the solution (nan: unusable)
    view_flagged: np.ndarray  # per dataset view: flagged as an outlier (excluded when exclude_outliers)
    camera_rms: dict[str, float]  # RMS over the camera's inlier corners (px)
    sigma_px: float  # estimated corner noise (px), the covariance's scale
    convergence: BundleConvergence
    options: BundleOptions
    warnings: list[str] = field(default_factory=list)
    initial: dict[str, np.ndarray] = field(default_factory=dict)  # initial camera poses
    samples_used: int = 0
    corner_keep: dict = field(default_factory=dict)  # view index -> corners used (views that lost outlier corners)
    # the board's size by the arm's motion: {factor (1 = the rig file's), sigma, square_length_m}
    board_scale: dict | None = None
    # fixed intrinsics: what refining them would change, per camera (_intrinsics_check)
    intrinsics_check: dict = field(default_factory=dict)
    # the noise levels the covariance rests on: the corners' and, with the robot's error modelled,
    # the arm's per tool axis (estimated from the data)
    noise: NoiseEstimate | None = None
    # per camera: the empirical 1-sigma {translation_mm, rotation_deg, method, units} (jackknife)
    empirical_sigma: dict = field(default_factory=dict)
    # the robot's kinematic error (calibrate/bundle/kinematic.py): mode, applied, why, prior, the
    # 1-sigma share per camera (sigma_share, inside the covariance above) and the correction
    kinematics: dict = field(default_factory=dict)
    # the model's covariance per camera; ``covariance`` is it, inflated where the jackknife is
    # significantly larger (calibrate/bundle/empirical.py); sigma_inflation: per camera and block
    # (translation, rotation) the test's {ratio, limit, dof, factor} (factor 1: not inflated)
    model_covariance: dict = field(default_factory=dict)
    sigma_inflation: dict = field(default_factory=dict)
    # per usable dataset view: (index of each corner within the view, its reprojected pixels) at the
    # solution; the views the solve used through its own state (estimated arm poses, kinematic
    # corrections), the excluded ones through the arm's reported pose. The report draws these.
    view_reprojected: dict = field(default_factory=dict)
    # the arm's estimated smooth error (calibrate/bundle/pose_field.py): applied to a reported arm pose
    # before a view is predicted from it (None: the reported pose as it is)
    arm_correction: FieldCorrection | None = None
    # the jackknife's solves, each without some samples (calibrate/bundle/empirical.py): the
    # cross-validated prediction of calibrate/validation.py predicts those samples' views with them
    jackknife_folds: tuple = ()

    def T_cam_board(self, view) -> np.ndarray:
        """The estimated board pose in the view's camera."""
        Tc = self.cameras[view.camera]
        A = view.T_base_tcp if self.arm_correction is None else self.arm_correction(view.T_base_tcp)
        if self.mounts[view.camera] == "wrist":
            return tf.inv_T(Tc) @ tf.inv_T(A) @ self.board_poses[view.group]
        if self.T_tcp_board is not None:
            return tf.inv_T(Tc) @ A @ self.T_tcp_board
        return tf.inv_T(Tc) @ self.board_poses[view.group]

    def reproject(self, view, board_points: np.ndarray) -> np.ndarray:
        """Pixels where the solution puts the view's detected corners (``board_points``: (N, 3)
        object points of the board, indexed by corner id)."""
        intr = self.intrinsics[view.camera]
        return project_points(self.T_cam_board(view), board_points[view.corner_ids], intr.K, intr.dist)

    def to_calibration_result(self, dataset, method: str = "bundle"):
        from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult, inflation_of, sigma_of_covariance

        cams = {}
        for name, T in self.cameras.items():
            c = CameraResult(name=name, mount=self.mounts[name], T=T.copy())
            if name in self.covariance:
                c.set_sigma_from_covariance(self.covariance[name])
            if self.options.refine_intrinsics:
                intr = self.intrinsics[name]
                c.intrinsics = {"size": list(intr.size), "K": intr.K.tolist(), "dist": intr.dist.tolist(),
                                "sigma": self.intrinsics_sigma.get(name, {})}
            sel = np.array([v.camera == name for v in dataset.views], dtype=bool)
            c.extra = {"reprojection_rms_px": float(self.camera_rms.get(name, np.nan)),
                       "views_used": int(np.sum(sel & ~self.view_flagged & np.isfinite(self.view_rms))),
                       "views_flagged": int(np.sum(sel & self.view_flagged))}
            if name in self.empirical_sigma:
                c.extra["sigma_empirical"] = dict(self.empirical_sigma[name])
            if name in self.sigma_inflation:
                model = sigma_of_covariance(self.model_covariance[name])
                c.extra["sigma_model"] = model
                factor = inflation_of(model, sigma_of_covariance(self.covariance[name]))
                # per quantity: the one factor (reported 1-sigma / the model's) and the jackknife test
                # behind it (its variance factor on the part of the model the jackknife sees)
                c.extra["sigma_inflation"] = {
                    b: {"factor": factor[b], "test": {("variance_factor" if k == "factor" else k): float(v)
                                                      for k, v in f.items()}}
                    for b, f in self.sigma_inflation[name].items()}
            if name in self.kinematics.get("sigma_share", {}):
                c.extra["sigma_robot_kinematics"] = dict(self.kinematics["sigma_share"][name])
            cams[name] = c
        views = []
        for i, (v, rms, flag) in enumerate(zip(dataset.views, self.view_rms, self.view_flagged)):
            d = {"camera": v.camera, "sample": int(v.sample), "group": int(v.group), "corners": int(v.count),
                 "rms_px": None if not np.isfinite(rms) else round(float(rms), 4), "outlier": bool(flag)}
            if i in self.corner_keep:
                d["corners_rejected"] = int((~self.corner_keep[i]).sum())
            views.append(d)
        boards = {}
        for g, T in self.board_poses.items():
            boards[int(g)] = {"matrix": T.tolist(), "translation_m": T[:3, 3].tolist(),
                              "rotation_vector": tf.log_so3(T[:3, :3]).tolist()}
        extra = {
            "board_mount": self.options.board_mount,
            "loss": self.options.loss,
            "reprojection_rms_px": {k: float(v) for k, v in self.camera_rms.items()},
            "pixel_noise_px": float(self.sigma_px),
            "noise": self.noise.to_dict() if self.noise is not None else {},
            "outlier_views": [d for d in views if d["outlier"]],
            "view_residuals": views,
            "board_poses": boards,
            "convergence": self.convergence.to_dict(),
            "robot_kinematics": dict(self.kinematics),
        }
        if self.board_scale is not None:
            extra["board_scale_by_arm_motion"] = dict(self.board_scale)
        if self.intrinsics_check:
            extra["intrinsics_check"] = {n: {k: round(float(v), 4) for k, v in d.items()}
                                         for n, d in self.intrinsics_check.items()}
        if self.T_tcp_board is not None:
            extra["T_tcp_board"] = {"matrix": self.T_tcp_board.tolist()}
        return CalibrationResult(cameras=cams, method=method, samples_used=int(self.samples_used), extra=extra,
                                 warnings=list(self.warnings))


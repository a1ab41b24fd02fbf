"""What every pose-level solver returns, and its conversion to the project's result file."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.solvers.noise import NoiseModel


@dataclass
class PoseSolution:
    X: np.ndarray  # T_tcp_wrist (4x4, metres)
    Y: np.ndarray  # T_base_fixed (4x4, metres)
    method: str  # the method that ran (calibrate.methods.POSE_METHODS)
    iterations: list[dict] = field(default_factory=list)  # per-iteration log (YAML-safe values)
    converged: bool = True
    # 12x12 covariance of [dt_X, dphi_X, dt_Y, dphi_Y]: t = t_est + dt (additive, metres),
    # R = exp(dphi) R_est (radians): calibrate.result.CameraResult's parametrisation. None when
    # the method does not estimate it.
    covariance: np.ndarray | None = None
    T_base_board: np.ndarray | None = None  # (G, 4, 4) board pose per group, where estimated
    group_labels: np.ndarray | None = None  # the group label of each T_base_board row
    noise: NoiseModel | None = None  # the noise sigmas used (given or estimated)
    noise_covariances: np.ndarray | None = None  # (4, 3, 3) per sensor (rot B, t B, rot C, t C), where estimated
    warnings: list[str] = field(default_factory=list)
    samples_used: int = 0
    residuals: dict = field(default_factory=dict)  # RMS residuals per sensor (deg, mm)
    outliers: list[int] = field(default_factory=list)  # samples the robust loss down-weighted

    def sigma(self, which: str) -> tuple[float, float] | None:
        """``(rotation_deg, translation_mm)`` 1-sigma of ``"X"`` or ``"Y"`` (None without covariance)."""
        if self.covariance is None:
            return None
        k = 0 if which == "X" else 6
        from hybrid_handeye.calibrate.result import sigma_of_covariance

        s = sigma_of_covariance(self.covariance[k:k + 6, k:k + 6])
        return s["rotation_deg"], s["translation_mm"]


def loop_errors(data, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, the rotation angle (deg) and translation (mm) of (Y C)^-1 (A X B): zero when
    the sample fits AXB = YC exactly."""
    E = tf.inv_T(Y @ data.C) @ data.A @ X @ data.B
    return np.degrees(np.linalg.norm(tf.log_so3(E[:, :3, :3]), axis=1)), np.linalg.norm(E[:, :3, 3], axis=1) * 1e3


def pose_residuals(data, X: np.ndarray, Y: np.ndarray) -> dict:
    """Loop-closure residuals of AXB = YC (:func:`loop_errors`) summarised (RMS, max): a
    method-independent quality number."""
    rot, tr = loop_errors(data, X, Y)
    return {"loop_rotation_deg_rms": float(np.sqrt(np.mean(rot**2))), "loop_rotation_deg_max": float(rot.max()),
            "loop_translation_mm_rms": float(np.sqrt(np.mean(tr**2))), "loop_translation_mm_max": float(tr.max())}


def to_result(sol: PoseSolution, wrist_name: str = "wrist", fixed_name: str = "fixed", solver: str = ""):
    """A :class:`calibrate.result.CalibrationResult` with cameras ``wrist_name`` (X, parent tcp)
    and ``fixed_name`` (Y, parent base)."""
    from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult

    wr = CameraResult(name=wrist_name, mount="wrist", T=np.asarray(sol.X, dtype=float).copy())
    fx = CameraResult(name=fixed_name, mount="fixed", T=np.asarray(sol.Y, dtype=float).copy())
    if sol.covariance is not None:
        wr.set_sigma_from_covariance(sol.covariance[:6, :6])
        fx.set_sigma_from_covariance(sol.covariance[6:, 6:])
    record = solve_record(sol, solver)
    # calibration.yaml's keys (result.extra); the report reads the record
    extra: dict = {"converged": bool(sol.converged)}
    if sol.residuals:
        extra["residuals"] = dict(sol.residuals)
    if sol.noise is not None:
        extra["noise_sigma"] = sol.noise.to_dict()
    if sol.outliers:
        extra["outlier_samples"] = [int(i) for i in sol.outliers]
    if sol.T_base_board is not None:
        extra["board_poses"] = {f"group_{g}": {"parent": "base", "matrix": T.tolist()}
                                for g, T in record.board_poses.items()}
    if sol.iterations:
        extra["iterations"] = [dict(it) for it in sol.iterations]
    if sol.covariance is not None:
        extra["covariance_XY_dt_dphi"] = np.asarray(sol.covariance).tolist()
    return CalibrationResult(cameras={wrist_name: wr, fixed_name: fx}, method=sol.method,
                             samples_used=int(sol.samples_used), extra=extra, warnings=list(sol.warnings),
                             record=record)


def solve_record(sol: PoseSolution, solver: str = ""):
    """The report's typed view of ``sol`` (calibrate.solve_record)."""
    from hybrid_handeye.calibrate.solve_record import Convergence, LoopResiduals, SolveRecord

    res = sol.residuals or {}
    loop = None
    if "loop_translation_mm_rms" in res:
        loop = LoopResiduals(*(float(res[f"loop_{k}"]) for k in ("rotation_deg_rms", "rotation_deg_max",
                                                                 "translation_mm_rms", "translation_mm_max")))
    boards = {}
    if sol.T_base_board is not None:
        labels = sol.group_labels if sol.group_labels is not None else np.arange(len(sol.T_base_board))
        boards = {int(g): np.asarray(T, dtype=float) for g, T in zip(labels, sol.T_base_board)}
    costs = tuple(float(it["cost"]) for it in sol.iterations if "cost" in it)
    return SolveRecord(solver=solver or f"pose level ({sol.method})", board_poses=boards,
                       outlier_samples=tuple(int(i) for i in sol.outliers), loop=loop,
                       noise=sol.noise.to_dict() if sol.noise is not None else {},
                       convergence=Convergence(costs=costs))

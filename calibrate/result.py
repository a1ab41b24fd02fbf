"""The calibration result and ``DIR/calibration.yaml`` exactly as docs/CONTRACT.md gives it.

Every solver (pose-level or image-level) returns a :class:`CalibrationResult`; the report and
the exports read it. :meth:`CalibrationResult.to_dict` is the file's content;
``write_calibration_yaml`` / ``read_calibration_yaml`` go through the file's one module,
:mod:`recordings.calibration_file`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.solve_record import SolveRecord
from hybrid_handeye.input_file import read_text
from hybrid_handeye.recordings.calibration_file import read_calibration_file, write_calibration_file
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.recordings.model import plain
from hybrid_handeye.yaml_text import yaml_problem


def sigma_of_covariance(cov: np.ndarray) -> dict[str, float]:
    """The scalar 1-sigmas of a pose's 6x6 covariance over ``[dt, dphi]`` (metres, radians):
    ``{"translation_mm", "rotation_deg"}``, the square roots of the traces of the two 3x3 blocks."""
    return {"translation_mm": float(np.sqrt(max(np.trace(cov[:3, :3]), 0.0)) * 1e3),
            "rotation_deg": float(np.degrees(np.sqrt(max(np.trace(cov[3:, 3:]), 0.0))))}


QUANTITIES = (("translation", "translation_mm"), ("rotation", "rotation_deg"))


def inflation_of(model: dict, reported: dict) -> dict[str, float]:
    """The one inflation factor per quantity: the reported 1-sigma over the model's
    (``{"translation": f, "rotation": f}``, 1: not inflated), from two ``sigma_of_covariance``
    dicts. The terminal, calibration.yaml (``sigma_inflation.<quantity>.factor``) and the report
    all give this figure."""
    return {q: (float(reported[k]) / float(model[k]) if model.get(k) else 1.0) for q, k in QUANTITIES}


def inflation_text(factors: dict) -> str:
    """``"translation x1.08, rotation x1.18"``: the quantities inflated (factor above 1)."""
    return ", ".join(f"{q} x{f:.2f}" for q, f in factors.items() if round(f, 3) > 1.0)


@dataclass
class CameraResult:
    name: str
    mount: str  # wrist | fixed
    T: np.ndarray  # T_tcp_<name> for wrist cameras, T_base_<name> for fixed cameras (metres)
    sigma_rotation_deg: float | None = None  # 1-sigma, RMS over the three axes' combined angle
    sigma_translation_mm: float | None = None  # 1-sigma of |t| error (sqrt of the trace)
    # 6x6 covariance of [dt (m), dphi (rad)] where t = t_est + dt (parent frame, additive) and
    # R = exp(dphi) @ R_est (left perturbation); so |dt| is the contract's translation error.
    covariance: np.ndarray | None = None
    intrinsics: dict | None = None  # {size, K, dist} when refined or known
    extra: dict = field(default_factory=dict)

    @property
    def parent(self) -> str:
        return "tcp" if self.mount == "wrist" else "base"

    @property
    def T_physical(self) -> np.ndarray | None:
        """The kinematics-corrected ("physical") transform, where the solve estimated the arm's
        kinematic corrections (``extra["physical"]``); None otherwise (``T`` is then both)."""
        phys = self.extra.get("physical")
        return None if not phys else np.asarray(phys["matrix"], dtype=float)

    @property
    def T_mount(self) -> np.ndarray:
        """The camera's mount as the solve found it: the physical transform where the kinematics
        were corrected, else ``T`` (what a simulated rig's ``true_pose`` is compared with)."""
        phys = self.T_physical
        return np.asarray(self.T, dtype=float) if phys is None else phys

    def set_sigma_from_covariance(self, cov: np.ndarray) -> None:
        """Store a 6x6 covariance (``[dt, dphi]`` order, see ``covariance``) and the scalar sigmas."""
        cov = np.asarray(cov, dtype=float)
        self.covariance = cov
        s = sigma_of_covariance(cov)
        self.sigma_translation_mm, self.sigma_rotation_deg = s["translation_mm"], s["rotation_deg"]


@dataclass
class CalibrationResult:
    cameras: dict[str, CameraResult]
    method: str
    samples_used: int
    extra: dict = field(default_factory=dict)  # residuals, outliers, board poses, ... (YAML-safe)
    warnings: list[str] = field(default_factory=list)
    # the solver's typed hand-off to the report (not written to calibration.yaml; None when read back)
    record: SolveRecord | None = field(default=None, repr=False, compare=False)

    def T(self, name: str) -> np.ndarray:
        return self.cameras[name].T

    def to_dict(self) -> dict:
        cams = {}
        for name, c in self.cameras.items():
            T = np.asarray(c.T, dtype=float)
            entry = {
                "mount": c.mount,
                "parent": c.parent,
                "matrix": _clean(T),
                "translation_m": _clean(T[:3, 3]),
                "quaternion_xyzw": _clean(tf.quat_from_matrix(T[:3, :3])),
            }
            if c.sigma_rotation_deg is not None and c.sigma_translation_mm is not None:
                entry["sigma"] = {
                    "rotation_deg": float(c.sigma_rotation_deg),
                    "translation_mm": float(c.sigma_translation_mm),
                }
            if c.covariance is not None:
                entry["covariance_dt_dphi"] = _clean(c.covariance)
            if c.intrinsics is not None:
                entry["intrinsics"] = plain(c.intrinsics)
            entry.update(plain(c.extra))
            cams[name] = entry
        out = {"verdict": plain(self.extra["verdict"])} if "verdict" in self.extra else {}
        out.update({"cameras": cams, "method": self.method, "samples_used": int(self.samples_used)})
        if self.warnings:
            out["warnings"] = list(self.warnings)
        out.update(plain(self.extra))
        return out


PHYSICAL_NOTE = ("the kinematics-corrected transform: valid only with the arm's corrected kinematics "
                 "(robot_kinematics.correction applied to the robot description); with the poses the controller "
                 "reports, use matrix")


def deploy_with_reported_poses(result: CalibrationResult) -> None:
    """Make each camera's ``T`` the transform that goes with the controller's reported TCP poses.

    With the arm's kinematic corrections estimated (``robot_kinematics.applied``), the solve's
    camera transforms are the physical ones, valid only through the corrected kinematics, which
    no controller applies to the TCP pose it reports; the transforms solved through the nominal
    kinematics (``robot_kinematics.uncorrected``) are the ones a user deploys. They become ``T``
    (calibration.yaml's ``matrix``, every export); the physical ones stay beside them as
    ``extra["physical"]`` (calibration.yaml's ``cameras.<name>.physical``). The 1-sigma and
    covariance are the solve's (they hold the arm's kinematic share). Nothing changes when the
    corrections were not estimated."""
    kin = result.extra.get("robot_kinematics") or {}
    unc = kin.get("uncorrected") or {}
    if not kin.get("applied") or not unc:
        return
    for name, cam in result.cameras.items():
        if name not in unc or cam.T_physical is not None:
            continue
        phys = np.asarray(cam.T, dtype=float)
        cam.T = np.asarray(unc[name], dtype=float)
        cam.extra["physical"] = {"matrix": _clean(phys), "translation_m": _clean(phys[:3, 3]),
                                 "quaternion_xyzw": _clean(tf.quat_from_matrix(phys[:3, :3])), "note": PHYSICAL_NOTE}
    result.extra["robot_kinematics"] = {k: v for k, v in kin.items() if k != "uncorrected"}


def _clean(a) -> list:
    a = np.asarray(a, dtype=float)
    a = np.where(np.abs(a) < 1e-15, 0.0, a)
    return a.tolist()


def write_calibration_yaml(result: CalibrationResult, out_dir: str | Path) -> Path:
    """``out_dir/calibration.yaml`` of ``result`` (the file's module: recordings.calibration_file)."""
    return write_calibration_file(result.to_dict(), out_dir)


def read_calibration_yaml(path: str | Path) -> CalibrationResult:
    """A result read back from its calibration.yaml (``path``: the file or its folder); no solver
    record (``record`` None)."""
    try:
        f = read_calibration_file(path)
    except RecordingError as exc:
        raise CalibrationInputError(str(exc)) from exc
    cams = {n: CameraResult(name=n, mount=c.mount, T=c.T, sigma_rotation_deg=c.sigma_rotation_deg,
                            sigma_translation_mm=c.sigma_translation_mm, covariance=c.covariance,
                            intrinsics=c.intrinsics, extra={"physical": c.physical} if c.physical else {})
            for n, c in f.cameras.items()}
    extra = {"verdict": f.verdict} if f.verdict else {}
    return CalibrationResult(cameras=cams, method=f.method, samples_used=f.samples_used, warnings=list(f.warnings),
                             extra=extra)


GUESS_ORTHO_TOL = 0.05  # an initial guess's rotation may be this far from orthonormal (rounded tables)


def load_initial_guess(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``--initial-guess FILE``: a YAML with ``X`` and ``Y`` as 4x4 matrices in metres (a
    ``calibration.yaml`` with ``wrist``/``fixed`` cameras is accepted too)."""
    path = Path(path)
    text = read_text(path, f"initial guess file {path}", "Give a YAML file with keys X and Y, each a 4x4 matrix in "
                     "metres (or a calibration.yaml).", CalibrationInputError)
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationInputError(f"initial guess file {path} is not valid YAML ({yaml_problem(exc)}). Give keys X "
                                    "and Y, each a 4x4 matrix in metres, e.g. 'X: [[1, 0, 0, 0], [0, 1, 0, 0], "
                                    "[0, 0, 1, 0], [0, 0, 0, 1]]'.") from None
    if isinstance(d, dict) and "cameras" in d and "X" not in d:
        r = read_calibration_yaml(path)
        wr = [c for c in r.cameras.values() if c.mount == "wrist"]
        fx = [c for c in r.cameras.values() if c.mount == "fixed"]
        if not wr or not fx:
            raise CalibrationInputError(f"initial guess file {path} needs one wrist and one fixed camera.")
        return wr[0].T, fx[0].T
    if not isinstance(d, dict) or "X" not in d or "Y" not in d:
        raise CalibrationInputError(f"initial guess file {path} must have keys X and Y, each a 4x4 matrix "
                                    "in metres (X = T_tcp_wrist, Y = T_base_fixed).")
    out = []
    for key in ("X", "Y"):
        try:
            M = np.asarray(d[key], dtype=float)
        except (TypeError, ValueError):
            raise CalibrationInputError(f"initial guess file {path}: {key} must be a 4x4 matrix of numbers.") \
                from None
        if M.shape == (3, 4):
            M = np.vstack([M, [0, 0, 0, 1]])
        if M.shape != (4, 4):
            shape = "x".join(str(k) for k in M.shape) or "a single number"
            raise CalibrationInputError(f"initial guess file {path}: {key} is {shape}; it must be a 4x4 matrix "
                                        "(rotation and translation in metres, last row 0 0 0 1).")
        if not np.all(np.isfinite(M)):
            raise CalibrationInputError(f"initial guess file {path}: {key} must be a 4x4 matrix of finite numbers.")
        # An initial guess may be rough (the paper's Table I values are rounded, not exactly
        # orthonormal): keep the rotation's nearest orthonormal matrix, but refuse what is no rotation.
        R = M[:3, :3]
        off = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if off > GUESS_ORTHO_TOL or np.linalg.det(R) <= 0 or not np.allclose(M[3], [0, 0, 0, 1], atol=1e-6):
            why = ("its last row is not 0 0 0 1" if not np.allclose(M[3], [0, 0, 0, 1], atol=1e-6) else
                   "its rotation part is a reflection (determinant < 0)" if np.linalg.det(R) <= 0 else
                   f"its rotation part is not a rotation (max |R^T R - I| = {off:.2g})")
            raise CalibrationInputError(f"initial guess file {path}: {key} is not a rigid transform: {why}. Give "
                                        f"{key} as a 4x4 homogeneous transform (orthonormal rotation, metres).")
        if np.linalg.norm(M[:3, 3]) > 50.0:
            raise CalibrationInputError(f"initial guess file {path}: {key}'s translation is "
                                        f"{np.linalg.norm(M[:3, 3]):.4g} m: are these millimetres? Give it in metres.")
        M[:3, :3] = tf.orthonormalize(R)
        out.append(M)
    return out[0], out[1]

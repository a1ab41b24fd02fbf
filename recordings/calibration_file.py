"""``DIR/calibration.yaml``, the calibration result on disk: the one module that writes and reads it.

The file's content is docs/CONTRACT.md's ("The result"): ``verdict``, then per camera
``mount``, ``parent``, ``matrix`` (the transform to deploy), ``translation_m``,
``quaternion_xyzw``, ``sigma``, ``covariance_dt_dphi``, ``intrinsics``, ``physical`` (where the
arm's kinematics were corrected) and the solve's diagnostics; then ``method``,
``samples_used``, ``warnings`` and the solve's sections. :func:`write_calibration_file` writes
such a document (``calibrate.result.CalibrationResult.to_dict`` builds it) atomically;
:func:`read_calibration_file` reads one back into a typed :class:`CalibrationFile`, refusing
with a :class:`RecordingError` that names the problem and the fix what is not one (``handeye
recover --calibration``, ``calibrate --initial-guess`` and the demo read it through here).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.input_file import read_text
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.yaml_text import yaml_problem

CALIBRATION_FILE = "calibration.yaml"
FIX = "give the calibration.yaml that `handeye calibrate` wrote"
RIGID_TOL = 1e-5  # a matrix's rotation may be this far from orthonormal (the file's float repr)


@dataclass(frozen=True)
class CalibratedCamera:
    """One camera of the file: its transform to deploy (``T``: T_tcp_<name> or T_base_<name>) and,
    where given, its 1-sigma, covariance over ``[dt, dphi]``, intrinsics and physical transform."""

    name: str
    mount: str  # wrist | fixed
    parent: str  # tcp | base
    T: np.ndarray
    sigma_rotation_deg: float | None = None
    sigma_translation_mm: float | None = None
    covariance: np.ndarray | None = None
    intrinsics: dict | None = None
    physical: dict | None = None  # {matrix, translation_m, quaternion_xyzw, note}


@dataclass(frozen=True)
class CalibrationFile:
    path: Path
    cameras: dict[str, CalibratedCamera]
    method: str
    samples_used: int
    warnings: tuple[str, ...] = ()
    verdict: dict = field(default_factory=dict)  # {answer, reasons}; {} in files written before it


def calibration_path(path: str | Path) -> Path:
    """``path`` itself, or ``path/calibration.yaml`` when it is a folder."""
    path = Path(path)
    return path / CALIBRATION_FILE if path.is_dir() else path


def write_calibration_file(doc: dict, out_dir: str | Path) -> Path:
    """Write ``doc`` (plain YAML-safe data) to ``out_dir/calibration.yaml`` atomically (a
    temporary file replaced in one step: a reader sees the old file or the new one, whole)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / CALIBRATION_FILE
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")
    os.replace(tmp, path)
    return path


def _document(path: Path) -> dict:
    text = read_text(path, f"calibration file {path}", f"{FIX.capitalize()} (run 'handeye calibrate' to make one).",
                     RecordingError, directory="is a directory without a calibration.yaml")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise RecordingError(f"calibration file {path} is not valid YAML ({yaml_problem(exc)}); {FIX}.") from None
    cams = doc.get("cameras") if isinstance(doc, dict) else None
    if not isinstance(cams, dict) or not cams:
        raise RecordingError(f"calibration file {path} has no 'cameras' section; {FIX}.")
    return doc


def _camera(path: Path, name: str, c) -> CalibratedCamera:
    try:
        T = np.asarray(c["matrix"], dtype=float)
        mount = str(c.get("mount") or ("wrist" if c.get("parent") == "tcp" else "fixed"))
        parent = str(c.get("parent") or ("tcp" if mount == "wrist" else "base"))
        sig = c.get("sigma") or {}
        cov = np.asarray(c["covariance_dt_dphi"], dtype=float) if "covariance_dt_dphi" in c else None
    except (KeyError, TypeError, ValueError, AttributeError):
        raise RecordingError(f"calibration file {path}: camera '{name}' needs a 4x4 'matrix' and a 'parent'; "
                             f"{FIX}.") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise RecordingError(f"calibration file {path}: camera '{name}' matrix must be a finite 4x4 transform; "
                             f"{FIX}.")
    if not tf.is_rigid(T, tol=RIGID_TOL):
        raise RecordingError(f"calibration file {path}: cameras.{name}.matrix is not a rigid 4x4 transform; {FIX}.")
    return CalibratedCamera(name=str(name), mount=mount, parent=parent, T=T,
                            sigma_rotation_deg=sig.get("rotation_deg"), sigma_translation_mm=sig.get("translation_mm"),
                            covariance=cov, intrinsics=c.get("intrinsics"),
                            physical=c["physical"] if isinstance(c.get("physical"), dict) else None)


def read_calibration_file(path: str | Path) -> CalibrationFile:
    """The calibration result in ``path`` (the file, or the folder holding it)."""
    path = calibration_path(path)
    doc = _document(path)
    cams = {str(n): _camera(path, n, c) for n, c in doc["cameras"].items()}
    try:
        samples = int(doc.get("samples_used", 0))
    except (TypeError, ValueError):
        raise RecordingError(f"calibration file {path}: samples_used is not a number; {FIX}.") from None
    return CalibrationFile(path=path, cameras=cams, method=str(doc.get("method", "?")), samples_used=samples,
                           warnings=tuple(str(w) for w in doc.get("warnings") or ()),
                           verdict=dict(doc.get("verdict") or {}))

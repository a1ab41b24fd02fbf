"""What the calibration report says, computed from a result (its typed
:class:`calibrate.solve_record.SolveRecord`, ``result.record``) and the data it was solved from.

- :func:`report_data_from_dataset` ``(result, dataset, truth=None)``: image level. ``dataset`` is
  a :class:`calibrate.dataset.Dataset` (board, cameras with intrinsics, views with corner ids
  and pixels, samples with T_base_tcp, an optional image loader). Every per-view and per-camera
  figure is the solver's own: the bundle's reprojection of each view it used (its poses, the
  arm's estimated poses and kinematic corrections, its camera model; ``ViewStat.reprojected_px``
  of the record), its flagged views the outliers, its convergence the cost curve. Nothing here
  re-estimates a pose for such a result. A pose-level result reprojects through its cameras and
  board poses with the bundle's camera model; one without board poses (read back from
  calibration.yaml) gets them from each view's pose by :func:`calibrate.detect.estimate_pose`,
  averaged. Refined intrinsics (``CameraResult.intrinsics``) replace the dataset's.
- :func:`report_data_from_poses` ``(result, data, truth=None)``: pose level (a
  :class:`calibrate.posedata.PoseData`, no pixels): the AXB = YC residual of every sample.

``truth`` (simulations) is ``{camera: 4x4}``, an object with such a ``cameras`` mapping
(the tests' ``tests.support.synthetic.Truth``) or a :class:`CalibrationResult`; the report then lists every
camera's error against it next to the reported 1-sigma. Without ``truth``, the image-level
report uses the ``true_pose`` of the dataset's simulated cameras (a recording of a simulated rig).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.result import CalibrationResult, inflation_text
from hybrid_handeye.calibrate.solve_record import Convergence, SolveRecord


# ---------------------------------------------------------------- the data a report shows ---------------
@dataclass
class ViewResidual:
    """One camera view: detected corners and the same corners reprojected through the result."""

    camera: str
    sample: int
    group: int
    ids: np.ndarray  # (N,)
    detected_px: np.ndarray  # (N, 2)
    reprojected_px: np.ndarray  # (N, 2)
    outlier: bool = False
    load_image: Callable[[], np.ndarray | None] | None = field(default=None, repr=False)
    detector: str = ""  # the detector that found the board ("" when not known: recorded detections)

    @property
    def errors_px(self) -> np.ndarray:
        return np.linalg.norm(self.detected_px - self.reprojected_px, axis=1)

    @property
    def rms_px(self) -> float:
        e = self.errors_px
        return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


@dataclass
class PoseResidual:
    """One sample of AXB = YC: the rotation (deg) and translation (mm) of (A X B)^-1 (Y C)."""

    sample: int
    group: int
    rotation_deg: float
    translation_mm: float
    outlier: bool = False


@dataclass
class ReportData:
    result: CalibrationResult
    source: str = ""
    views: list[ViewResidual] = field(default_factory=list)
    pose_residuals: list[PoseResidual] = field(default_factory=list)
    samples: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)  # sample -> (group, T_base_tcp)
    board_poses: dict[int, np.ndarray] = field(default_factory=dict)  # group -> T_base_board
    T_tcp_board: np.ndarray | None = None  # board on the tool
    board_size_m: tuple[float, float] | None = None
    image_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    intrinsics: dict[str, tuple] = field(default_factory=dict)  # name -> (K, dist, size, refined, sigma)
    convergence: Convergence = field(default_factory=Convergence)
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    not_seen: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    board_text: str = ""
    primary_detector: str = ""  # the configured detector; a view found by another one needed a fallback
    # the noise levels the solve estimated (calibration.yaml's ``noise``: pixel_px, robot_translation_mm,
    # robot_rotation_deg and their per-tool-axis lists); {} for a solve that estimated none
    noise: dict = field(default_factory=dict)
    # how the arm's kinematic error was handled (calibration.yaml's ``robot_kinematics``); {}: a solve
    # that does not say (the pose-level solvers)
    kinematics: dict = field(default_factory=dict)



# ---------------------------------------------------------------- adapters ------------------------------
def normalize_truth(truth) -> dict[str, np.ndarray]:
    if truth is None:
        return {}
    cams = truth.cameras if hasattr(truth, "cameras") else truth
    out = {}
    for name, v in dict(cams).items():
        M = v if isinstance(v, np.ndarray | list | tuple) else getattr(v, "T", v)  # a CameraResult's .T
        out[str(name)] = np.asarray(M, dtype=float)
    return out



def _intrinsics(result: CalibrationResult, dataset, name: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    base = dataset.intrinsics(name)
    cam = result.cameras.get(name)
    ref = cam.intrinsics if cam is not None else None
    if ref:
        K = np.asarray(ref.get("K", base.K), dtype=float)
        dist = np.asarray(ref.get("dist", base.dist), dtype=float).ravel()
        size = tuple(int(v) for v in ref.get("size", base.size))
        return K, dist, size
    return np.asarray(base.K, float), np.asarray(base.dist, float).ravel(), tuple(base.size)


def _estimate_board_poses(dataset, cams, intr) -> tuple[dict[int, np.ndarray], np.ndarray | None]:
    """T_base_board per group (static board) or T_tcp_board (board on the tool) from each view's
    board pose by the project's pose estimator (:func:`calibrate.detect.estimate_pose`), averaged:
    only for a result whose solver gave no board poses (one read back from calibration.yaml)."""
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.recordings.model import Detection

    per_group: dict[int, list[np.ndarray]] = {}
    on_tool: list[np.ndarray] = []
    wrist_present = any(c.mount == "wrist" for c in cams.values())
    for v in dataset.views:
        if v.camera not in cams:
            continue
        K, dist, _ = intr[v.camera]
        est = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), dataset.board, K, dist)
        if est is None:
            continue
        cam = cams[v.camera]
        T_base_board = (v.T_base_tcp @ cam.T if cam.mount == "wrist" else cam.T) @ est[0]
        if wrist_present:
            per_group.setdefault(int(v.group), []).append(T_base_board)
        else:
            on_tool.append(tf.inv_T(v.T_base_tcp) @ T_base_board)

    def mean(Ts):
        Ts = np.asarray(Ts)
        return tf.make_T(tf.average_rotations(Ts[:, :3, :3]), np.median(Ts[:, :3, 3], axis=0))

    if not wrist_present and on_tool:
        return {}, mean(on_tool)
    return {g: mean(Ts) for g, Ts in per_group.items()}, None


def _loader(dataset, v):
    return (lambda view=v: dataset.load_image(view)) if getattr(dataset, "image_loader", None) else None


def _solver_views(record: SolveRecord, dataset) -> list[ViewResidual] | None:
    """The views as the solver reprojected them (the bundle's own poses, camera model and
    residuals), or None when the record holds no reprojection of this dataset's views."""
    if len(record.views) != len(dataset.views) or not any(s.reprojected_px is not None for s in record.views):
        return None
    out = []
    for v, s in zip(dataset.views, record.views):
        if s.reprojected_px is None:
            continue
        sel = np.asarray(s.corner_index, dtype=int)
        out.append(ViewResidual(
            camera=v.camera, sample=int(v.sample), group=int(v.group), ids=np.asarray(v.corner_ids, dtype=int)[sel],
            detected_px=np.asarray(v.corners_px, dtype=float).reshape(-1, 2)[sel],
            reprojected_px=np.asarray(s.reprojected_px, dtype=float), outlier=s.outlier,
            load_image=_loader(dataset, v), detector=str(getattr(v, "detector", "") or "")))
    return out


def _reprojected_views(dataset, cams, intr, board_poses, T_tcp_board, outliers) -> tuple[list[ViewResidual], int]:
    """Every view reprojected through a pose-level result (its cameras and board poses) with the
    solve's camera model; ``(views, how many had no board pose)``."""
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.calibrate.bundle.camera import project_points

    ids_all, P = object_points(dataset.board)
    obj = np.zeros((int(ids_all.max()) + 1, 3))
    obj[ids_all] = P
    views, skipped = [], 0
    for v in dataset.views:
        cam = cams.get(v.camera)
        if cam is None:
            continue
        if T_tcp_board is not None:
            T_base_board = v.T_base_tcp @ T_tcp_board
        elif int(v.group) in board_poses:
            T_base_board = board_poses[int(v.group)]
        else:
            skipped += 1
            continue
        T_base_cam = v.T_base_tcp @ cam.T if cam.mount == "wrist" else cam.T
        K, dist, _ = intr[v.camera]
        ids = np.asarray(v.corner_ids, dtype=int)
        views.append(ViewResidual(
            camera=v.camera, sample=int(v.sample), group=int(v.group), ids=ids,
            detected_px=np.asarray(v.corners_px, dtype=float).reshape(-1, 2),
            reprojected_px=project_points(tf.inv_T(T_base_cam) @ T_base_board, obj[ids], K, dist),
            outlier=(v.camera, int(v.sample)) in outliers, load_image=_loader(dataset, v),
            detector=str(getattr(v, "detector", "") or "")))
    return views, skipped


def report_data_from_dataset(result: CalibrationResult, dataset, truth=None) -> ReportData:
    """Every view of ``dataset`` as the result has it (see the module docstring)."""
    record = result.record or SolveRecord(solver="")
    cams = {n: c for n, c in result.cameras.items() if n in dataset.cameras}
    intr = {n: _intrinsics(result, dataset, n) for n in cams}
    board_poses, T_tcp_board = dict(record.board_poses), record.T_tcp_board
    warnings: list[str] = []
    views = _solver_views(record, dataset)
    if views is None:
        if not board_poses and T_tcp_board is None:
            board_poses, T_tcp_board = _estimate_board_poses(dataset, cams, intr)
        views, skipped = _reprojected_views(dataset, cams, intr, board_poses, T_tcp_board, record.outlier_views())
        if skipped:
            warnings.append(f"{skipped} views are in groups without a board pose and are not reprojected.")
    spec = dataset.board
    return ReportData(
        result=result, source=str(getattr(dataset, "source", "")), views=views, samples=dict(dataset.samples),
        board_poses=board_poses, T_tcp_board=T_tcp_board,
        board_size_m=(spec.squares[0] * spec.square_length_m, spec.squares[1] * spec.square_length_m),
        image_sizes={n: intr[n][2] for n in intr}, convergence=record.convergence,
        intrinsics={n: (*intr[n], bool(cams[n].intrinsics), (cams[n].intrinsics or {}).get("sigma")) for n in intr},
        truth=normalize_truth(truth) if truth is not None else _rig_truth(dataset),
        not_seen=dict(getattr(dataset, "not_seen", {}) or {}), warnings=warnings, board_text=_board_text(spec),
        primary_detector=str(getattr(dataset, "primary_detector", "") or ""),
        noise=dict(result.extra.get("noise") or {}),
        kinematics=dict(result.extra.get("robot_kinematics") or {}),
    )


def _rig_truth(dataset) -> dict[str, np.ndarray]:
    """A simulated rig's ``true_pose`` per camera (the recording keeps the rig file)."""
    out = {}
    for name, cam in (getattr(dataset, "cameras", None) or {}).items():
        T = getattr(cam, "true_pose", None)
        if T is not None and getattr(cam, "driver", "sim") == "sim":
            out[str(name)] = np.asarray(T, dtype=float)
    return out


def _board_text(spec) -> str:
    s = f"{spec.type}, {spec.squares[0]} x {spec.squares[1]} squares of {spec.square_length_m * 1e3:.1f} mm"
    if spec.type == "charuco":
        s += f", markers {spec.marker_length_m * 1e3:.1f} mm, {spec.dictionary}"
        if spec.legacy_pattern:
            s += ", legacy pattern"
    return s


def report_data_from_poses(result: CalibrationResult, data, truth=None, source: str = "") -> ReportData:
    """Pose-level residuals: for each sample, (A X B)^-1 (Y C) should be the identity."""
    wr = [c for c in result.cameras.values() if c.mount == "wrist"]
    fx = [c for c in result.cameras.values() if c.mount == "fixed"]
    if not wr or not fx:
        raise ValueError("a pose-level report needs a wrist and a fixed camera in the result")
    X, Y = wr[0].T, fx[0].T
    record = result.record or SolveRecord(solver="")
    outliers = set(record.outlier_samples)
    res: list[PoseResidual] = []
    samples: dict[int, tuple[int, np.ndarray]] = {}
    per_group: dict[int, list[np.ndarray]] = {}
    for i in range(len(data)):
        A, B, C, g = data.A[i], data.B[i], data.C[i], int(data.groups[i])
        lhs = A @ X @ B
        rhs = Y @ C
        E = tf.inv_T(lhs) @ rhs
        res.append(PoseResidual(i, g, float(np.degrees(tf.rotation_angle(E[:3, :3]))),
                                float(np.linalg.norm(E[:3, 3]) * 1e3), i in outliers))
        samples[i] = (g, A)
        per_group.setdefault(g, []).append(rhs)
    board_poses = dict(record.board_poses) or {
        g: tf.make_T(tf.average_rotations(np.asarray(Ts)[:, :3, :3]), np.mean(np.asarray(Ts)[:, :3, 3], 0))
        for g, Ts in per_group.items()}
    return ReportData(result=result, source=source, pose_residuals=res, samples=samples, board_poses=board_poses,
                      convergence=record.convergence, truth=normalize_truth(truth))


# ---------------------------------------------------------------- tables --------------------------------
def camera_rows(data: ReportData) -> list[dict]:
    rows = []
    for name, cam in data.result.cameras.items():
        T = np.asarray(cam.T, dtype=float)
        rv = tf.log_so3(T[:3, :3])
        vs = [v for v in data.views if v.camera == name]
        used = [v for v in vs if not v.outlier]
        errs = np.concatenate([v.errors_px for v in used]) if used else np.zeros(0)
        row = {
            "camera": name, "mount": cam.mount, "parent": cam.parent,
            "t_mm": T[:3, 3] * 1e3, "angle_deg": float(np.degrees(np.linalg.norm(rv))),
            "axis": rv / np.linalg.norm(rv) if np.linalg.norm(rv) > 1e-12 else np.array([0.0, 0.0, 1.0]),
            "rpy_deg": np.degrees(_rpy(T[:3, :3])),
            "sigma_rot_deg": cam.sigma_rotation_deg, "sigma_t_mm": cam.sigma_translation_mm,
            "views": len(vs), "outliers": len(vs) - len(used), "corners": int(len(errs)),
            "rms_px": float(np.sqrt(np.mean(errs**2))) if len(errs) else None,
            "median_px": float(np.median(errs)) if len(errs) else None,
            "not_seen": data.not_seen.get(name),
        }
        if name in data.truth:
            row["err_rot_deg"], err_t = tf.pose_error(cam.T_mount, data.truth[name])  # the truth is the mount
            row["err_rot_deg"] = float(np.degrees(row["err_rot_deg"]))
            row["err_t_mm"] = err_t * 1e3
        rows.append(row)
    return rows


def uncertainty_rows(data: ReportData) -> list[dict]:
    """Per camera with an empirical 1-sigma (calibration.yaml's ``sigma_empirical``): the model's
    1-sigma the jackknife is compared with (``sigma_empirical.model_seen``, the part of the model a
    jackknife can see; the whole model's where the solve gave no such part), the jackknife's, their
    ratios (empirical / model), whether they disagree beyond the solve's threshold (the test of
    its disagreement warning) and the reported 1-sigma with its inflation factors
    (``sigma_inflation.<quantity>.factor``, 1: not inflated)."""
    from hybrid_handeye.calibrate.bundle.empirical import DISAGREE

    rows = []
    for name, cam in data.result.cameras.items():
        extra = cam.extra or {}
        emp = extra.get("sigma_empirical")
        if not emp:
            continue
        model = emp.get("model_seen") or extra.get("sigma_model") or {
            "translation_mm": cam.sigma_translation_mm, "rotation_deg": cam.sigma_rotation_deg}
        inflation = {q: float(f.get("factor", 1.0)) for q, f in (extra.get("sigma_inflation") or {}).items()}
        row = {"camera": name, "model_t_mm": model["translation_mm"], "model_rot_deg": model["rotation_deg"],
               "emp_t_mm": float(emp["translation_mm"]), "emp_rot_deg": float(emp["rotation_deg"]),
               "units": int(emp["units"]), "by": str(emp["by"]),
               "reported_t_mm": cam.sigma_translation_mm, "reported_rot_deg": cam.sigma_rotation_deg,
               "inflation": inflation, "inflated": inflation_text(inflation)}
        row["ratio_t"] = row["emp_t_mm"] / row["model_t_mm"] if row["model_t_mm"] else None
        row["ratio_rot"] = row["emp_rot_deg"] / row["model_rot_deg"] if row["model_rot_deg"] else None
        ratios = [r for r in (row["ratio_t"], row["ratio_rot"]) if r is not None]
        row["disagree"] = bool(ratios) and (max(ratios) > DISAGREE or min(ratios) < 1 / DISAGREE)
        rows.append(row)
    return rows


def disagreement_remarks(data: ReportData) -> list[str]:
    """The solve's warnings on the model and the empirical 1-sigma disagreeing (as calibration.yaml
    has them)."""
    return [w for w in data.result.warnings if "the model's 1-sigma" in w and "the empirical one" in w]


def _rpy(R):
    from hybrid_handeye.calibrate.export import rpy_from_matrix

    return rpy_from_matrix(R)


def group_rows(data: ReportData) -> list[dict]:
    groups = sorted({g for g, _ in data.samples.values()} | {v.group for v in data.views}
                    | {p.group for p in data.pose_residuals})
    rows = []
    for g in groups:
        row = {"group": g, "samples": sum(1 for gg, _ in data.samples.values() if gg == g), "per_camera": {}}
        for name in data.result.cameras:
            vs = [v for v in data.views if v.group == g and v.camera == name]
            if not vs:
                continue
            e = np.concatenate([v.errors_px for v in vs if not v.outlier] or [np.zeros(0)])
            row["per_camera"][name] = {
                "views": len(vs), "outliers": sum(v.outlier for v in vs),
                "rms_px": float(np.sqrt(np.mean(e**2))) if len(e) else None,
            }
        pr = [p for p in data.pose_residuals if p.group == g]
        if pr:
            row["pose_rot_deg"] = float(np.sqrt(np.mean([p.rotation_deg**2 for p in pr])))
            row["pose_t_mm"] = float(np.sqrt(np.mean([p.translation_mm**2 for p in pr])))
        if g in data.board_poses:
            row["board_t_mm"] = data.board_poses[g][:3, 3] * 1e3
        rows.append(row)
    return rows


def derived_warnings(data: ReportData) -> list[str]:
    """The report's warnings: the result's (the solve's and calibrate.verdict.result_warnings,
    which calibration.yaml and the terminal have too), then what only the report met (a figure
    it could not draw, views it could not place)."""
    from hybrid_handeye.calibrate.verdict import result_warnings

    out = list(data.result.warnings)
    out += [w for w in result_warnings(data.result) + data.warnings if w not in out]
    return out


# ---------------------------------------------------------------- remarks -------------------------------
WORST_PER_CAMERA = 2  # views drawn per camera (the worst reprojection RMS)
GROUP_RMS_FACTOR = 3.0  # a group this many times the median of the camera's other groups is remarked on
TRUTH_SIGMA_FACTOR = 2.0  # an error against the truth beyond this many sigma is remarked on


def worst_views(data: ReportData, per_camera: int = WORST_PER_CAMERA) -> list[ViewResidual]:
    """Each camera's ``per_camera`` views of the largest reprojection RMS, camera by camera."""
    out = []
    for name in data.result.cameras:
        vs = [v for v in data.views if v.camera == name and np.isfinite(v.rms_px)]
        out += sorted(vs, key=lambda v: -v.rms_px)[:per_camera]
    return out


def group_remarks(data: ReportData) -> list[str]:
    """Groups whose residual stands out from the camera's other groups (a board that moved
    during the group, a bumped camera, a wrong group label)."""
    from hybrid_handeye.recordings.model import group_number

    rows = group_rows(data)
    series = {name: [(r["group"], (r["per_camera"].get(name) or {}).get("rms_px")) for r in rows]
              for name in data.result.cameras}
    unit = {name: "px" for name in series}
    if data.pose_residuals:
        series["AXB = YC"] = [(r["group"], r.get("pose_t_mm")) for r in rows]
        unit["AXB = YC"] = "mm"
    out = []
    for name, vals in series.items():
        vals = [(g, v) for g, v in vals if v is not None]
        for g, v in vals:
            others = [w for h, w in vals if h != g]
            ref = float(np.median(others)) if others else 0.0
            if ref > 0 and v >= GROUP_RMS_FACTOR * ref:
                what = f"camera '{name}'" if unit[name] == "px" else "the AXB = YC residual"
                out.append(f"group {group_number(g)}: {what} has an RMS of {v:.3f} {unit[name]}, {v / ref:.1f}x "
                           f"the median of the other groups ({ref:.3f} {unit[name]}). Did the board or the camera "
                           "move during that group, or is a sample labelled with the wrong group?")
    return out


def truth_remarks(data: ReportData) -> list[str]:
    """Errors against a known truth beyond TRUTH_SIGMA_FACTOR times the reported 1-sigma."""
    out = []
    for r in camera_rows(data):
        for key, sig, what, unit in (("err_rot_deg", "sigma_rot_deg", "rotation", "deg"),
                                     ("err_t_mm", "sigma_t_mm", "translation", "mm")):
            err, sigma = r.get(key), r.get(sig)
            if err is None or not sigma or sigma <= 0 or err <= TRUTH_SIGMA_FACTOR * sigma:
                continue
            out.append(f"camera '{r['camera']}': the {what} error against the truth ({err:.4g} {unit}) is "
                       f"{err / sigma:.1f} x its 1-sigma ({sigma:.4g} {unit}). Beyond {TRUTH_SIGMA_FACTOR:g} sigma "
                       "is rare by chance alone: the 1-sigma is likely optimistic here "
                       "(correlated corner noise, a model error such as the board's flatness or the intrinsics), "
                       "so read it as a lower bound.")
    return out


def fallback_views(data: ReportData) -> list[ViewResidual]:
    """Views the configured detector did not find, found by a fallback detector."""
    if not data.primary_detector:
        return []
    return [v for v in data.views if v.detector and v.detector != data.primary_detector]

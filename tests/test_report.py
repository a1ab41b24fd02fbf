"""The calibration report: sections, valid figures, numbers that match the data they summarise."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate import report, report_data, report_html
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.posedata import PoseData
from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult
from hybrid_handeye.calibrate.solve_record import Convergence, SolveRecord, ViewStat
from hybrid_handeye.calibrate.solvers.solution import PoseSolution, to_result
from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics, CameraSpec

SPEC = BoardSpec(type="charuco", squares=(7, 5), square_length_m=0.04, marker_length_m=0.03)
INTR = CameraIntrinsics(size=(640, 480), K=np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]),
                        dist=np.array([-0.05, 0.01, 0, 0, 0]))


# A dataset with the interface calibrate.dataset.Dataset has (the report duck-types it).
@dataclass
class View:
    camera: str
    group: int
    sample: int
    T_base_tcp: np.ndarray
    corner_ids: np.ndarray
    corners_px: np.ndarray


@dataclass
class Dataset:
    board: BoardSpec
    cameras: dict
    views: list
    samples: dict
    source: str = "synthetic"
    not_seen: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    image_loader: object = None

    def intrinsics(self, camera):
        return self.cameras[camera].intrinsics

    def load_image(self, view):
        return self.image_loader(view) if self.image_loader else None


def _look_at(eye, target, up=(1.0, 0, 0)):
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    return tf.make_T(np.column_stack([x, np.cross(z, x), z]), eye)


def _project(T_cam_board, ids, P):
    rvec = cv2.Rodrigues(T_cam_board[:3, :3])[0]
    uv, _ = cv2.projectPoints(P[ids], rvec, T_cam_board[:3, 3], INTR.K, INTR.dist)
    return uv.reshape(-1, 2)


def _scene(seed=0, noise=0.2, bad=(("wrist", 5),)):
    """Wrist + fixed camera, 2 groups x 5 samples; ``bad`` views get a 6 px shift."""
    rng = np.random.default_rng(seed)
    ids, P = object_points(SPEC)
    centre = P.mean(axis=0)
    X = tf.make_T(tf.exp_so3([0.02, -0.03, 0.1]), [0.03, -0.05, 0.04])
    Y = _look_at(np.array([0.9, 0.4, 0.7]), [0.55, 0, 0], up=(0, 0, 1.0))
    truth = {"wrist": X, "fixed": Y}
    boards, samples, views = {}, {}, []
    s = 0
    for g in range(2):
        Rb = tf.exp_so3([np.pi, 0, 0]) @ tf.exp_so3([0, 0, 0.3 * g])
        boards[g] = tf.make_T(Rb, np.array([0.55, -0.05 + 0.1 * g, 0.0]) - Rb @ centre)
        c = tf.transform_points(boards[g], centre[None])[0]
        for _ in range(5):
            T_base_cam = _look_at(c + np.r_[rng.uniform(-0.1, 0.1, 2), 0.45], c)
            A = T_base_cam @ tf.inv_T(X)
            samples[s] = (g, A)
            for name, T_cam_board in (("wrist", tf.inv_T(T_base_cam) @ boards[g]), ("fixed", tf.inv_T(Y) @ boards[g])):
                uv = _project(T_cam_board, ids, P) + rng.normal(0, noise, (len(ids), 2))
                if (name, s) in bad:
                    uv += 6.0
                views.append(View(name, g, s, A, ids.copy(), uv))
            s += 1
    cams = {"wrist": CameraSpec("wrist", "wrist", intrinsics=INTR),
            "fixed": CameraSpec("fixed", "fixed", intrinsics=INTR)}
    return Dataset(SPEC, cams, views, samples), truth, boards


def _result(truth, boards=None, outliers=(), perturb=0.0, rng=None):
    rng = rng or np.random.default_rng(1)
    cams = {}
    for name, T in truth.items():
        Tp = tf.exp_se3(rng.normal(0, perturb, 6)) @ T if perturb else T.copy()
        c = CameraResult(name, "wrist" if name == "wrist" else "fixed", Tp)
        c.set_sigma_from_covariance(np.diag([1e-8] * 3 + [1e-7] * 3))
        cams[name] = c
    # the flagged views (group: five samples per group in _scene) and a cost curve, as a solver hands them over
    record = SolveRecord(solver="test", board_poses=dict(boards or {}),
                         views=tuple(ViewStat(c, s, s // 5, 24, None, outlier=True) for c, s in outliers),
                         convergence=Convergence(costs=(100.0, 10.0, 1.5, 1.2, 1.19)))
    return CalibrationResult(cameras=cams, method="image", samples_used=10, warnings=["example warning"],
                             record=record)


def _svgs_ok(folder):
    """Every chart is a well-formed SVG document of a readable size that draws something."""
    import xml.etree.ElementTree as ET

    files = sorted(folder.glob("*.svg"))
    for f in files:
        root = ET.fromstring(f.read_text(encoding="utf-8"))
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        assert float(root.get("width")) > 200 and float(root.get("height")) > 200
        drawn = [e for e in root.iter() if e.tag.split("}")[1] in ("polyline", "circle", "rect", "line")]
        assert len(drawn) > 5, f.name
    return {f.name for f in files}


def _jpgs_ok(folder):
    files = sorted(folder.glob("*.jpg"))
    for f in files:
        data = f.read_bytes()
        assert data[:3] == b"\xff\xd8\xff"
        assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) is not None
    return {f.name for f in files}


def test_image_level_report_sections_figures_and_numbers(tmp_path):
    ds, truth, boards = _scene()
    res = _result(truth, boards, outliers=[("wrist", 5)])
    path = report.write_report(res, ds, tmp_path, truth=truth)
    assert path == tmp_path / "report.html"
    names = _svgs_ok(tmp_path / report_html.REPORT_FILES)
    assert {"residuals_per_view.svg", "residual_distribution.svg", "groups.svg", "convergence.svg",
            "rig.svg"} <= names
    views = _jpgs_ok(tmp_path / report_html.REPORT_FILES)
    assert views == {f"worst_view_{k}.jpg" for k in range(1, 5)}
    page = path.read_text()
    for sec in ("cameras", "truth", "warnings", "outliers", "residuals", "worst", "groups", "convergence", "rig",
                "files"):
        assert f"id='{sec}'" in page
    # self-contained: every figure embedded (the charts inline, drawn by the browser)
    assert page.count("<svg xmlns=") == len(names)
    assert page.count("data:image/jpeg;base64,") == len(views)
    md = (tmp_path / "report.md").read_text()
    for f in names | views:
        assert f"{report_html.REPORT_FILES}/{f}" in md
    assert "example warning" in md and (tmp_path / "ros2_static_tf.sh").exists()
    # Result = truth: the reprojection RMS is the pixel noise (0.2 px per axis -> 0.28 px), the bad view excluded.
    rows = {r["camera"]: r for r in report_data.camera_rows(report_data.report_data_from_dataset(res, ds, truth))}
    for r in rows.values():
        assert 0.2 < r["rms_px"] < 0.36
        assert r["err_rot_deg"] < 1e-9 and r["err_t_mm"] < 1e-9
    assert rows["wrist"]["outliers"] == 1 and rows["fixed"]["outliers"] == 0
    # the worst view drawn first is the corrupted one; the outlier table lists it
    assert re.search(r"wrist, sample 5, group 2: RMS 8\.\d+ px over 24 corners \(outlier\)", md)
    assert "| wrist | 5 | 2 |" in md  # groups are shown from 1, as acquire counts them
    assert "| fixed | given | 640 x 480 | 600.00 | 600.00 | 320.00 | 240.00 | [-0.05, 0.01, 0, 0, 0] |" in md


def test_errors_against_truth_are_the_true_errors(tmp_path):
    ds, truth, boards = _scene(bad=())
    res = _result(truth, boards, perturb=1e-3)
    data = report_data.report_data_from_dataset(res, ds, truth)
    md = report_html._markdown(data, [], [])
    for name, T in truth.items():
        rot, t = tf.pose_error(res.T(name), T)
        assert rot > 1e-4 and t > 1e-4
        assert f"| {name} | {np.degrees(rot):.4f} | " in md
        assert f" | {t * 1e3:.3f} | " in md
    # refined intrinsics replace the dataset's in the reprojection and are listed with their sigma
    res.cameras["fixed"].intrinsics = {"size": [640, 480], "K": [[610.0, 0, 320], [0, 610, 240], [0, 0, 1]],
                                       "dist": [-0.05, 0.01, 0, 0, 0], "sigma": {"fx": 0.5, "fy": 0.25}}
    d2 = report_data.report_data_from_dataset(res, ds, truth)
    md2 = report_html._markdown(d2, [], [])
    assert "| fixed | refined | 640 x 480 | 610.00 +- 0.50 | 610.00 +- 0.25 | 320.00 |" in md2
    moved = [v.reprojected_px - w.reprojected_px for v, w in zip(d2.views, data.views) if v.camera == "fixed"]
    assert np.mean(np.abs(np.concatenate(moved))) > 0.1 and not any(
        np.any(v.reprojected_px != w.reprojected_px) for v, w in zip(d2.views, data.views) if v.camera == "wrist")
    # a perturbed result reprojects worse than the truth
    rms = {r["camera"]: r["rms_px"] for r in report_data.camera_rows(data)}
    assert max(rms.values()) > 0.5


def test_the_pose_solvers_board_poses_reach_the_report_by_group_label(tmp_path):
    ds, truth, boards = _scene(bad=())
    labels = sorted(boards)
    sol = PoseSolution(X=truth["wrist"], Y=truth["fixed"], method="auto",
                       T_base_board=np.array([boards[g] for g in labels]), group_labels=np.array(labels))
    res = to_result(sol)
    assert set(res.extra["board_poses"]) == {f"group_{g}" for g in labels}  # calibration.yaml's form
    data = report_data.report_data_from_dataset(res, ds)
    assert set(data.board_poses) == set(boards)
    np.testing.assert_allclose(data.board_poses[1], boards[1])
    assert all(r["rms_px"] < 0.36 for r in report_data.camera_rows(data))  # reprojected through those poses


def test_board_poses_estimated_when_the_result_lacks_them(tmp_path):
    ds, truth, boards = _scene(bad=())
    data = report_data.report_data_from_dataset(_result(truth), ds)
    for g, T in boards.items():
        rot, t = tf.pose_error(data.board_poses[g], T)
        assert np.degrees(rot) < 0.1 and t < 1e-3
    assert all(r["rms_px"] < 0.4 for r in report_data.camera_rows(data))


def test_worst_view_drawn_on_stored_image(tmp_path):
    ds, truth, boards = _scene()
    ds.image_loader = lambda v: np.full((480, 640), 90, np.uint8)
    report.write_report(_result(truth, boards), ds, tmp_path, exports=False)
    img = cv2.imread(str(tmp_path / report_html.REPORT_FILES / "worst_view_1.jpg"))
    assert img.shape == (480, 640, 3)
    assert abs(np.median(img) - 90) <= 2  # drawn over the stored image, not the blank canvas (235)
    assert not (tmp_path / "calibration.json").exists()


def test_board_on_tool_fixed_only(tmp_path):
    rng = np.random.default_rng(3)
    ids, P = object_points(SPEC)
    Y = _look_at(np.array([1.0, 0.5, 0.6]), [0.45, 0, 0.35], up=(0, 0, 1.0))
    Z = tf.make_T(tf.exp_so3([0.1, 0, 0.2]), [0, 0, 0.1])
    samples, views = {}, []
    for s in range(6):
        T_cam_board = tf.make_T(tf.exp_so3(rng.normal(0, 0.2, 3)) @ tf.exp_so3([0, np.pi, 0]) @ tf.exp_so3([0, 0, 0]),
                                [0, 0, 0.6])
        T_cam_board[:3, 3] -= T_cam_board[:3, :3] @ P.mean(axis=0)
        if T_cam_board[2, 2] > 0:
            T_cam_board = tf.make_T(tf.exp_so3(rng.normal(0, 0.2, 3)), [0, 0, 0.6])
            T_cam_board[:3, 3] -= T_cam_board[:3, :3] @ P.mean(axis=0)
        A = Y @ T_cam_board @ tf.inv_T(Z)
        samples[s] = (0, A)
        views.append(View("fixed", 0, s, A, ids, _project(T_cam_board, ids, P)))
    ds = Dataset(SPEC, {"fixed": CameraSpec("fixed", "fixed", intrinsics=INTR)}, views, samples)
    res = CalibrationResult({"fixed": CameraResult("fixed", "fixed", Y)}, "image", 6)
    data = report_data.report_data_from_dataset(res, ds)
    np.testing.assert_allclose(data.T_tcp_board, Z, atol=1e-6)
    res.record = SolveRecord(solver="test", T_tcp_board=Z)
    report.write_report(res, ds, tmp_path)
    rows = report_data.camera_rows(report_data.report_data_from_dataset(res, ds))
    assert rows[0]["rms_px"] < 1e-6
    assert "no 1-sigma" in (tmp_path / "report.md").read_text()


def test_pose_level_report(tmp_path):
    rng = np.random.default_rng(4)
    X = tf.make_T(tf.exp_so3([0.1, 0.2, 0.3]), [0.0, 0.02, 0.05])
    Y = tf.make_T(tf.exp_so3([1.0, -0.5, 0.2]), [-0.1, -0.3, 0.1])
    A, B, C, groups = [], [], [], []
    for g in range(3):
        Tb = tf.make_T(tf.exp_so3(rng.normal(0, 0.3, 3)), [0.5, 0.1 * g, 0])
        for _ in range(5):
            Ai = tf.exp_se3(np.r_[rng.normal(0, 0.2, 3) + [0.4, 0, 0.4], rng.normal(0, 0.5, 3)])
            A.append(Ai)
            B.append(tf.inv_T(Ai @ X) @ Tb)
            C.append(tf.inv_T(Y) @ Tb)
            groups.append(g)
    C[7] = tf.make_T(t=[0.002, 0, 0]) @ C[7]  # one sample 2 mm off
    data = PoseData(np.array(A), np.array(B), np.array(C), np.array(groups))
    # what a pose-level solver hands over, through calibrate.solvers.to_result
    sol = PoseSolution(X=X, Y=Y, method="closed-form", outliers=[7], samples_used=15,
                       iterations=[{"iteration": 1, "cost": 9.0}, {"iteration": 2, "cost": 2.0}],
                       T_base_board=np.eye(4)[None], group_labels=np.array([1]))
    res = to_result(sol)
    path = report.write_pose_report(res, data, tmp_path, truth={"wrist": X, "fixed": Y}, source="poses.csv")
    names = _svgs_ok(tmp_path / report_html.REPORT_FILES)
    assert {"pose_residuals.svg", "groups.svg", "rig.svg", "convergence.svg"} <= names
    assert not list((tmp_path / report_html.REPORT_FILES).glob("worst_view*"))
    rd = report_data.report_data_from_poses(res, data)
    t = np.array([p.translation_mm for p in rd.pose_residuals])
    assert t[7] == pytest.approx(2.0, abs=1e-6) and np.all(np.delete(t, 7) < 1e-6)
    assert rd.convergence.costs == (9.0, 2.0) and list(rd.board_poses) == [1]
    page = path.read_text()
    assert "poses.csv" in page and "id='truth'" in page and "(pose)" in page
    assert "reproj. RMS" not in page and "reproj. RMS (px)" in report_html.CAMERA_HEADER


def test_simulated_rig_true_pose_is_the_default_truth(tmp_path):
    from dataclasses import replace

    ds, truth, boards = _scene(bad=())
    ds.cameras = {n: replace(c, true_pose=truth[n]) for n, c in ds.cameras.items()}
    res = _result(truth, boards, perturb=1e-3)
    data = report_data.report_data_from_dataset(res, ds)
    assert set(data.truth) == {"wrist", "fixed"}
    rows = {r["camera"]: r for r in report_data.camera_rows(data)}
    for n in truth:
        rot, t = tf.pose_error(res.T(n), truth[n])
        assert rows[n]["err_t_mm"] == pytest.approx(t * 1e3)
        assert rows[n]["err_rot_deg"] == pytest.approx(np.degrees(rot))
    # a real camera's true_pose (there is none) is not taken as truth
    ds.cameras = {n: replace(c, driver="opencv") for n, c in ds.cameras.items()}
    assert report_data.report_data_from_dataset(res, ds).truth == {}


def test_a_failing_figure_costs_the_figure_not_the_report(tmp_path, monkeypatch):
    from hybrid_handeye.calibrate import report_figures

    def broken(data):
        raise ValueError("no 3D today")

    monkeypatch.setattr(report_figures, "rig", broken)
    ds, truth, boards = _scene(bad=())
    ds.image_loader = lambda v: (_ for _ in ()).throw(OSError("image gone"))  # unreadable stored images
    path = report.write_report(_result(truth, boards), ds, tmp_path, exports=False)
    md = (tmp_path / "report.md").read_text()
    assert "report figure rig.svg could not be drawn (ValueError: no 3D today)" in md
    assert "id='rig'" not in path.read_text()
    assert (tmp_path / report_html.REPORT_FILES / "worst_view_1.jpg").exists()  # drawn on a blank canvas


def test_worst_views_are_drawn_per_camera(tmp_path):
    """Every bad view is the wrist camera's: the fixed camera's worst views are shown too."""
    ds, truth, boards = _scene(bad=(("wrist", 1), ("wrist", 2), ("wrist", 3), ("wrist", 6)))
    data = report_data.report_data_from_dataset(_result(truth, boards), ds, truth)
    worst = report_data.worst_views(data)
    assert [v.camera for v in worst] == ["wrist", "wrist", "fixed", "fixed"]
    assert {v.sample for v in worst[:2]} <= {1, 2, 3, 6}
    fixed = sorted((v for v in data.views if v.camera == "fixed"), key=lambda v: -v.rms_px)
    assert [v.sample for v in worst[2:]] == [v.sample for v in fixed[:2]]


def test_error_lines_of_sub_pixel_residuals_are_scaled_to_be_seen():
    from hybrid_handeye.calibrate import report_figures as figs

    errors = np.full(24, 0.12)
    mag = figs.error_magnification(errors, 960)
    assert 0.12 * mag >= 20  # at least 20 px long on a 960 px drawing (x20 drew 2.4 px)
    assert mag <= 0.06 * 960 / 0.12 + 1e-9 and mag == figs._nice(mag)  # 1, 2 or 5 x 10^k
    assert figs.error_magnification(np.full(5, 30.0), 960) == 1.0  # large errors: drawn as they are


def test_a_group_far_worse_than_the_others_is_remarked_on():
    ds, truth, boards = _scene(bad=())
    for v in ds.views:  # group 2 of the fixed camera: 4x the noise of group 1
        if v.camera == "fixed" and v.group == 1:
            v.corners_px = v.corners_px + np.random.default_rng(v.sample).normal(0, 0.8, v.corners_px.shape)
    data = report_data.report_data_from_dataset(_result(truth, boards), ds, truth)
    remarks = report_data.group_remarks(data)
    assert len(remarks) == 1 and remarks[0].startswith("group 2: camera 'fixed' has an RMS of"), remarks
    sec = next(x for x in report_html.sections(data, [], []) if x.key == "groups")
    assert sec.items == tuple(remarks)
    clean = report_data.report_data_from_dataset(_result(truth, boards), _scene(bad=())[0], truth)
    assert report_data.group_remarks(clean) == []


def test_an_error_beyond_two_sigma_against_the_truth_is_commented():
    ds, truth, boards = _scene(bad=())
    res = _result(truth, boards)
    T = res.cameras["fixed"].T.copy()
    sigma_mm = res.cameras["fixed"].sigma_translation_mm
    T[:3, 3] += np.array([1.0, 0, 0]) * 2.2 * sigma_mm * 1e-3  # 2.2 sigma off in translation
    res.cameras["fixed"].T = T
    data = report_data.report_data_from_dataset(res, ds, truth)
    remarks = report_data.truth_remarks(data)
    assert len(remarks) == 1 and "camera 'fixed': the translation error" in remarks[0]
    assert "2.2 x its 1-sigma" in remarks[0]
    sec = next(x for x in report_html.sections(data, [], []) if x.key == "truth")
    assert sec.items == tuple(remarks)
    assert report_data.truth_remarks(report_data.report_data_from_dataset(_result(truth, boards), ds, truth)) == []


def test_convergence_points_end_at_the_iteration_count_and_ticks_are_plain():
    from hybrid_handeye.calibrate import report_figures as figs

    costs = [300.0, 298.0, 297.6, 297.5, 297.7, 297.55, 297.5]  # two rounds: 3 and 2 accepted steps
    x, c, starts = figs.convergence_points(costs, (3, 2))
    assert list(x) == [0, 1, 2, 3, 3, 4, 5] and starts == [3.0] and len(c) == 7
    import xml.etree.ElementTree as ET

    svg = ET.fromstring(figs.convergence(costs, (3, 2)))
    texts = [t.text for t in svg.iter("{http://www.w3.org/2000/svg}text")]
    numbers = [t for t in texts if t and t.replace(".", "").replace("-", "").isdigit()]
    assert numbers and not any("e+" in t or "^" in t or "\u00d7" in t for t in texts), texts  # plain numbers
    # the iteration axis (labels below the axes: larger y) ticks at integers only
    ys = {float(t.get("y")) for t in svg.iter("{http://www.w3.org/2000/svg}text")}
    bottom = [t.text for t in svg.iter("{http://www.w3.org/2000/svg}text")
              if float(t.get("y")) == max(y for y in ys if y < max(ys))]
    assert bottom and all(float(t).is_integer() for t in bottom), bottom
    dashed = [e for e in svg.iter("{http://www.w3.org/2000/svg}line") if e.get("stroke-dasharray")]
    assert len(dashed) == 1  # the second round's start
    # a record whose rounds do not add up falls back to one point per cost
    assert list(figs.convergence_points(costs, (9,))[0]) == list(range(7))


def test_views_found_by_a_fallback_detector_are_listed():
    ds, truth, boards = _scene(bad=())
    ds.primary_detector = "CharucoDetector"
    for v in ds.views:
        v.detector = "CharucoDetector (legacy pattern)" if (v.camera, v.sample) == ("wrist", 7) else "CharucoDetector"
    data = report_data.report_data_from_dataset(_result(truth, boards), ds, truth)
    assert [(v.camera, v.sample) for v in report_data.fallback_views(data)] == [("wrist", 7)]
    md = report_html._markdown(data, [], [])
    assert "## Views found by a fallback detector" in md
    assert "| wrist | 7 | 2 | CharucoDetector (legacy pattern) |" in md

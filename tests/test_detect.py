"""Board detection and PnP on images rendered by warping the board image with a known homography."""

import re

import cv2
import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.board import make_board, object_points
from hybrid_handeye.calibrate.detect import detect_board, detect_views, estimate_pose, sharpness
from hybrid_handeye.recordings.model import Detection
from hybrid_handeye.recordings.rig import BoardSpec

from tests.support.synthetic import board_texture

K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
PX = 40  # board-image pixels per square


def render(spec: BoardSpec, T_cam_board: np.ndarray, size=(640, 480), blur=0.0) -> np.ndarray:
    """Pinhole view of the flat board: image = H(board image), H = K [r1 r2 t] M."""
    texture, s, margin = board_texture(spec, px_per_square=PX)
    # board-image pixel centre u -> metres (u + 0.5 - margin) * s
    M = np.array([[s, 0, (0.5 - margin) * s], [0, s, (0.5 - margin) * s], [0, 0, 1]])
    H = K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ M
    img = cv2.warpPerspective(texture, H, size, flags=cv2.INTER_AREA, borderValue=255)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return img


def pose(rx=0.2, ry=-0.15, rz=0.1, t=(-0.13, -0.09, 0.5)):
    return tf.make_T(tf.exp_so3(np.array([rx, ry, rz])), np.array(t))


SPECS = [
    BoardSpec(type="charuco", squares=(7, 5), square_length_m=0.04, marker_length_m=0.03),
    BoardSpec(type="charuco", squares=(6, 4), square_length_m=0.04, marker_length_m=0.03,
              dictionary="DICT_4X4_50", legacy_pattern=True),
    BoardSpec(type="chessboard", squares=(8, 5), square_length_m=0.03),
]


def test_object_points_match_opencv_board():
    spec = SPECS[0]
    ids, pts = object_points(spec)
    np.testing.assert_allclose(pts, make_board(spec).getChessboardCorners(), atol=1e-9)
    assert ids.tolist() == list(range(24))
    np.testing.assert_allclose(pts[0], [0.04, 0.04, 0])
    np.testing.assert_allclose(pts[1], [0.08, 0.04, 0])  # x right
    np.testing.assert_allclose(pts[6], [0.04, 0.08, 0])  # y down


@pytest.mark.parametrize("spec", SPECS, ids=["charuco", "charuco-legacy", "chessboard"])
def test_detect_and_pose_on_warped_board(spec):
    T = pose()
    img = render(spec, T)
    det = detect_board(img, spec)
    assert isinstance(det, Detection)
    n = spec.inner_corners[0] * spec.inner_corners[1]
    assert det.count == n
    ids, pts = object_points(spec)
    P = tf.transform_points(T, pts[det.corner_ids])
    uv = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    err = np.linalg.norm(uv - det.corners_px, axis=1)
    assert np.median(err) < 0.15 and err.max() < 0.5
    T_est, rms = estimate_pose(det, spec, K, np.zeros(5))
    r_err, t_err = tf.pose_error(T_est, T)
    assert rms < 0.3
    assert np.degrees(r_err) < 0.2 and t_err < 1e-3


def test_wrong_legacy_setting_is_found_by_the_legacy_fallback_with_a_warning():
    """Markers but no corners with the rig's legacy_pattern: the other layout is tried, its corners
    are the board's (against the true projection), and the warning names the rig-file key."""
    from hybrid_handeye.calibrate.detect import BoardDetector, detection_warnings

    spec = SPECS[1]
    T = pose()
    img = render(spec, T)
    wrong = BoardSpec(type="charuco", squares=spec.squares, square_length_m=0.04, marker_length_m=0.03,
                      dictionary="DICT_4X4_50", legacy_pattern=False)
    det = detect_board(img, wrong, {"fallbacks": False})
    assert det is None or det.count == 0
    detector = BoardDetector(wrong)
    det = detector(img)
    assert det is not None and det.count == 15 and "legacy pattern True" in det.detector
    _, pts = object_points(wrong)
    P = tf.transform_points(T, pts[det.corner_ids])
    uv = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    assert np.linalg.norm(uv - det.corners_px, axis=1).max() < 0.5
    said = detection_warnings([det, None], detector, "camera 'cam'")
    assert len(said) == 2 and "board.legacy_pattern: true" in said[1], said
    assert detection_warnings([detect_board(img, spec)], BoardDetector(spec), "x") == []


def test_not_seen_and_degenerate_pose():
    spec = SPECS[0]
    assert detect_board(np.full((240, 320), 200, np.uint8), spec) is None
    assert estimate_pose(None, spec, K, None) is None
    few = Detection(corner_ids=np.array([0, 1, 2]), corners_px=np.zeros((3, 2)))
    assert estimate_pose(few, spec, K, None) is None
    line = Detection(corner_ids=np.array([0, 1, 2, 3, 4]), corners_px=np.random.rand(5, 2) * 100)
    assert estimate_pose(line, spec, K, None) is None  # one row of corners: collinear


def test_bad_detector_setting_and_dictionary():
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    with pytest.raises(CalibrationInputError, match="adaptiveThreshWinSizeMaxx"):
        detect_board(np.zeros((10, 10), np.uint8), SPECS[0], {"adaptiveThreshWinSizeMaxx": 3})
    with pytest.raises(CalibrationInputError, match="DICT_9X9"):
        make_board(BoardSpec(dictionary="DICT_9X9_1"))


def test_sharpness_drops_with_blur():
    spec = SPECS[0]
    assert sharpness(render(spec, pose(), blur=3.0)) < 0.5 * sharpness(render(spec, pose()))


def test_detect_views_parallel_matches_serial():
    spec = SPECS[0]
    imgs = [render(spec, pose(rz=0.1 * k, t=(-0.13 + 0.01 * k, -0.09, 0.5))) for k in range(4)]
    imgs.append(np.full((480, 640), 128, np.uint8))
    encoded = [cv2.imencode(".png", im)[1].tobytes() for im in imgs]
    serial = detect_views(imgs, spec, workers=1)
    para = detect_views(encoded, spec, workers=2)
    assert serial[-1] is None and para[-1] is None
    for a, b in zip(serial[:-1], para[:-1]):
        assert a.count == b.count == 24
        np.testing.assert_allclose(a.corners_px, b.corners_px, atol=1e-6)


def test_margin_bounded_refinement_removes_close_view_bias():
    """A close, tilted view: OpenCV's own ChArUco refinement window reaches the markers."""
    from hybrid_handeye.calibrate.bundle import project_points
    from hybrid_handeye.recordings.rig import CameraIntrinsics

    from tests.support.synthetic import render_view

    spec = BoardSpec(squares=(9, 7), square_length_m=0.03, marker_length_m=0.022)
    intr = CameraIntrinsics((960, 720), np.array([[850.0, 0, 478], [0, 851.0, 362], [0, 0, 1]]), np.zeros(5))
    T = tf.make_T(tf.exp_so3(np.array([0.3, 0.25, 1.4])), [0.02, -0.08, 0.34])
    img = render_view(spec, T, intr)
    _, pts = object_points(spec)
    err = {}
    for setting in ("auto", 0):
        det = detect_board(img, spec, {"refine_window": setting})
        assert det.count >= 20
        uv = project_points(T, pts[det.corner_ids], intr.K, intr.dist)
        err[setting] = np.median(np.linalg.norm(uv - det.corners_px, axis=1))
    assert err["auto"] < 0.1
    assert err["auto"] < 0.5 * err[0], err


@pytest.mark.parametrize("roll", [0.0, 1.2, np.pi, -2.0])
def test_chessboard_numbering_follows_the_board_at_any_roll(roll):
    """7 x 4 inner corners (8 + 5 squares: odd, so the pattern shows its orientation)."""
    spec = SPECS[2]
    T = tf.make_T(tf.exp_so3(np.array([0, 0, roll])) @ tf.exp_so3(np.array([0.15, -0.1, 0])), [0, 0, 0.55])
    T[:3, 3] -= T[:3, :3] @ object_points(spec)[1].mean(axis=0)
    det = detect_board(render(spec, T), spec)
    assert det is not None and det.count == 28
    _, pts = object_points(spec)
    P = tf.transform_points(T, pts[det.corner_ids])
    uv = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    assert np.max(np.linalg.norm(uv - det.corners_px, axis=1)) < 0.5


@pytest.mark.parametrize("printed, configured, says", [
    (SPECS[1], dict(legacy_pattern=False), r"legacy_pattern: true"),
    (BoardSpec(squares=(8, 6), square_length_m=0.04, marker_length_m=0.03), dict(legacy_pattern=True),
     r"legacy_pattern: false"),
    (SPECS[0], dict(dictionary="DICT_4X4_50"), r"markers of DICT_5X5_\d+ were"),
    (SPECS[0], dict(squares=(8, 5)), r"markers of DICT_5X5_100 were found but no chessboard corners.*board\.squares"),
    (SPECS[0], dict(type="chessboard"), r"set board\.type to charuco"),
], ids=["legacy-missing", "legacy-extra", "dictionary", "squares", "type"])
def test_diagnosis_names_the_wrong_board_setting(printed, configured, says):
    """All markers found but no corners (legacy pattern, squares), no markers (dictionary)."""
    import dataclasses

    from hybrid_handeye.calibrate.detect import diagnose_board

    img = render(printed, pose())
    wrong = dataclasses.replace(printed, **configured)
    det = detect_board(img, wrong, {"fallbacks": False})
    assert det is None or det.count < 4
    assert re.search(says, diagnose_board([img], wrong)), diagnose_board([img], wrong)
    assert diagnose_board([np.full((240, 320), 200, np.uint8)], printed) == ""  # nothing to recognise


@pytest.mark.parametrize("setting, says", [
    ({"minMarkers": -3}, r"refused the detector settings \(minMarkers=-3\)"),
    ({"adaptiveThreshWinSizeMin": 1}, r"adaptiveThreshWinSizeMin=1"),
    ({"cornerRefinementMethod": "NO_SUCH_CONSTANT"}, r"name of an OpenCV constant"),
    ({"refine_window": "wide"}, r"refine_window='wide'"),
])
def test_detector_settings_opencv_rejects_are_user_errors(setting, says):
    """OpenCV asserts on some settings only while detecting: found up front, not mid-run as cv2.error."""
    from hybrid_handeye.calibrate.detect import BoardDetector
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    with pytest.raises(CalibrationInputError, match=says):
        BoardDetector(SPECS[0], setting)


def test_detector_setting_by_opencv_constant_name():
    img = render(SPECS[0], pose())
    det = detect_board(img, SPECS[0], {"cornerRefinementMethod": "CORNER_REFINE_SUBPIX", "minMarkers": 1})
    assert det is not None and det.count == 24


def test_charuco_refinement_keeps_opencv_corners_where_they_were_right():
    """Distant boards (OpenCV's window stays clear of the markers): corners exactly as OpenCV
    refined them. Closer, tilted boards: never worse than OpenCV's, and clearly better close up."""
    from hybrid_handeye.calibrate.bundle import project_points
    from hybrid_handeye.recordings.rig import CameraIntrinsics

    from tests.support.synthetic import board_texture, render_view

    spec = BoardSpec(squares=(9, 7), square_length_m=0.03, marker_length_m=0.022)
    intr = CameraIntrinsics((960, 720), np.array([[850.0, 0, 478], [0, 851.0, 362], [0, 0, 1]]),
                            np.array([-0.1, 0.05, 0, 0, 0]))
    _, pts = object_points(spec)
    tex = board_texture(spec)
    rng = np.random.default_rng(4)
    errs = {}
    for dist, tilt in [(1.0, 0.0), (1.1, 0.5), (0.6, 0.0), (0.6, 0.6), (0.35, 0.3), (0.3, 0.7)]:
        T = tf.make_T(tf.exp_so3(np.array([tilt, 0.1, 0.3])), [0.0, 0.0, dist])
        T[:3, 3] -= T[:3, :3] @ pts.mean(axis=0)
        img = render_view(spec, T, intr, texture=tex, blur_px=0.8, noise_grey=2.0, rng=rng)
        ours, raw = detect_board(img, spec), detect_board(img, spec, {"refine_window": 0})
        assert np.array_equal(ours.corner_ids, raw.corner_ids)
        uv = project_points(T, pts[ours.corner_ids], intr.K, intr.dist)
        e_ours, e_raw = (float(np.sqrt(np.mean(np.sum((uv - d.corners_px) ** 2, axis=1)))) for d in (ours, raw))
        errs[(dist, tilt)] = e_ours, e_raw
        if dist >= 1.0:  # ~25 px corner spacing, 3 px margin: OpenCV's window was inside it
            kept = np.all(ours.corners_px == raw.corners_px, axis=1)
            assert kept.mean() > 0.75, kept.mean()
        assert e_ours <= 1.15 * e_raw + 0.01, (dist, tilt, e_ours, e_raw)
    close = [errs[k] for k in errs if k[0] < 0.5]
    assert sum(o for o, _ in close) < 0.6 * sum(r for _, r in close), errs


def test_chessboard_grid_that_is_not_the_board_is_rejected():
    """findChessboardCornersSB occasionally returns a grid that is not the board (rows mixed up,
    corners on blank paper) in strongly distorted views: such a detection is dropped, not
    numbered as the board."""
    from hybrid_handeye.calibrate.chessboard import grid_is_a_chessboard as _grid_is_a_chessboard

    spec = SPECS[2]
    nx, ny = spec.inner_corners
    img = render(spec, pose())
    det = detect_board(img, spec)
    assert _grid_is_a_chessboard(img, det.corners_px, nx, ny)
    grid = det.corners_px.reshape(ny, nx, 2)
    mixed = grid.copy()
    mixed[1], mixed[2] = grid[2], grid[1]  # two rows swapped: half the squares land on the wrong colour
    assert not _grid_is_a_chessboard(img, mixed.reshape(-1, 2), nx, ny)
    blank = det.corners_px + np.array([400.0, 0.0])  # the same grid beside the board, on white paper
    assert not _grid_is_a_chessboard(np.pad(img, ((0, 0), (0, 500)), constant_values=255), blank, nx, ny)


def test_chessboard_fallback_finds_what_the_sb_detector_misses(monkeypatch):
    """With findChessboardCornersSB finding nothing, the classic detector + cornerSubPix finds the
    board, numbered like the board frame and as accurately (against the true projection)."""
    from hybrid_handeye.calibrate.detect import BoardDetector, detection_warnings

    spec = SPECS[2]
    T = pose()
    img = render(spec, T, blur=0.7)
    sb = detect_board(img, spec)
    monkeypatch.setattr(cv2, "findChessboardCornersSB", lambda *a, **k: (False, None))
    assert detect_board(img, spec, {"fallbacks": False}) is None
    detector = BoardDetector(spec)
    det = detector(img)
    assert det is not None and det.detector.startswith("findChessboardCorners(")
    np.testing.assert_array_equal(det.corner_ids, sb.corner_ids)
    _, pts = object_points(spec)
    P = tf.transform_points(T, pts[det.corner_ids])
    uv = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    err = np.linalg.norm(uv - det.corners_px, axis=1)
    assert np.median(err) < 0.15 and err.max() < 0.5, err
    assert "fallback detector" in detection_warnings([det, sb], detector, "x")[0]
    big = cv2.resize(img, None, fx=2.5, fy=2.5, interpolation=cv2.INTER_CUBIC)  # > 1 Mpx: half-size tried too
    real = cv2.findChessboardCorners
    monkeypatch.setattr(cv2, "findChessboardCorners",
                        lambda im, *a, **k: real(im, *a, **k) if im.shape[1] < big.shape[1] else (False, None))
    half = BoardDetector(spec, {"quick_look": False})(big)  # the whole image (no region of interest) is > 1 Mpx
    assert half is not None and "half size" in half.detector
    err = np.linalg.norm((uv + 0.5) * 2.5 - 0.5 - half.corners_px, axis=1)
    assert np.median(err) < 0.3 and err.max() < 1.0, err


@pytest.mark.parametrize("setting, says", [
    ({"chessboard_flags": 40}, r"does not take the flag\(s\) 8 \(FAST_CHECK\).*EXHAUSTIVE \(16\)"),
    ({"chessboard_flags": 1}, r"ADAPTIVE_THRESH"),
    ({"chessboard_flags": "EXHAUSTIVE|FAST"}, r"'FAST' is not a flag"),
    ({"chessboard_flags": -2}, r"must be a sum of"),
    ({"minMarkers": 2}, r"does not apply to a chessboard.*chessboard_flags, refine_window, fallbacks"),
    ({"fallbacks": "maybe"}, r"fallbacks='maybe' must be true or false"),
])
def test_chessboard_settings_opencv_refuses_are_user_errors(setting, says):
    from hybrid_handeye.calibrate.detect import BoardDetector
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    with pytest.raises(CalibrationInputError, match=says):
        BoardDetector(SPECS[2], setting)


def test_chessboard_flags_by_name_and_unknown_charuco_setting_lists_the_names():
    from hybrid_handeye.calibrate.detect import BoardDetector
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    img = render(SPECS[2], pose())
    by_name = detect_board(img, SPECS[2], {"chessboard_flags": "CALIB_CB_EXHAUSTIVE|ACCURACY"})
    by_number = detect_board(img, SPECS[2], {"chessboard_flags": 48})
    assert by_name.detector == by_number.detector == "findChessboardCornersSB(EXHAUSTIVE|ACCURACY)"
    np.testing.assert_allclose(by_name.corners_px, by_number.corners_px)
    with pytest.raises(CalibrationInputError, match=r"did you mean adaptiveThreshWinSizeMax\?.*minMarkers"):
        BoardDetector(SPECS[0], {"adaptiveThreshWinSizeMaxx": 3})
    with pytest.raises(CalibrationInputError, match="chessboard boards only"):
        BoardDetector(SPECS[0], {"chessboard_flags": 48})


def test_charuco_fallback_finds_a_distant_board_the_defaults_miss():
    """Markers ~18 px across in a 2400 px wide image: below the default minimum marker perimeter
    (3 % of the image width); the small-marker variant finds the board, with the corners the
    defaults find in a 640 x 480 crop of the same image (where the markers are large enough). The
    quick look finds the markers at full size with that variant's marker size, and the defaults
    find the board in its region of interest."""
    from hybrid_handeye.calibrate.detect import BoardDetector

    spec = SPECS[0]
    T = pose(t=(-0.13, -0.09, 1.0))
    img = render(spec, T, size=(2400, 1800))
    assert detect_board(img, spec, {"fallbacks": False, "quick_look": False}) is None
    det = BoardDetector(spec, {"quick_look": False})(img)
    assert det is not None and det.count >= 20 and "minMarkerPerimeterRate=0.01" in det.detector
    roi = BoardDetector(spec, {"fallbacks": False})(img)
    assert roi is not None and roi.detector == "CharucoDetector"
    np.testing.assert_array_equal(roi.corner_ids, det.corner_ids)
    assert np.abs(roi.corners_px - det.corners_px).max() < 0.05
    _, pts = object_points(spec)
    P = tf.transform_points(T, pts[det.corner_ids])
    uv = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]
    err = np.linalg.norm(uv - det.corners_px, axis=1)
    assert np.median(err) < 0.4 and err.max() < 0.8, err  # 0.31 px: this render's aliasing at 24 px squares
    crop = detect_board(img[:480, :640], spec, {"fallbacks": False})
    assert crop.detector == "CharucoDetector"
    common, a, b = np.intersect1d(det.corner_ids, crop.corner_ids, return_indices=True)
    assert len(common) >= 20
    np.testing.assert_allclose(det.corners_px[a], crop.corners_px[b], atol=0.05)


def test_a_small_turned_board_of_few_squares_is_found_at_full_size():
    """A 4 x 5-square board 5 m away, turned 60 deg (squares ~8 px wide at 1920 x 1080): the quick
    look's reduced copies lose it, its last step (the classic detector at full size) finds it, and
    the corners are where the board projects."""
    from hybrid_handeye.calibrate import quick_look
    from hybrid_handeye.intrinsics import CameraIntrinsics

    from tests.support.synthetic import render_view

    spec = BoardSpec(type="chessboard", squares=(4, 5), square_length_m=0.05)
    intr = CameraIntrinsics(size=(1920, 1080), K=np.array([[1371.0, 0, 959.5], [0, 1371.0, 539.5], [0, 0, 1]]),
                            dist=np.zeros(5))
    T = tf.make_T(tf.exp_so3(np.radians([0, 60, 0])), [0.2, 0.1, 5.0])
    img = render_view(spec, T, intr, blur_px=0.7, rng=np.random.default_rng(0))
    small, _ = quick_look._small(img)
    assert not cv2.findChessboardCornersSB(small, spec.inner_corners, flags=0)[0]  # lost on the copy
    assert quick_look.chessboard_roi(img, *spec.inner_corners)[0] is not None
    det = detect_board(img, spec)
    assert det is not None and det.count == 12
    _, P = object_points(spec)
    px, _ = cv2.projectPoints(P[det.corner_ids], cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], intr.K, intr.dist)
    assert np.median(np.linalg.norm(px.reshape(-1, 2) - det.corners_px, axis=1)) < 0.3

"""A chessboard found must be the board: a grid inside a larger chessboard, or another pattern, is
refused with a reason, the board next to it is kept; the quick look and its region of interest
find every view the whole-image detector finds, with the same corners."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.chessboard import board_check
from hybrid_handeye.calibrate.detect import BoardDetector
from hybrid_handeye.recordings.rig import BoardSpec, load_rig
from test_detect import render

BOARD = BoardSpec(type="chessboard", squares=(5, 4), square_length_m=0.03)  # 4 x 3 inner corners
BIG = BoardSpec(type="chessboard", squares=(9, 7), square_length_m=0.03)
SIZE = (960, 720)
K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])  # the K of test_detect.render
REAL = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "ur5_wrist_chessboard"


def pose(rx, ry, rz, t):
    return tf.make_T(tf.exp_so3(np.array([rx, ry, rz])), np.array(t, dtype=float))


T_BOARD = pose(0.15, -0.1, 0.05, (0.05, 0.0, 0.6))
T_BIG = pose(-0.1, 0.2, 0.3, (-0.30, -0.15, 0.8))


def project(spec, T):
    _, pts = object_points(spec)
    P = tf.transform_points(T, pts)
    return (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + K[:2, 2]


def test_a_grid_inside_a_larger_chessboard_is_refused_and_the_board_passes():
    img = render(BIG, T_BIG, size=SIZE)
    big = project(BIG, T_BIG).reshape(6, 8, 2)
    sub = np.ascontiguousarray(big[1:4, 2:6]).reshape(-1, 2)  # 4 x 3 corners inside the larger board
    why = board_check(img, sub, 4, 3)
    assert "continues beyond the board's 5 x 4 squares" in why
    own = render(BOARD, T_BOARD, size=SIZE)
    assert board_check(own, project(BOARD, T_BOARD), 4, 3) == ""


def test_the_detector_refuses_the_grid_opencv_returns_and_keeps_the_board():
    distractor = render(BIG, T_BIG, size=SIZE)
    ok, _ = cv2.findChessboardCornersSB(distractor, (4, 3), flags=2 | 16 | 32)
    assert ok  # OpenCV's detector returns a grid of the larger board: the case to refuse
    res = BoardDetector(BOARD).detect(distractor)
    assert res.detection is None and "grids that are not the board" in res.refused  # by the quick look
    res = BoardDetector(BOARD, {"quick_look": False}).detect(distractor)
    assert res.detection is None and "grid that is not the board" in res.refused  # by the accurate detector
    both = np.minimum(render(BOARD, T_BOARD, size=SIZE), distractor)
    det = BoardDetector(BOARD)(both)
    assert det is not None
    err = np.linalg.norm(det.corners_px - project(BOARD, T_BOARD), axis=1)
    assert err.max() < 0.3, err


@pytest.mark.parametrize("squares", [(6, 4), (5, 4), (8, 6)])
def test_boards_of_either_parity_pass(squares):
    """Boards with an even number of squares across plus down look the same turned half a turn (their
    corner squares are all of one colour, which a print may make white: the shipped real set's are,
    test_quick_look_keeps_every_view_of_the_shipped_real_set); the checks take either parity."""
    spec = BoardSpec(type="chessboard", squares=squares, square_length_m=0.025)
    T = pose(0.2, -0.15, 0.1, (-0.05, -0.04, 0.55))
    img = render(spec, T, size=SIZE)
    det = BoardDetector(spec)(img)
    assert det is not None and det.count == (squares[0] - 1) * (squares[1] - 1)
    assert board_check(img, det.corners_px, squares[0] - 1, squares[1] - 1) == ""
    err = np.linalg.norm(det.corners_px - project(spec, T), axis=1)
    assert err.max() < 0.3, err


def _renders():
    """Views of a 7 x 5 board: near, far (small), tilted, partly out of view, and without it."""
    spec = BoardSpec(type="chessboard", squares=(7, 5), square_length_m=0.03)
    poses = [pose(0.2, -0.15, 0.1, (-0.1, -0.06, 0.45)), pose(-0.3, 0.25, -0.2, (-0.05, -0.05, 0.6)),
             pose(0.1, 0.1, 1.2, (0.0, -0.05, 0.5)), pose(0.05, 0.0, 0.0, (0.25, 0.15, 1.6)),
             pose(0.5, 0.0, 0.3, (-0.1, -0.05, 0.5)), pose(0.0, 0.0, 0.0, (0.55, 0.0, 0.6))]
    images = [render(spec, T, size=(1920, 1080), blur=0.6) for T in poses]
    images.append(np.full((1080, 1920), 180, np.uint8))
    images.append(cv2.GaussianBlur(np.random.default_rng(1).integers(0, 255, (1080, 1920)).astype(np.uint8),
                                   (0, 0), 2))
    return spec, images


def _same(spec, images):
    quick, whole = BoardDetector(spec), BoardDetector(spec, {"quick_look": False})
    found = 0
    for img in images:
        a, b = quick(img), whole(img)
        assert (a is None) == (b is None)
        if b is not None:
            found += 1
            np.testing.assert_array_equal(a.corner_ids, b.corner_ids)
            assert np.abs(a.corners_px - b.corners_px).max() < 0.01
    return found


def test_quick_look_keeps_every_rendered_view_with_the_same_corners():
    spec, images = _renders()
    assert _same(spec, images) >= 5


def test_quick_look_keeps_every_view_of_the_shipped_real_set():
    """The dark views (0005, 0012, 0014) are the ones FAST_CHECK alone passed over."""
    spec = load_rig(REAL / "rig.yaml").board
    names = ["0000", "0005", "0012", "0014", "0019"]
    images = [cv2.imread(str(REAL / "images" / "wrist" / f"{n}.jpg"), cv2.IMREAD_GRAYSCALE) for n in names]
    assert _same(spec, images) == len(names)


def test_a_cell_view_where_opencv_returns_another_grid():
    """A 5 x 4-square board on the tool seen by a 1920 x 1080 fixed camera of a simulated cell
    (drivers.sim renderer: light, blur, noise): findChessboardCornersSB on the whole image returns
    a grid 47 px off; ours (the quick look's region, and the whole-image path, whose board check
    refuses that grid before a fallback finds the board) returns the board within 0.3 px."""
    from hybrid_handeye.drivers.sim.board import BoardTexture, SimBoard
    from hybrid_handeye.drivers.sim.render import BoardRenderer

    spec = BoardSpec(type="chessboard", squares=(5, 4), square_length_m=0.05)
    Kc = np.array([[1400.0, 0, 960], [0, 1400.0, 540], [0, 0, 1]])
    dist = np.array([-0.05, 0.02, 0, 0, 0])
    R = tf.exp_so3(np.array([0.76936307, 0.84226714, -0.87352865]))
    t = np.array([0.36364009, 0.28871702, 2.43581527])
    r = BoardRenderer(1920, 1080, Kc, dist, BoardTexture(SimBoard.from_config(spec.to_dict())), noise_sigma=2.0,
                      seed=3)
    img = r.render(tf.make_T(R, t))
    _, pts = object_points(spec)
    truth = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, Kc, dist)[0].reshape(-1, 2)
    ok, c = cv2.findChessboardCornersSB(img, (4, 3), flags=2 | 16 | 32)
    g = c.reshape(3, 4, 2)
    assert ok and min(np.abs(x.reshape(-1, 2) - truth).max() for x in (g, g[::-1, ::-1], g[::-1], g[:, ::-1])) > 20
    for params in ({}, {"quick_look": False}):
        det = BoardDetector(spec, params)(img)
        assert det is not None and np.abs(det.corners_px - truth[det.corner_ids]).max() < 0.3

"""Views whose board pose contradicts the arm's motion are dropped (or, for a half-turn symmetric
chessboard numbered from the opposite corner, renumbered); consistent views are all kept."""

import numpy as np
import pytest
from hybrid_handeye.calibrate.view_consistency import check_views, consistency_warnings
from hybrid_handeye.recordings.rig import BoardSpec

from tests.support.synthetic import simulate

SYMMETRIC = BoardSpec(type="chessboard", squares=(8, 6), square_length_m=0.03)  # 7 x 5 corners, 8 + 6 even


@pytest.mark.parametrize("board_mount", ["static", "tool"])
def test_consistent_views_are_kept(board_mount):
    ds, _ = simulate(wrist=int(board_mount == "static"), board=SYMMETRIC, n_groups=3, per_group=6, noise_px=0.3,
                     rng=4, robot_error_mm=0.3, board_mount=board_mount)
    c = check_views(ds.views, ds.cameras, ds.board)
    assert len(c.views) == len(ds.views) and not c.dropped and not c.renumbered
    assert all(a < 1.0 for a in c.agree_deg.values())


def test_a_wrong_grid_is_dropped_and_a_turned_numbering_renumbered():
    ds, _ = simulate(board=SYMMETRIC, n_groups=2, per_group=8, noise_px=0.3, rng=7)
    wrist = [v for v in ds.views if v.camera == ds.camera_names()[0] and v.group == ds.views[0].group]
    other = [v for v in ds.views if v.camera == wrist[0].camera and v.group != wrist[0].group]
    bad, turned = wrist[2], wrist[5]
    truth = (turned.corner_ids.copy(), turned.corners_px.copy())
    n = SYMMETRIC.inner_corners[0] * SYMMETRIC.inner_corners[1]
    # the corners another group's view saw (a grid at another place and angle) in place of the board
    bad.corner_ids, bad.corners_px = other[0].corner_ids.copy(), other[0].corners_px.copy()
    order = np.argsort(n - 1 - turned.corner_ids)
    turned.corner_ids, turned.corners_px = (n - 1 - turned.corner_ids)[order], turned.corners_px[order]
    c = check_views(ds.views, ds.cameras, ds.board)
    cam = bad.camera
    assert [s for s, _ in c.dropped[cam]] == [bad.sample]
    assert c.renumbered[cam] == [turned.sample]
    fixed = next(v for v in c.views if v.camera == cam and v.sample == turned.sample)
    np.testing.assert_array_equal(fixed.corner_ids, truth[0])
    np.testing.assert_array_equal(fixed.corners_px, truth[1])
    assert len(c.views) == len(ds.views) - 1
    text = " ".join(consistency_warnings(c))
    assert f"samples {bad.sample} (" in text and "renumbered" in text


def test_an_asymmetric_board_turned_is_dropped_not_renumbered():
    board = BoardSpec(type="chessboard", squares=(9, 6), square_length_m=0.03)  # odd: the colours tell
    ds, _ = simulate(board=board, n_groups=1, per_group=8, noise_px=0.3, rng=2)
    v = next(v for v in ds.views if v.camera == ds.camera_names()[0])
    n = board.inner_corners[0] * board.inner_corners[1]
    order = np.argsort(n - 1 - v.corner_ids)
    v.corner_ids, v.corners_px = (n - 1 - v.corner_ids)[order], v.corners_px[order]
    c = check_views(ds.views, ds.cameras, ds.board)
    assert [s for s, _ in c.dropped[v.camera]] == [v.sample] and not c.renumbered

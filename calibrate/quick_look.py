"""The quick look: does a view hold the board, and where? Decides before the accurate detector runs.

A chessboard: the classic ``cv2.findChessboardCorners`` with ``FAST_CHECK`` on a copy whose long
side is at most :data:`QUICK_SIDE_PX` (a few ms), then ``findChessboardCornersSB`` on that copy
with ``NORMALIZE_IMAGE`` (dark views, which ``FAST_CHECK`` passes over) and without it (small
boards, which the normalisation loses), each a tenth of a full-size call, then SB on a half-size
copy (a board too small for the first copy), and last the plain classic detector at full size (a
small board of few squares the copies lose). A grid it finds must pass the board check
(:func:`calibrate.chessboard.board_check`) or the next step is tried. A ChArUco board: the
board's markers on the copy, then at full size down to the smallest marker any fallback accepts.
Where the quick look finds nothing the view does not hold the board (no fallback detector runs);
otherwise the region of interest is the board's extent in the image with a margin
(:func:`chessboard_roi`, :func:`charuco_roi`), and the accurate detector and its fallbacks run
on that crop only.
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye.recordings.rig import BoardSpec

QUICK_SIDE_PX = 800  # the quick look's copy: long side at most this
ROI_MARGIN_SQUARES = 2.0  # around the inner corners: the outer row of squares, the white margin and context
ROI_MARGIN_PX = 16


def _small(gray: np.ndarray) -> tuple[np.ndarray, float]:
    import cv2

    scale = min(1.0, QUICK_SIDE_PX / float(max(gray.shape[:2])))
    if scale >= 1.0:
        return gray, 1.0
    return cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA), scale


def _box(pts: np.ndarray, margin: float, shape) -> tuple[int, int, int, int]:
    h, w = shape[:2]
    lo = np.floor(pts.min(axis=0) - margin).astype(int)
    hi = np.ceil(pts.max(axis=0) + margin).astype(int) + 1
    return max(0, int(lo[0])), max(0, int(lo[1])), min(w, int(hi[0])), min(h, int(hi[1]))


def chessboard_roi(gray: np.ndarray, nx: int, ny: int) -> tuple[tuple[int, int, int, int] | None, str]:
    """``((x0, y0, x1, y1), "")`` around the chessboard of ``nx`` x ``ny`` inner corners; ``(None,
    "")`` when the quick look sees no grid, ``(None, why)`` when every grid it saw failed the
    board check (:func:`calibrate.chessboard.board_check`, on the copy)."""
    import cv2
    from hybrid_handeye.calibrate.chessboard import board_check

    small, scale = _small(gray)
    fast = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    steps = [(small, scale, lambda im: cv2.findChessboardCorners(im, (nx, ny), flags=fast))]
    # normalised: dark views, which FAST_CHECK passes over; without: small boards
    steps += [(small, scale, lambda im, f=f: cv2.findChessboardCornersSB(im, (nx, ny), flags=f))
              for f in (cv2.CALIB_CB_NORMALIZE_IMAGE, 0)]
    if scale < 0.5:  # a board too small for the copy: SB on a half-size one (the classic detector at full
        # size can take 20 s on a larger chessboard's many squares)
        half = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        steps.append((half, 0.5, lambda im: cv2.findChessboardCornersSB(im, (nx, ny), flags=0)))
    if scale < 1.0:  # last: the plain classic detector at full size (15 ms at 1920 x 1080 where there is no
        # board), which finds small boards of few squares the copies lose (7 of 119 views of a 4 x 5-square
        # board, 27 px squares, in a 4-camera cell)
        steps.append((gray, 1.0, lambda im: cv2.findChessboardCorners(im, (nx, ny), flags=0)))
    refused = ""
    for img, s, find in steps:
        ok, c = find(img)
        if not ok or c is None or len(c) != nx * ny:
            continue
        pts = c.reshape(-1, 2).astype(float)
        why = board_check(img, pts, nx, ny)
        if why:
            refused = refused or f"the quick look found only {nx} x {ny}-corner grids that are not the board: {why}"
            continue
        pts = (pts + 0.5) / s - 0.5
        g = pts.reshape(ny, nx, 2)
        spacing = max(float(np.linalg.norm(np.diff(g, axis=1), axis=2).max()),
                      float(np.linalg.norm(np.diff(g, axis=0), axis=2).max()) if ny > 1 else 0.0)
        return _box(pts, ROI_MARGIN_SQUARES * spacing + ROI_MARGIN_PX, gray.shape), ""
    return None, refused


def charuco_roi(gray: np.ndarray, spec: BoardSpec, aruco_detectors) -> tuple[int, int, int, int] | None:
    """``(x0, y0, x1, y1)`` around the ChArUco board, from its markers (``aruco_detectors``: two
    ``cv2.aruco.ArucoDetector`` of the board's dictionary, the configured settings for the small
    copy and the same with the fallbacks' smallest marker size for the full image): the whole
    board's outline mapped through the markers' homography when three or more are seen, the whole
    image when fewer; None when no marker of the board is seen."""
    import cv2
    from hybrid_handeye.calibrate.board import make_board

    board = make_board(spec)
    small, scale = _small(gray)
    corners, ids, _ = aruco_detectors[0].detectMarkers(small)
    if ids is None or len(ids) == 0:
        scale = 1.0
        corners, ids, _ = aruco_detectors[1].detectMarkers(gray)
    if ids is None or len(ids) == 0:
        return None
    board_ids = {int(i): k for k, i in enumerate(np.asarray(board.getIds()).reshape(-1))}
    keep = [k for k, i in enumerate(np.asarray(ids).reshape(-1)) if int(i) in board_ids]
    if not keep:
        return None
    h, w = gray.shape[:2]
    if len(keep) < 3:
        return 0, 0, w, h
    obj = np.concatenate([np.asarray(board.getObjPoints()[board_ids[int(np.asarray(ids).reshape(-1)[k])]])[:, :2]
                          for k in keep])
    img = np.concatenate([(np.asarray(corners[k]).reshape(-1, 2) + 0.5) / scale - 0.5 for k in keep])
    H, _ = cv2.findHomography(obj.astype(np.float64), img.astype(np.float64), 0)
    if H is None:
        return 0, 0, w, h
    sx, sy = spec.squares[0] * spec.square_length_m, spec.squares[1] * spec.square_length_m
    outline = cv2.perspectiveTransform(np.array([[[0, 0]], [[sx, 0]], [[sx, sy]], [[0, sy]]], np.float64), H)
    outline = outline.reshape(-1, 2)
    side = float(np.median(np.linalg.norm(np.diff(img.reshape(-1, 4, 2), axis=1), axis=2)))
    square_px = side * spec.square_length_m / max(spec.marker_length_m, 1e-9)
    return _box(np.vstack([outline, img]), ROI_MARGIN_SQUARES * square_px + ROI_MARGIN_PX, gray.shape)

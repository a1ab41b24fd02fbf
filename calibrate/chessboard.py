"""Plain chessboard detection: OpenCV's detectors tried in order of accuracy, every result checked.

``find_chessboard`` runs ``cv2.findChessboardCornersSB`` with the configured flags first (default
``NORMALIZE_IMAGE | EXHAUSTIVE | ACCURACY``). Only when that finds no board (or a grid that is not
the board) does it try the fallbacks, most accurate first: SB with other flag sets (without
``NORMALIZE_IMAGE``, which loses some real views; with ``EXHAUSTIVE | ACCURACY``), then the
classic ``cv2.findChessboardCorners`` (adaptive threshold / normalise / filter-quads variants, and
on large images the same on a half-size copy, its corners scaled back), whose corners the caller
refines with ``cv2.cornerSubPix`` at full resolution. Every candidate grid is numbered like the
board frame (:func:`orient_chessboard`) and must pass the colour-parity check
(:func:`grid_is_a_chessboard`); the result names the detector that found it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hybrid_handeye.calibrate.errors import CalibrationInputError

# findChessboardCornersSB accepts these flags (OpenCV refuses the others with "Invalid remaining
# flags"; LARGER and MARKER find grids larger than the board, which the corner numbering cannot take)
SB_FLAGS = {"NORMALIZE_IMAGE": 2, "EXHAUSTIVE": 16, "ACCURACY": 32}
SB_DEFAULT = 2 | 16 | 32
CLASSIC_FLAGS = {"ADAPTIVE_THRESH": 1, "NORMALIZE_IMAGE": 2, "FILTER_QUADS": 4}
HALF_SIZE_ABOVE_PX = 1_000_000  # images larger than this also get the classic detector on a half-size copy


def flag_text(flags: int, names: dict[str, int] = SB_FLAGS) -> str:
    return "|".join(n for n, b in names.items() if flags & b) or "0"


def parse_chessboard_flags(value) -> int:
    """``chessboard_flags`` as given (a number such as 48, or names such as
    ``EXHAUSTIVE|ACCURACY`` / ``CALIB_CB_ACCURACY``) -> the flags for ``findChessboardCornersSB``;
    a flag OpenCV's SB detector refuses is a user error naming the valid ones."""
    valid = ", ".join(f"{n} ({b})" for n, b in SB_FLAGS.items())
    if isinstance(value, bool):
        value = None
    if isinstance(value, str):
        flags = 0
        for part in (p.strip() for p in value.replace("+", "|").replace(",", "|").split("|")):
            name = part.upper().removeprefix("CV2.").removeprefix("CALIB_CB_")
            if part.isdigit():
                flags |= int(part)
            elif name in SB_FLAGS:
                flags |= SB_FLAGS[name]
            else:
                raise CalibrationInputError(
                    f"detector setting chessboard_flags={value!r}: {part!r} is not a flag of "
                    f"cv2.findChessboardCornersSB; use a sum or |-list of {valid}, e.g. chessboard_flags=48 or "
                    "chessboard_flags=EXHAUSTIVE|ACCURACY.")
        value = flags
    if not isinstance(value, int | np.integer) or value < 0:
        raise CalibrationInputError(
            f"detector setting chessboard_flags={value!r} must be a sum of {valid} (e.g. 48 = EXHAUSTIVE|ACCURACY, "
            f"default {SB_DEFAULT}).")
    value = int(value)
    bad = value & ~sum(SB_FLAGS.values())
    if bad:
        import cv2

        named = [n.removeprefix("CALIB_CB_") for n in dir(cv2) if n.startswith("CALIB_CB_")
                 and getattr(cv2, n) & bad and n.removeprefix("CALIB_CB_") not in SB_FLAGS]
        raise CalibrationInputError(
            f"detector setting chessboard_flags={value}: cv2.findChessboardCornersSB does not take the flag(s) "
            f"{bad} ({' or '.join(sorted(set(named))) or 'unknown bits'}); it takes {valid} and their sums, e.g. "
            f"chessboard_flags=48 (EXHAUSTIVE|ACCURACY) or the default {SB_DEFAULT}.")
    return value


def attempts(flags: int, image_px: int, fallbacks: bool = True) -> list[tuple[str, str, int, float]]:
    """``(detector name, kind, flags, scale)`` to try in order; ``kind`` is ``sb`` or ``classic``."""
    sb = [flags]
    for other in (flags ^ SB_FLAGS["NORMALIZE_IMAGE"], 16 | 32, 2 | 16 | 32, 16):
        if other not in sb:
            sb.append(other)
    out = [(f"findChessboardCornersSB({flag_text(f)})", "sb", f, 1.0) for f in (sb if fallbacks else sb[:1])]
    if not fallbacks:
        return out
    for f in (1 | 2, 1 | 2 | 4, 0, 1):
        out.append((f"findChessboardCorners({flag_text(f, CLASSIC_FLAGS)})+cornerSubPix", "classic", f, 1.0))
    if image_px > HALF_SIZE_ABOVE_PX:
        out.append(("findChessboardCorners(ADAPTIVE_THRESH|NORMALIZE_IMAGE, half size)+cornerSubPix", "classic",
                    1 | 2, 0.5))
    return out


@dataclass(frozen=True)
class Found:
    """A chessboard search's outcome: the board's corners (``None``: not found), the detector that
    found them and its kind (``sb`` / ``classic``), and why grids a detector returned were refused
    as not the board ("" when none was)."""

    corners: np.ndarray | None
    detector: str = ""
    kind: str = ""
    refused: str = ""


def find_chessboard(gray: np.ndarray, nx: int, ny: int, squares, flags: int = SB_DEFAULT,
                    fallbacks: bool = True, roi: tuple[int, int, int, int] | None = None) -> Found:
    """The board's corners (nx*ny, 2) in board-frame order, searched in ``roi`` (x0, y0, x1, y1;
    None: the whole image) and given in full-image pixels (the crop's offset added: exact). Corners
    of the classic detector are as it found them (to be refined with ``cornerSubPix``). Every grid
    a detector returns must be the board (:func:`board_check`), else the next detector is tried."""
    import cv2

    x0, y0, x1, y1 = roi or (0, 0, gray.shape[1], gray.shape[0])
    crop = np.ascontiguousarray(gray[y0:y1, x0:x1])
    refused = ""
    for name, kind, f, scale in attempts(flags, crop.shape[0] * crop.shape[1], fallbacks):
        img = crop if scale == 1.0 else cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if kind == "sb":
            ok, corners = cv2.findChessboardCornersSB(img, (nx, ny), flags=f)
        else:
            ok, corners = cv2.findChessboardCorners(img, (nx, ny), flags=f)
        if not ok or corners is None or len(corners) != nx * ny:
            continue
        c = corners.reshape(-1, 2).astype(float)
        if scale != 1.0:  # pixel centres: u_full + 0.5 = (u_half + 0.5) / scale
            c = (c + 0.5) / scale - 0.5
        c = orient_chessboard(gray, c + (x0, y0), nx, ny, squares)
        why = board_check(gray, c, nx, ny)
        if not why:
            return Found(c, name, kind)
        refused = refused or f"{name} found a {nx} x {ny}-corner grid that is not the board: {why}"
    return Found(None, refused=refused)


def _interior_squares(gray: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(grey value, black)`` of every square between the detected corners of grid ``g``
    (ny, nx, 2) (always in view, unlike the board's outer row): board square (i, j) is black when
    i + j is even, so the one between corners (i, j) and (i + 1, j + 1) is black when i + j is
    even. Values are 3 x 3 pixel means at the squares' centres."""
    ny, nx = g.shape[:2]
    if nx < 2 or ny < 2:
        return np.zeros(0), np.zeros(0, dtype=bool)
    h, w = gray.shape[:2]
    centres = 0.25 * (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:])
    x = np.clip(np.rint(centres[..., 0]).astype(int), 1, w - 2)
    y = np.clip(np.rint(centres[..., 1]).astype(int), 1, h - 2)
    vals = sum(gray[y + dy, x + dx].astype(float) for dy in (-1, 0, 1) for dx in (-1, 0, 1)) / 9.0
    jj, ii = np.mgrid[0:ny - 1, 0:nx - 1]
    return vals.ravel(), ((ii + jj) % 2 == 0).ravel()


def grid_is_a_chessboard(gray: np.ndarray, corners: np.ndarray, nx: int, ny: int) -> bool:
    """True when the squares between the corners alternate dark and light (at least 90 % of them
    on the right side of the median grey). findChessboardCornersSB now and then returns a grid
    that is not the board (corners on blank paper, rows mixed up) in strongly distorted views."""
    vals, black = _interior_squares(gray, corners.reshape(ny, nx, 2))
    if len(vals) < 2 or black.all() or not black.any():
        return True
    light = vals > np.median(vals)
    agree = float(np.mean(light == ~black))
    return max(agree, 1.0 - agree) >= 0.9 and abs(vals[~black].mean() - vals[black].mean()) > 10.0


def orient_chessboard(gray: np.ndarray, c: np.ndarray, nx: int, ny: int, squares) -> np.ndarray:
    """Number chessboard corners like the board frame: right-handed in the image (x right, y
    down, z into the board, seen from the front) and, when the pattern tells (squares across +
    down odd), the first square black; otherwise the first corner nearer the image's top-left."""
    grid = c.reshape(ny, nx, 2)
    cands = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]

    def handed(g):
        ex, ey = g[0, -1] - g[0, 0], g[-1, 0] - g[0, 0]
        return ex[0] * ey[1] - ex[1] * ey[0] > 0

    good = [g for g in cands if handed(g)] or cands[:2]

    def parity_contrast(g):
        """Mean grey of the squares this numbering calls white minus the ones it calls black."""
        vals, black = _interior_squares(gray, g)
        if not black.any() or black.all():
            return 0.0
        return float(vals[~black].mean() - vals[black].mean())

    if (squares[0] + squares[1]) % 2 == 1 and len(good) > 1:
        best = max(good, key=parity_contrast)
    else:
        best = min(good, key=lambda g: g[0, 0].sum())
    return np.ascontiguousarray(best.reshape(-1, 2))


def _lattice(g: np.ndarray) -> np.ndarray | None:
    """Homography from corner-grid coordinates (i across, j down; corner (i, j) at (i, j)) to the
    image, fitted to every corner of ``g`` (ny, nx, 2)."""
    import cv2

    ny, nx = g.shape[:2]
    jj, ii = np.mgrid[0:ny, 0:nx]
    src = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    H, _ = cv2.findHomography(src, g.reshape(-1, 2).astype(np.float64), 0)
    return H


def _sample(gray: np.ndarray, H: np.ndarray, pts: np.ndarray, spacing: float) -> np.ndarray:
    """Mean grey in a small patch (a fifth of the local square) around each grid point ``pts``
    (K, 2) mapped by ``H``; NaN where the patch leaves the image."""
    import cv2

    uv = cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
    r = int(max(1, min(6, spacing / 5)))
    h, w = gray.shape[:2]
    out = np.full(len(uv), np.nan)
    for k, (u, v) in enumerate(uv):
        x, y = int(round(u)), int(round(v))
        if r <= x < w - r and r <= y < h - r:
            out[k] = float(gray[y - r:y + r + 1, x - r:x + r + 1].mean())
    return out


def _ring(nx: int, ny: int, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid points ``d`` squares outside the inner corners' box along its four sides, one per
    square of the outer row, and whether the board square there (d = 0.5: the outer row) is
    black (square between corners (i, j) and (i + 1, j + 1) black when i + j is even)."""
    pts, black = [], []
    for i in range(-1, nx):
        for j in (-1, ny - 1):
            pts.append((i + 0.5, j + 0.5 + (0.5 - d if j < 0 else d - 0.5)))
            black.append((i + j) % 2 == 0)
    for j in range(0, ny - 1):
        for i in (-1, nx - 1):
            pts.append((i + 0.5 + (0.5 - d if i < 0 else d - 0.5), j + 0.5))
            black.append((i + j) % 2 == 0)
    return np.array(pts, dtype=float), np.array(black)


def board_check(gray: np.ndarray, corners: np.ndarray, nx: int, ny: int) -> str:
    """Why the grid ``corners`` (board-frame order) is not the board, or "" when it is: the
    squares between the corners alternate (:func:`grid_is_a_chessboard`); the board's outer row of
    squares is there, continuing the inner squares' alternation; and beyond
    it the board ends: no square continues the pattern past the outer row (a grid of the board's
    size inside a larger chessboard, a tiled floor or another board would have one). Points that
    fall outside the image are not judged; at least half of each ring must be in view to judge it."""
    if not grid_is_a_chessboard(gray, corners, nx, ny):
        return "its squares do not alternate dark and light"
    g = corners.reshape(ny, nx, 2)
    vals, black = _interior_squares(gray, g)
    if len(vals) < 2 or black.all() or not black.any():
        return ""
    dark, light = vals[black].mean(), vals[~black].mean()
    mid = 0.5 * (dark + light)
    # the squares whose colour the interior shows dark (boards with an even number of squares across
    # plus down are printed with either colour in the corners, so the numbering cannot tell)
    flip = dark > light
    H = _lattice(g)
    if H is None:
        return ""
    spacing = float(np.median(np.linalg.norm(np.diff(g, axis=1), axis=2)))
    pts, outer_black = _ring(nx, ny, 0.5)
    outer_black = outer_black ^ flip
    outer = _sample(gray, H, pts, spacing)
    seen = np.isfinite(outer)
    if seen.sum() >= 0.5 * len(outer) and (outer_black & seen).any():
        wrong = np.mean(outer[outer_black & seen] > mid)
        if wrong > 0.25:
            return (f"{wrong:.0%} of the outer row's squares that continue the grid's dark squares are light (no "
                    "outer row of squares: the grid is not the whole board)")
    # beyond the outer row: a white margin. A pattern that continues puts a dark square beyond
    # every light outer square; the margin is light there.
    beyond = _sample(gray, H, _ring(nx, ny, 1.3)[0], spacing)
    where = ~outer_black & np.isfinite(beyond)
    if where.sum() >= 0.5 * (~outer_black).sum() and where.any():
        cont = np.mean(beyond[where] < mid)
        if cont > 0.5:
            return (f"the chessboard pattern continues beyond the board's {nx + 1} x {ny + 1} squares on "
                    f"{cont:.0%} of its border (a larger grid, not the board with its white margin)")
    return ""

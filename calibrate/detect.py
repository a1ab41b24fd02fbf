"""Board detection in images, board pose by PnP, blur measure, parallel detection over many images.

``detect_board`` returns a :class:`recordings.model.Detection` (corner ids and pixel
coordinates in the board-frame numbering of :mod:`calibrate.board`) or None when the board is
not found. ``detector_params`` is a plain mapping of settings: any attribute name of
``cv2.aruco.DetectorParameters`` (e.g. ``adaptiveThreshWinSizeMax``, ``cornerRefinementMethod``)
or of ``cv2.aruco.CharucoParameters`` (e.g. ``minMarkers``, ``tryRefineMarkers``), plus for
chessboards only ``chessboard_flags`` (``findChessboardCornersSB`` flags, see
:mod:`calibrate.chessboard`), and for both ``refine_window`` (see below) and ``fallbacks``
(default true). A name that does not apply, or a value OpenCV refuses, is a
``CalibrationInputError`` naming the valid names or values.

Every real view: when the configured detector finds no board, fallbacks are tried
(:class:`BoardDetector`); ``Detection.detector`` names the one that found it, and
:func:`detection_warnings` says which views needed one.

Chessboard corners (``findChessboardCornersSB`` or the classic fallback) are refined with
``cv2.cornerSubPix`` (half-window a quarter of the local corner spacing: 0.25 -> 0.03 px on rendered views).
ChArUco corners are refined again with ``cv2.cornerSubPix`` in a window that stays inside the
white margin between a chessboard corner and the neighbouring markers (half-size: the margin
in pixels from the local corner spacing, kept a blur's width (1 px) clear of the markers beyond
4 px: ``min(margin, 0.75 margin + 1)``, 2..10 px). OpenCV's own refinement window stops short
of the nearest marker corner, which lies diagonally, so once the margin exceeds ~5 px it reaches
past the markers' edges: on rendered close views that biased corners by 0.3-0.6 px; the
margin-bounded window brings them to ~0.03 px. Where OpenCV's window is no larger than ours
(small, distant boards) its corners are kept as they are: re-refining them only adds noise (a
window of half the margin, tried before, was worse than OpenCV's own in most views below 45 px
corner spacing; tests/test_detect.py checks both regimes).
``refine_window``: ``"auto"`` (default), a fixed half-size in pixels, or 0 to keep OpenCV's
corners as detected.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from hybrid_handeye.calibrate.board import make_board, object_points
from hybrid_handeye.calibrate.detector_settings import (
    CHARUCO_VARIANTS,
    LEGACY,
    OWN_KEYS,
    check_detector_params,
    make_charuco_detector,
    settings_text,
    switch,
)
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.recordings.model import Detection
from hybrid_handeye.recordings.rig import BoardSpec

MIN_CORNERS = 4
SMALLEST_MARKER_RATE = min(float(v.get("minMarkerPerimeterRate", 1.0)) for v in CHARUCO_VARIANTS)


@dataclass(frozen=True)
class ViewResult:
    """One view's detection (None: the board is not found) and, when a grid was found but refused
    as not the board, why (for the user: the view is dropped with that reason)."""

    detection: Detection | None
    refused: str = ""
    unreadable: bool = False  # the image could not be decoded
    image_size: tuple[int, int] | None = None  # (width, height) of the image detected in


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    elif image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3:
        image = image[..., 0]
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image >> 8).astype(np.uint8)
        else:
            image = np.clip(image, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)


class BoardDetector:
    """Reusable detector for one board spec (thread-local OpenCV detector objects).

    The configured detector runs first; only when it finds no board (fewer than MIN_CORNERS
    corners) are the fallbacks tried (``fallbacks=false`` turns them off): for chessboards those
    of :mod:`calibrate.chessboard`, for ChArUco boards the :data:`CHARUCO_VARIANTS` settings and,
    when markers but no corners were found, the other ``legacy_pattern``. ``Detection.detector``
    names the detector that found the board; ``self.primary`` is the configured one's name."""

    def __init__(self, spec: BoardSpec, detector_params: dict | None = None):
        from hybrid_handeye.calibrate.chessboard import SB_DEFAULT, flag_text, parse_chessboard_flags

        self.spec = spec
        self.params = dict(detector_params or {})
        self._local = threading.local()
        check_detector_params(spec, self.params)
        self.fallbacks = switch(self.params.get("fallbacks", True), "fallbacks")
        self.quick = switch(self.params.get("quick_look", True), "quick_look")
        if self.params.get("refine_window", "auto") not in ("auto", "off", None, False):
            try:
                if float(self.params["refine_window"]) < 0:
                    raise ValueError
            except (TypeError, ValueError):
                raise CalibrationInputError(
                    f"detector setting refine_window={self.params['refine_window']!r} must be auto, 0 (keep "
                    "OpenCV's corners) or a half-window in pixels.") from None
        if spec.type == "chessboard":
            self.flags = parse_chessboard_flags(self.params.get("chessboard_flags", SB_DEFAULT))
            self.primary = f"findChessboardCornersSB({flag_text(self.flags)})"
            return
        self.primary = "CharucoDetector" + (f"({settings_text(self._given())})" if self._given() else "")
        own = {k: v for k, v in self.params.items() if k not in OWN_KEYS}
        self._variants: list[tuple[str, dict, bool]] = [(self.primary, own, False)]
        for extra in CHARUCO_VARIANTS:
            merged = {**own, **extra}
            self._variants.append((f"CharucoDetector({settings_text(merged)})", merged, False))
        if spec.squares[1] % 2 == 0:  # the legacy layout differs only for an even row count
            self._variants.append((f"CharucoDetector({LEGACY} {not spec.legacy_pattern})", own, True))
        make_charuco_detector(spec, own)  # fail early on a bad setting
        if own:  # a setting OpenCV only rejects while detecting: try it on a drawn board
            self(_drawn_board(spec))

    def _given(self) -> dict:
        return {k: v for k, v in self.params.items() if k not in OWN_KEYS}

    def _charuco(self, k: int = 0):
        import dataclasses

        dets = getattr(self._local, "dets", None)
        if dets is None:
            dets = self._local.dets = {}
        if k not in dets:
            _, params, legacy = self._variants[k]
            spec = dataclasses.replace(self.spec, legacy_pattern=not self.spec.legacy_pattern) if legacy else self.spec
            dets[k] = make_charuco_detector(spec, params)
        return dets[k]

    def __call__(self, image: np.ndarray) -> Detection | None:
        return self.detect(image).detection

    def detect(self, image: np.ndarray) -> ViewResult:
        """The board in ``image`` after the quick look (:mod:`calibrate.quick_look`; off with
        ``quick_look=false``): the accurate detector and its fallbacks on the board's region only,
        nothing where the quick look sees no board."""
        import cv2
        from hybrid_handeye.calibrate import quick_look

        gray = _gray(image)
        roi = None
        if self.quick:
            why = ""
            try:
                if self.spec.type == "chessboard":
                    roi, why = quick_look.chessboard_roi(gray, *self.spec.inner_corners)
                else:
                    roi = quick_look.charuco_roi(gray, self.spec, self._aruco())
            except cv2.error as exc:
                msg = str(exc).strip().splitlines()[-1]
                raise CalibrationInputError(
                    f"OpenCV's detector refused the detector settings ({settings_text(self._given())}): {msg}. "
                    "Fix or drop the --detector-param values.") from None
            if roi is None:
                return ViewResult(None, why)
        if self.spec.type == "chessboard":
            return self._chessboard(gray, roi)
        return ViewResult(self._charuco_board(gray, roi))

    def _chessboard(self, gray: np.ndarray, roi) -> ViewResult:
        import cv2
        from hybrid_handeye.calibrate.chessboard import find_chessboard

        nx, ny = self.spec.inner_corners
        try:
            found = find_chessboard(gray, nx, ny, self.spec.squares, self.flags, self.fallbacks, roi)
        except cv2.error as exc:
            msg = str(exc).strip().splitlines()[-1]
            raise CalibrationInputError(
                f"OpenCV's chessboard detector refused the detector settings ({settings_text(self.params)}): "
                f"{msg}. Fix or drop the --detector-param values.") from None
        if found.corners is None:
            return ViewResult(None, found.refused)
        ids = np.arange(len(found.corners))
        px = self._refine(gray, ids, found.corners, 0.25, 15, always=found.kind == "classic")
        return ViewResult(Detection(corner_ids=ids, corners_px=px, detector=found.detector))

    def _charuco_board(self, gray: np.ndarray, roi) -> Detection | None:
        det, n_markers = self._detect_charuco(gray, 0, roi)
        if (det is not None and det.count >= MIN_CORNERS) or not self.fallbacks:
            return det
        rest = list(range(1, len(self._variants)))
        if n_markers >= 2 and self._variants[-1][2]:  # markers but no corners: the other legacy_pattern first
            rest = [rest[-1], *rest[:-1]]
        for k in rest:
            found, _ = self._detect_charuco(gray, k, roi)
            if found is not None and found.count >= MIN_CORNERS:
                return found
        return det

    def _aruco(self) -> tuple:
        """The ChArUco quick look's marker detectors: the configured settings (on the small copy) and
        the same with the smallest marker size any fallback accepts (at full size)."""
        import cv2

        dets = getattr(self._local, "aruco", None)
        if dets is None:
            own = self._variants[0][1]
            rate = min(float(own.get("minMarkerPerimeterRate", 0.03)), SMALLEST_MARKER_RATE)
            pair = (make_charuco_detector(self.spec, own), make_charuco_detector(
                self.spec, {**own, "minMarkerPerimeterRate": rate}))
            dets = self._local.aruco = tuple(cv2.aruco.ArucoDetector(d.getBoard().getDictionary(),
                                                                     d.getDetectorParameters()) for d in pair)
        return dets

    def _detect_charuco(self, gray: np.ndarray, k: int, roi=None) -> tuple[Detection | None, int]:
        """``(detection or None, markers found)`` with detector variant ``k`` in ``roi`` (x0, y0,
        x1, y1; None: the whole image); corners in full-image pixels (the crop's offset added)."""
        import cv2

        x0, y0, x1, y1 = roi or (0, 0, gray.shape[1], gray.shape[0])
        crop = gray if roi is None else np.ascontiguousarray(gray[y0:y1, x0:x1])
        try:
            corners, ids, _marker_corners, marker_ids = self._charuco(k).detectBoard(crop)
        except cv2.error as exc:
            msg = str(exc).strip().splitlines()[-1]
            raise CalibrationInputError(
                f"OpenCV's ChArUco detector refused the detector settings ({settings_text(self._variants[k][1])}): "
                f"{msg}. Fix or drop the --detector-param values.") from None
        mids = np.zeros(0, dtype=int) if marker_ids is None else np.asarray(marker_ids).reshape(-1).astype(int)
        if corners is None or ids is None or len(ids) == 0:
            return None, len(mids)
        ids = np.asarray(ids).reshape(-1).astype(int)
        px = np.asarray(corners, dtype=float).reshape(-1, 2) + (x0, y0)
        frac = (self.spec.square_length_m - self.spec.marker_length_m) / (2 * self.spec.square_length_m)
        px = self._refine(gray, ids, px, frac, 10, margin_rule=True)
        return Detection(corner_ids=ids, corners_px=px, marker_ids=mids, detector=self._variants[k][0]), len(mids)

    def _refine(self, gray: np.ndarray, ids: np.ndarray, px: np.ndarray, frac: float, max_win: int,
                margin_rule: bool = False, always: bool = False) -> np.ndarray:
        """cornerSubPix with a half-window of ``frac`` x the local corner spacing (2..max_win px);
        ``margin_rule``: ``frac`` x spacing is the white margin to the markers, the window is
        ``min(margin, 0.75 margin + 1 px)``, and corners where OpenCV's own window was no larger
        are kept as OpenCV refined them. ``always``: refine even with ``refine_window`` 0 (the classic
        chessboard detector's corners are not sub-pixel)."""
        import cv2

        setting = self.params.get("refine_window", "auto")
        if setting in (0, "0", "off", None, False):
            setting = "auto" if always else 0
        if setting == 0 or len(ids) < 2:
            return px
        if setting == "auto":
            nx = self.spec.inner_corners[0]
            where = {int(i): k for k, i in enumerate(ids)}
            local = np.full(len(ids), np.inf)
            for k, i in enumerate(ids):  # spacing to the nearest detected grid neighbour
                for j in (i - 1, i + 1):
                    if j in where and j // nx == i // nx:
                        local[k] = min(local[k], np.linalg.norm(px[where[j]] - px[k]))
                for j in (i - nx, i + nx):
                    if j in where:
                        local[k] = min(local[k], np.linalg.norm(px[where[j]] - px[k]))
            m = m_margin = frac * local
            if margin_rule:  # up to the margin, a blur's width (~1 px) short of the markers beyond 4 px
                m = np.minimum(m, 0.75 * m + 1.0)
            win = np.clip(np.floor(m), 2, max_win)
            win[~np.isfinite(local)] = 2
            if margin_rule:
                # OpenCV's own window stops short of the nearest marker corner (on the diagonal, sqrt(2) x
                # the margin away); where it is no larger than ours it stayed clear of the markers, and its
                # corner stays as detected (re-refining those only adds noise)
                w_cv = np.floor(np.sqrt(2.0) * m_margin - 1.0)
                win[(w_cv <= win) & np.isfinite(local)] = 0
        else:
            win = np.full(len(ids), int(setting))
        out = px.copy()
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
        for w in np.unique(win[win > 0]):
            sel = np.nonzero(win == w)[0]
            pts = px[sel].astype(np.float32).reshape(-1, 1, 2)
            ref = cv2.cornerSubPix(gray, pts, (int(w), int(w)), (-1, -1), crit).reshape(-1, 2)
            ok = np.linalg.norm(ref - px[sel], axis=1) < max(2.0, float(w))  # never jump to another feature
            out[sel[ok]] = ref[ok]
        return out


def _drawn_board(spec: BoardSpec) -> np.ndarray:
    """A small frontal image of the board (for checking detector settings)."""
    px = 24
    size = (spec.squares[0] * px + px, spec.squares[1] * px + px)
    return make_board(spec).generateImage(size, marginSize=px // 2, borderBits=1)


def detection_warnings(detections: Sequence[Detection | None], detector: BoardDetector, where: str) -> list[str]:
    """Say which views of ``where`` only a fallback detector found (and when that was the other
    legacy_pattern, that the rig file's is likely wrong)."""
    by: dict[str, int] = {}
    for d in detections:
        if d is not None and d.detector and d.detector != detector.primary:
            by[d.detector] = by.get(d.detector, 0) + 1
    if not by:
        return []
    found = sum(1 for d in detections if d is not None)
    out = [f"{sum(by.values())} of the {found} views of {where} in which the board was found were found only by a "
           f"fallback detector ({'; '.join(f'{n} x{k}' for n, k in by.items())}), not by {detector.primary} (the "
           "fallbacks run only where it fails)."]
    legacy = sum(k for n, k in by.items() if LEGACY in n)
    if legacy:
        flipped = str(not detector.spec.legacy_pattern).lower()
        out.append(f"{legacy} views of {where} showed markers but no corners with board.legacy_pattern "
                   f"{str(detector.spec.legacy_pattern).lower()} and were found with the other layout: the printed "
                   f"board looks like the other pattern; set board.legacy_pattern: {flipped} in the rig file.")
    return out


def detect_board(image: np.ndarray, spec: BoardSpec, detector_params: dict | None = None) -> Detection | None:
    """Board corners in ``image`` (grey or BGR), or None when the board is not found."""
    return BoardDetector(spec, detector_params)(image)


def _markers(gray: np.ndarray, dictionary) -> np.ndarray:
    import cv2

    _, ids, _ = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters()).detectMarkers(gray)
    return np.zeros(0, dtype=int) if ids is None else np.asarray(ids).reshape(-1).astype(int)


def diagnose_board(images: Iterable, spec: BoardSpec) -> str:
    """Why the board of ``spec`` is not found in ``images`` (a few decoded images in which it was
    expected), as one sentence naming the rig-file key to fix; "" when no cause is recognised.

    Tries the other legacy_pattern setting, looks for markers of the spec's dictionary (found but
    no corners: squares or legacy_pattern are wrong), of the other predefined dictionaries (the
    dictionary is wrong), and for a ChArUco board where a chessboard is configured."""
    import dataclasses

    import cv2
    from hybrid_handeye.calibrate.board import dictionary

    grays = [_gray(im) for im in images if im is not None]
    if not grays:
        return ""
    if spec.type == "chessboard":
        ch = dataclasses.replace(spec, type="charuco", marker_length_m=spec.marker_length_m or 0.75
                                 * spec.square_length_m)
        for name in ("DICT_4X4_50", "DICT_5X5_100", "DICT_6X6_250", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL"):
            if any(len(_markers(g, dictionary(dataclasses.replace(ch, dictionary=name)))) >= 4 for g in grays):
                return ("the images show ArUco markers, so the printed board looks like a ChArUco board: set "
                        "board.type to charuco (with marker_length_m and dictionary) in the rig file.")
        return ("no chessboard of board.squares " + f"{list(spec.squares)} (squares across, down) was found; check "
                "the squares in the rig file (count squares, not inner corners) and that the whole board is in view.")
    flipped = dataclasses.replace(spec, legacy_pattern=not spec.legacy_pattern)
    det = BoardDetector(flipped)
    if any((d := det(g)) is not None and d.count >= MIN_CORNERS for g in grays):
        return (f"the board is found with board.legacy_pattern: {str(flipped.legacy_pattern).lower()} (boards "
                "printed by OpenCV < 4.6 and some vendors use the legacy pattern); set it in the rig file.")
    own = [_markers(g, dictionary(spec)) for g in grays]
    n_board = len(make_board(spec).getIds())
    best = max(own, key=len)
    if len(best) >= 4:
        beyond = best[best >= n_board]
        more = (f" (marker ids up to {int(best.max())} were seen, but {list(spec.squares)} squares hold only ids "
                f"0..{n_board - 1})" if len(beyond) else "")
        return (f"{len(best)} markers of {spec.dictionary} were found but no chessboard corners between them{more}: "
                "board.squares (squares across, down) or board.legacy_pattern does not match the printed board; "
                "count the squares and try the other legacy_pattern setting in the rig file.")
    codes = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)
    for name in codes:
        if name == spec.dictionary:
            continue
        other = dataclasses.replace(spec, dictionary=name)
        if any(len(_markers(g, dictionary(other))) >= 4 for g in grays):
            return (f"no markers of {spec.dictionary} were found, but markers of {name} were: board.dictionary in "
                    "the rig file does not match the printed board (a larger dictionary of the same family, "
                    f"e.g. {name.rsplit('_', 1)[0]}_1000, also fits).")
    return ""


def _collinear(pts: np.ndarray) -> bool:
    """True when planar board points (z = 0) lie on one line."""
    c = pts[:, :2] - pts[:, :2].mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return bool(sv[1] <= 1e-6 * max(sv[0], 1e-12))


def estimate_pose(detection: Detection | None, spec: BoardSpec, K: np.ndarray, dist: np.ndarray | None):
    """``(T_cam_board 4x4, rms_px)`` by PnP (IPPE, then iterative refinement), or None when the
    detection has fewer than 4 corners or they are collinear."""
    import cv2

    if detection is None or detection.count < MIN_CORNERS:
        return None
    ids_all, pts_all = object_points(spec)
    ids = np.asarray(detection.corner_ids, dtype=int)
    ok = (ids >= 0) & (ids < len(ids_all))
    obj = pts_all[ids[ok]]
    img = np.asarray(detection.corners_px, dtype=float)[ok]
    if len(obj) < MIN_CORNERS or _collinear(obj):
        return None
    K = np.asarray(K, dtype=float)
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).ravel()
    obj32 = obj.reshape(-1, 1, 3)
    img32 = img.reshape(-1, 1, 2)
    try:
        ok1, rvec, tvec = cv2.solvePnP(obj32, img32, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok1:
            return None
        ok2, rvec, tvec = cv2.solvePnP(obj32, img32, K, dist, rvec=rvec, tvec=tvec, useExtrinsicGuess=True,
                                       flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    if not ok2 or not np.all(np.isfinite(tvec)):
        return None
    proj, _ = cv2.projectPoints(obj32, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T, rms


def sharpness(image: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image: larger is sharper (blur rejection threshold
    is camera-dependent; a few tens means strongly blurred at typical exposure)."""
    import cv2

    return float(cv2.Laplacian(_gray(image), cv2.CV_64F).var())


def detect_views(images: Iterable, spec: BoardSpec, detector_params: dict | None = None,
                 workers: int | None = None,
                 loader: Callable | None = None, on_done: Callable[[], None] | None = None) -> list[Detection | None]:
    """Detect the board in many images (:func:`calibrate.detect_run.detect_all`, without a cache).

    ``images`` yields decoded arrays, encoded image bytes, or anything ``loader`` turns into an
    array (e.g. a path with ``loader=cv2.imread``). Returns one Detection or None per input, in
    order. ``workers=None`` uses every core. ``on_done()`` is called after each image (progress).
    """
    from hybrid_handeye.calibrate.detect_run import detect_all

    return [r.detection for r in detect_all(images, spec, detector_params, workers, loader, on_done)]

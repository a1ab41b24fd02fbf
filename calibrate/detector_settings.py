"""Detector settings (``--detector-param KEY=VALUE``, ``capture.detector``): checked against the
board type and OpenCV's parameter objects, and the ChArUco detector built from them.

A chessboard takes ``chessboard_flags`` (:mod:`calibrate.chessboard`), ``refine_window`` and
``fallbacks``; a ChArUco board any attribute of ``cv2.aruco.DetectorParameters`` or
``cv2.aruco.CharucoParameters`` (a value may name an OpenCV constant, e.g.
``CORNER_REFINE_SUBPIX``), ``refine_window`` and ``fallbacks``. Anything else is a
``CalibrationInputError`` that lists the valid names.
"""

from __future__ import annotations

from hybrid_handeye.calibrate.board import make_board
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.recordings.rig import BoardSpec

OWN_KEYS = ("refine_window", "fallbacks", "quick_look")  # settings of this module, for every board type
# ChArUco fallbacks, each on top of the given settings, tried when the given settings find fewer
# than MIN_CORNERS corners: larger / finer adaptive-threshold windows (large, close markers; uneven
# light), smaller markers (distant boards), corners interpolated next to a single marker, marker
# corners refined to sub-pixel before the corners are interpolated
CHARUCO_VARIANTS: tuple[dict, ...] = (
    {"adaptiveThreshWinSizeMax": 53, "adaptiveThreshWinSizeStep": 4},
    {"adaptiveThreshWinSizeMin": 3, "adaptiveThreshWinSizeMax": 15, "adaptiveThreshWinSizeStep": 2,
     "minMarkerPerimeterRate": 0.01},
    {"adaptiveThreshConstant": 2.0, "adaptiveThreshWinSizeMax": 33},
    {"cornerRefinementMethod": "CORNER_REFINE_SUBPIX", "minMarkers": 1, "tryRefineMarkers": True},
)
LEGACY = "legacy pattern"


def _aruco_names() -> tuple[list[str], list[str]]:
    import cv2

    def public(obj):
        return sorted(n for n in dir(obj) if not n.startswith("_") and not callable(getattr(obj, n)))

    return public(cv2.aruco.DetectorParameters()), public(cv2.aruco.CharucoParameters())


def check_detector_params(spec: BoardSpec, params: dict) -> None:
    """Refuse setting names that do not apply to the board type, naming the valid ones."""
    import difflib

    if spec.type == "chessboard":
        valid = ["chessboard_flags", *OWN_KEYS]
        for key in params:
            if key not in valid:
                raise CalibrationInputError(
                    f"detector setting {key!r} does not apply to a chessboard board; a chessboard takes "
                    f"{', '.join(valid)} (chessboard_flags: cv2.findChessboardCornersSB flags, e.g. 48; fallbacks, "
                    "quick_look: true/false; refine_window: auto, 0 or a half-window in pixels).")
        return
    det_names, ch_names = _aruco_names()
    for key in params:
        if key in OWN_KEYS or key in det_names or key in ch_names:
            continue
        if key == "chessboard_flags":
            raise CalibrationInputError("detector setting chessboard_flags applies to chessboard boards only; the "
                                        "rig's board is a ChArUco board (drop the setting).")
        close = difflib.get_close_matches(key, det_names + ch_names + list(OWN_KEYS), n=1)
        raise CalibrationInputError(
            f"detector setting {key!r} is not a cv2.aruco.DetectorParameters or CharucoParameters attribute"
            + (f" (did you mean {close[0]}?)" if close else "") + "; valid names: "
            f"{', '.join(det_names)} (cv2.aruco.DetectorParameters); {', '.join(ch_names)} "
            f"(cv2.aruco.CharucoParameters); {', '.join(OWN_KEYS)}.")


def make_charuco_detector(spec: BoardSpec, detector_params: dict | None):
    import cv2

    board = make_board(spec)
    det_p = cv2.aruco.DetectorParameters()
    ch_p = cv2.aruco.CharucoParameters()
    for key, value in (detector_params or {}).items():
        if key in ("chessboard_flags", *OWN_KEYS):
            continue
        target = det_p if hasattr(det_p, key) else ch_p if hasattr(ch_p, key) else None
        if target is None:
            check_detector_params(spec, {key: value})
        value = _constant(key, value)
        try:
            setattr(target, key, type(getattr(target, key))(value))
        except (TypeError, ValueError, OverflowError, cv2.error) as exc:
            raise CalibrationInputError(
                f"detector setting {key}={value!r} is not accepted by OpenCV ({exc}); give a value of the "
                f"setting's type ({type(getattr(target, key)).__name__}).") from None
    return cv2.aruco.CharucoDetector(board, ch_p, det_p)


def _constant(key: str, value):
    """A detector setting's value; a name such as ``CORNER_REFINE_SUBPIX`` is OpenCV's constant."""
    import cv2

    if not isinstance(value, str):
        return value
    for mod in (cv2.aruco, cv2):
        code = getattr(mod, value, None)
        if isinstance(code, int) and not isinstance(code, bool):
            return code
    consts = sorted(n for n in dir(cv2.aruco) if n.startswith("CORNER_REFINE_"))
    raise CalibrationInputError(f"detector setting {key}={value!r}: the value must be a number, true/false or the "
                                f"name of an OpenCV constant (e.g. {', '.join(consts)}).")


def settings_text(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items()) or "the defaults"


def switch(value, key: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, int | float) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.lower() in ("on", "off", "true", "false", "yes", "no"):
        return value.lower() in ("on", "true", "yes")
    raise CalibrationInputError(f"detector setting {key}={value!r} must be true or false.")

"""Camera intrinsics as a rig file or a recording gives them: image size, pinhole matrix K and
OpenCV distortion coefficients, with the one parser of the contract's ``{size, K, dist}`` mapping.

Ground floor: imports no layer, so the rig file (``recordings.rig``) and the simulated camera
(``drivers.sim.camera``) read intrinsics the same way, each raising its own error class.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from hybrid_handeye.settings import SettingsError, parse_section, setting

DIST_LENGTHS = (4, 5, 8, 12, 14)  # OpenCV's distortion models


def _pixels(v: tuple) -> tuple[int, int]:
    if any(x != int(x) for x in v):
        raise ValueError(f"must be [width, height] in whole pixels, got {list(v)!r}.")
    return int(v[0]), int(v[1])


def _camera_matrix(v) -> np.ndarray:
    try:
        K = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"must be a 3x3 camera matrix of numbers, got {v!r:.80}.") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"must be a 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with positive "
                         f"fx, fy, got {v!r:.80}.")
    return K


def _distortion(v) -> np.ndarray:
    try:
        dist = np.asarray(v, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"must be a list of numbers, got {v!r:.80}.") from None
    if len(dist) not in DIST_LENGTHS or not np.all(np.isfinite(dist)):
        raise ValueError(f"must have {', '.join(map(str, DIST_LENGTHS[:-1]))} or {DIST_LENGTHS[-1]} finite values "
                         f"(OpenCV's order), got {len(dist)}.")
    return dist


@dataclass(frozen=True)
class CameraIntrinsics:
    """A camera's intrinsics; as a ``{size, K, dist}`` mapping parsed by :func:`parse_intrinsics`
    (``dist`` defaults to five zeros)."""

    size: tuple[float, float] = setting(lo=1, convert=_pixels, help="[width, height] in pixels")  # whole numbers
    K: Any = setting(convert=_camera_matrix, help="the 3x3 camera matrix")  # 3x3 np.ndarray
    dist: Any = setting((0.0, 0.0, 0.0, 0.0, 0.0), convert=_distortion)  # (n,) np.ndarray, n in DIST_LENGTHS

    def __post_init__(self):
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float))
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=float).ravel())

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    def to_dict(self) -> dict:
        return {"size": list(self.size), "K": self.K.tolist(), "dist": self.dist.tolist()}

    def gazebo_centre(self) -> tuple[float, float] | None:
        """Gazebo's camera plugin reports the principal point ``((w + 1) / 2, (h + 1) / 2)``, while
        the images it renders are centred at ``((w - 1) / 2, (h - 1) / 2)`` in OpenCV's pixel
        convention (pixel centres at whole numbers): one pixel off in each axis. That centre when
        this K's principal point is exactly Gazebo's (a calibrated camera's never is), else None."""
        w, h = self.size
        cx, cy = float(self.K[0, 2]), float(self.K[1, 2])
        if abs(cx - (w + 1) / 2) > 1e-6 or abs(cy - (h + 1) / 2) > 1e-6:
            return None
        return (w - 1) / 2, (h - 1) / 2


def parse_intrinsics(d, where: str, error: type[Exception] = SettingsError) -> CameraIntrinsics:
    """``d`` (``{size: [w, h], K: 3x3, dist: [...]}``) as :class:`CameraIntrinsics` (the validator
    kit's rules: a pixel count is a whole number, an unknown key is an error); raises ``error``
    with a message opened by ``where``."""
    if not isinstance(d, dict):
        raise error(f"{where}: intrinsics must be a mapping with size, K and dist.")
    return parse_section(CameraIntrinsics, d, where, error=error, prefix="intrinsics.")


__all__ = ["DIST_LENGTHS", "CameraIntrinsics", "parse_intrinsics"]

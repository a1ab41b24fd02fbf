"""The acquisition's own board detections, stored in the recording's detection cache
(recordings/detection_cache.py), so the first offline ``calibrate`` of the recording finds them
there instead of detecting every view again.

An entry is exactly what the offline detection of the stored image gives: it is written only for
an 8-bit grey image stored as PNG (lossless: the offline decode returns the pixels the capture
detected in), keyed by the SHA-256 of the bytes written to the recording and by the detector
setup text of calibrate.detect_run (board, the capture's detector settings, versions), so an
offline run with other detector settings, another board or another version misses and detects.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hybrid_handeye.calibrate.detect_run import setup_text
from hybrid_handeye.recordings.detection_cache import CachedView, DetectionCache, image_key


class DetectionPrefill:
    """``seen`` each detection as the capture makes it, ``written`` each sample's stored image
    bytes (as the recording writer returns them), ``save`` at the end of the session."""

    def __init__(self, recording: str | Path, board_spec, detector_params: dict):
        self.cache = DetectionCache(recording)
        self.setup = setup_text(board_spec, dict(detector_params))
        self._seen: dict[tuple[str, int], tuple[object, tuple[int, int]]] = {}

    def seen(self, camera: str, host_time_ns: int, image: np.ndarray, result) -> None:
        """The capture's ViewResult for ``image`` (kept only for a grey 8-bit image)."""
        if image.dtype == np.uint8 and image.ndim == 2:
            self._seen[(camera, int(host_time_ns))] = (result, (int(image.shape[1]), int(image.shape[0])))

    def written(self, sample, stored: dict[str, tuple[bytes, str]]) -> None:
        """``stored``: {camera: (the image bytes written, their format)} of ``sample``."""
        for cam, (data, fmt) in stored.items():
            hit = self._seen.get((cam, int(sample.views[cam].host_time_ns)))
            if hit is not None and fmt == "png":
                result, size = hit
                self.cache.put(image_key(data), self.setup, CachedView(result.detection, result.refused, size))
        self._seen.clear()  # views captured but not written (a retried or rejected move) are dropped

    def save(self) -> None:
        self.cache.save()

"""Detecting the board in many views: the detection cache first, then the views it does not hold
in parallel worker processes (one per core by default, ``--workers``), results stored back.

Workers are forked processes (they inherit the detector and the image loader, so nothing has to be
pickled but the results); where fork is not available, or other threads run in this process
(forking them is unsafe), threads are used instead (OpenCV releases the GIL in its detectors).
Either way OpenCV's own threading is off inside the workers so they do not oversubscribe the cores.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import threading
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
from hybrid_handeye.calibrate.detect import BoardDetector, ViewResult
from hybrid_handeye.recordings.detection_cache import CachedView, DetectionCache
from hybrid_handeye.recordings.rig import BoardSpec

# Bump whenever the detection code changes what it returns for an image: a cache written by
# another detector version then misses.
DETECTOR_VERSION = 3

_JOB: tuple | None = None  # (detector, loader, items) of the running detection, inherited by forked workers


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def setup_text(spec: BoardSpec, params: dict) -> str:
    """Everything a detection depends on besides the image, as the cache's key text."""
    import cv2
    from hybrid_handeye import __version__

    board = {k: getattr(spec, k) for k in ("type", "squares", "square_length_m", "marker_length_m", "dictionary",
                                            "legacy_pattern") if hasattr(spec, k)}
    settings = json.dumps({str(k): params[k] for k in sorted(params)}, default=str)
    return (f"board {json.dumps(board, default=str)}; settings {settings}; detector {DETECTOR_VERSION}; "
            f"hybrid-handeye {__version__}; OpenCV {cv2.__version__}")


def _one(k: int) -> ViewResult:
    import cv2

    detector, loader, items = _JOB
    img = loader(items[k]) if loader is not None else items[k]
    if isinstance(img, bytes | bytearray | memoryview):
        img = cv2.imdecode(np.frombuffer(img, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        return ViewResult(None, unreadable=True)
    r = detector.detect(img)
    return ViewResult(r.detection, r.refused, image_size=(int(img.shape[1]), int(img.shape[0])))


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)


def _run(todo: list[int], workers: int, on_done) -> dict[int, ViewResult]:
    out: dict[int, ViewResult] = {}

    def done(k: int, r: ViewResult) -> None:
        out[k] = r
        if on_done is not None:
            on_done()

    if workers == 1 or len(todo) <= 1:
        for k in todo:
            done(k, _one(k))
        return out
    import cv2

    n = min(workers, len(todo))
    forkable = "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1
    if forkable:
        pool = ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_worker_init)
    else:
        pool = ThreadPoolExecutor(max_workers=n)
    old = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for k, r in zip(todo, pool.map(_one, todo, chunksize=1)):
            done(k, r)
    except BaseException:  # a bad image (a user error) or an interrupt: do not wait for the other views
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        cv2.setNumThreads(old)
    return out


def detect_all(items: Iterable, spec: BoardSpec, detector_params: dict | None = None, workers: int | None = None,
               loader: Callable | None = None, on_done: Callable[[], None] | None = None,
               cache: DetectionCache | None = None, key: Callable | None = None) -> list[ViewResult]:
    """One :class:`ViewResult` per item, in order. ``items``: decoded arrays, encoded image bytes, or
    anything ``loader`` turns into an array (it may return None: unreadable). With ``cache`` and
    ``key`` (item -> the image's :func:`recordings.detection_cache.image_key`) views the cache holds
    for this setup are not detected again, and the others are stored in it (the caller saves it)."""
    global _JOB
    items_l: Sequence = list(items)
    params = dict(detector_params or {})
    detector = BoardDetector(spec, params)
    workers = default_workers() if workers is None else max(1, int(workers))
    setup = setup_text(spec, params)
    keys = [key(it) for it in items_l] if cache is not None and key is not None else None
    results: dict[int, ViewResult] = {}
    todo = []
    for k in range(len(items_l)):
        hit = cache.get(keys[k], setup) if keys is not None else None
        if hit is None:
            todo.append(k)
            continue
        results[k] = ViewResult(hit.detection, hit.refused, image_size=hit.image_size)
        if on_done is not None:
            on_done()
    _JOB = (detector, loader, items_l)
    try:
        fresh = _run(todo, workers, on_done)
    finally:
        _JOB = None
    for k, r in fresh.items():
        results[k] = r
        if keys is not None and not r.unreadable:
            cache.put(keys[k], setup, CachedView(r.detection, r.refused, r.image_size))
    return [results[k] for k in range(len(items_l))]

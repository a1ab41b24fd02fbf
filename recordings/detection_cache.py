"""The detection cache: board detections of an input's images, kept beside the input so a second
``calibrate`` of the same recording or capture folder skips detection. The one module that writes
and reads its files.

Where: ``.handeye-cache/detections.txt`` in a capture folder, ``.handeye-cache/<name>.detections.txt``
next to a recording; when that place cannot be written (a read-only input), the user's cache
directory (``$XDG_CACHE_HOME`` or ``~/.cache``, ``hybrid-handeye/detections/``), and the cache
says so (:attr:`DetectionCache.notes`).

Key: the SHA-256 of the image's encoded bytes and the *setup*, a text the caller builds from
everything the detection depends on (board, detector settings, detector and OpenCV versions);
a changed image, setting or version misses. A view is stored with its detection (ids, corners,
markers, detector name) or none, why a grid was refused, and the image's size.

Format: a first line ``hybrid-handeye detection cache <FORMAT> sha256=<hex>`` (the hash of the
rest), then JSON ``{"setups": {id: text}, "views": {image hash: {setup id: entry}}}``; floats are
written with Python's shortest round-trip repr, so a cached detection is bit-identical to the
detection stored. A file that is damaged (hash, JSON or an entry's form) is ignored with a
warning and rewritten on save; it never stops a solve.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hybrid_handeye.recordings.model import Detection

FORMAT = 1
MAGIC = "hybrid-handeye detection cache"
DIR = ".handeye-cache"
MAX_VIEWS = 50_000  # images kept per file (the oldest setups' entries go first)


@dataclass(frozen=True)
class CachedView:
    """One image's stored outcome: the detection (None: no board) and why a grid was refused."""

    detection: Detection | None
    refused: str = ""
    image_size: tuple[int, int] | None = None  # (width, height)


def image_key(data: bytes) -> str:
    return hashlib.sha256(bytes(data)).hexdigest()


def _setup_id(setup: str) -> str:
    return hashlib.sha256(setup.encode()).hexdigest()[:16]


def _user_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hybrid-handeye" / "detections"


def locations(input_path: str | Path) -> tuple[Path, Path]:
    """``(beside the input, in the user's cache directory)`` for ``input_path``."""
    p = Path(input_path).resolve()
    beside = p / DIR / "detections.txt" if p.is_dir() else p.parent / DIR / f"{p.name}.detections.txt"
    user = _user_dir() / f"{hashlib.sha256(str(p).encode()).hexdigest()[:16]}-{p.name}.detections.txt"
    return beside, user


def _encode(view: CachedView) -> dict:
    d = view.detection
    size = None if view.image_size is None else [int(v) for v in view.image_size]
    if d is None:
        return {"none": True, "refused": view.refused, "size": size}
    return {"size": size, "ids": np.asarray(d.corner_ids, dtype=int).tolist(),
            "px": np.asarray(d.corners_px, dtype=float).reshape(-1, 2).tolist(),
            "markers": np.asarray(d.marker_ids, dtype=int).reshape(-1).tolist(), "detector": d.detector}


def _decode(e) -> CachedView:
    """An entry back; ValueError when it is not in the form :func:`_encode` writes."""
    if not isinstance(e, dict):
        raise ValueError("entry is not an object")
    size = e.get("size")
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        raise ValueError("entry lacks the image size")
    if e.get("none") is True:
        if not isinstance(e.get("refused", ""), str):
            raise ValueError("refused is not text")
        return CachedView(None, e.get("refused", ""), (size[0], size[1]))
    ids, px, markers, name = e.get("ids"), e.get("px"), e.get("markers"), e.get("detector")
    if not (isinstance(ids, list) and isinstance(px, list) and isinstance(markers, list) and isinstance(name, str)):
        raise ValueError("entry lacks ids, px, markers or detector")
    if len(ids) != len(px) or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in ids + markers):
        raise ValueError("ids are not corner numbers")
    if not all(isinstance(p, list) and len(p) == 2 and all(isinstance(x, float | int) and not isinstance(x, bool)
                                                           and math.isfinite(x) for x in p) for p in px):
        raise ValueError("corners are not finite pixel pairs")
    det = Detection(corner_ids=np.asarray(ids, dtype=int), corners_px=np.asarray(px, dtype=float).reshape(-1, 2),
                    marker_ids=np.asarray(markers, dtype=int), detector=name)
    return CachedView(det, "", (size[0], size[1]))


def _read(path: Path) -> tuple[dict, dict]:
    """``(setups, views)`` of the file at ``path``; ValueError naming the damage."""
    raw = path.read_bytes()
    head, _, body = raw.partition(b"\n")
    parts = head.decode("utf-8", "replace").rsplit(" ", 2)
    if len(parts) != 3 or parts[0] != MAGIC or not parts[2].startswith("sha256="):
        raise ValueError("its first line is not a detection cache header")
    if parts[1] != str(FORMAT):
        raise ValueError(f"it is in format {parts[1]}, this version reads format {FORMAT}")
    if hashlib.sha256(body).hexdigest() != parts[2].removeprefix("sha256="):
        raise ValueError("its content does not match its checksum (cut off or changed)")
    data = json.loads(body.decode("utf-8"))
    setups, views = data.get("setups"), data.get("views")
    if not isinstance(setups, dict) or not isinstance(views, dict):
        raise ValueError("it lacks its setups or views")
    for per in views.values():
        if not isinstance(per, dict):
            raise ValueError("a view is not an object")
        for e in per.values():
            _decode(e)
    return setups, views


class DetectionCache:
    """The cache of one input. ``get``/``put`` by image hash and setup text; ``save()`` writes what
    was put (merged with what the file held). ``notes``: where it lives and anything the user
    should know (a damaged file ignored, a read-only input)."""

    def __init__(self, input_path: str | Path):
        self.beside, self.user = locations(input_path)
        self.notes: list[str] = []
        self.setups: dict[str, str] = {}
        self.views: dict[str, dict[str, dict]] = {}
        self.hits = 0
        self._dirty = False
        self.path = self.beside if self.beside.exists() or not self.user.exists() else self.user
        if self.path.exists():
            try:
                self.setups, self.views = _read(self.path)
            except (OSError, ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
                self.notes.append(f"detection cache {self.path} was ignored ({exc}); the images are detected "
                                  "again and the cache rewritten.")
                self.setups, self.views = {}, {}

    def get(self, key: str, setup: str) -> CachedView | None:
        e = self.views.get(key, {}).get(_setup_id(setup))
        if e is None:
            return None
        self.hits += 1
        return _decode(e)

    def put(self, key: str, setup: str, view: CachedView) -> None:
        sid = _setup_id(setup)
        self.setups[sid] = setup
        self.views.setdefault(key, {})[sid] = _encode(view)
        self._dirty = True

    def save(self) -> None:
        """Write the file (atomically) beside the input, or in the user's cache directory when the
        input's place cannot be written; a cache that cannot be written anywhere is a note."""
        if not self._dirty:
            return
        while len(self.views) > MAX_VIEWS:
            self.views.pop(next(iter(self.views)))
        body = json.dumps({"setups": self.setups, "views": self.views}, separators=(",", ":")).encode()
        text = f"{MAGIC} {FORMAT} sha256={hashlib.sha256(body).hexdigest()}\n".encode() + body
        errors = []
        for target in (self.beside, self.user):
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".detections-", suffix=".tmp")
                with os.fdopen(fd, "wb") as f:
                    f.write(text)
                os.replace(tmp, target)
            except OSError as exc:
                errors.append(f"{target.parent}: {exc.strerror or exc}")
                continue
            if target == self.user:
                self.notes.append(f"the input's folder cannot be written ({errors[0]}); detections are cached in "
                                  f"{target} instead.")
            self.path = target
            self._dirty = False
            return
        self.notes.append("detections could not be cached (" + "; ".join(errors) + "); the next calibrate detects "
                          "again.")


def describe(input_path: str | Path) -> str:
    """One line for ``handeye inspect``: where the input's detection cache is and what it holds."""
    beside, user = locations(input_path)
    path = beside if beside.exists() else user if user.exists() else None
    if path is None:
        return "none (the first `handeye calibrate` of this input writes one)"
    try:
        setups, views = _read(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        return f"{path}: damaged ({exc}); the next `handeye calibrate` ignores and rewrites it"
    per_setup = {sid: 0 for sid in setups}
    for per in views.values():
        for sid in per:
            per_setup[sid] = per_setup.get(sid, 0) + 1
    found = sum(1 for per in views.values() for e in per.values() if not e.get("none"))
    detail = "; ".join(f"{n} image(s) with {setups.get(sid, '?')}" for sid, n in per_setup.items())
    return (f"{path}: {len(views)} image(s), {found} detection(s) with the board, "
            f"{len(setups)} detector setup(s) ({detail})")

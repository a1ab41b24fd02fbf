"""The solve cache: a finished solve's CalibrationResult, kept so that a second ``calibrate`` of the
same input with the same options and the same software skips the solve (the rounds of bundle
adjustment, the jackknife, the validation's prediction) and writes the identical result. The
detections have their own cache (recordings/detection_cache.py). The one module that writes and
reads its files.

Key: SHA-256 over the input's bytes (a file's; a folder's every file, by its relative path, but
the detection cache's ``.handeye-cache``), the bytes of a rig file an option names (a bag's
``--rig``), the method, the initial guess, every solve option (the dataclasses' ``repr``; the
detection workers, the report switch and this cache's switch left out: they do not change the
result), and the software: hybrid-handeye's version with the SHA-256 of its own source (the
ground floor's, ``recordings/``'s and ``calibrate/``'s modules: an edited solver misses), and the
versions of Python, NumPy, SciPy and OpenCV. A change in any of them misses.

Where: ``$XDG_CACHE_HOME`` (or ``~/.cache``) ``/hybrid-handeye/solves/<key>.pickle``, never beside
the input: a pickle runs code when it is read, so only files this user's own runs wrote are read.
At most :data:`MAX_ENTRIES` files; the least recently used go first.

Format: a first line ``hybrid-handeye solve cache <FORMAT> sha256=<hex>`` (the hash of the rest),
then the pickled result. A damaged or unreadable file is a miss (the solve runs and rewrites it);
a cache directory that cannot be written only costs the saving.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import platform
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

FORMAT = 1
MAGIC = "hybrid-handeye solve cache"
MAX_ENTRIES = 32
SKIP_DIRS = (".handeye-cache",)  # the detection cache beside the input: written by the first run
_CHUNK = 1 << 20


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hybrid-handeye" / "solves"


def input_files(path: Path) -> list[Path]:
    """The files whose bytes key a solve of ``path``: the file itself, or every file of the folder
    (sorted, the detection cache's folder left out)."""
    if not path.is_dir():
        return [path]
    return sorted(p for p in path.rglob("*") if p.is_file() and not any(d in SKIP_DIRS for d in
                                                                         p.relative_to(path).parts))


def package_root() -> Path:
    return Path(__file__).resolve().parent.parent


def source_files(root: Path | None = None) -> list[Path]:
    """The modules a solve runs: the ground floor's, recordings/'s and calibrate/'s (``root``: the
    package folder, default this installation's)."""
    root = package_root() if root is None else Path(root)
    return sorted([*root.glob("*.py"), *(root / "recordings").rglob("*.py"), *(root / "calibrate").rglob("*.py")])


def software_text(root: Path | None = None) -> str:
    """The software a result depends on: the versions and the hash of :func:`source_files`."""
    import importlib.metadata

    import cv2
    import numpy as np
    from hybrid_handeye import __version__

    base = package_root() if root is None else Path(root)
    h = hashlib.sha256()
    for f in source_files(base):
        h.update(f.relative_to(base).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    try:
        scipy_version = importlib.metadata.version("scipy")
    except importlib.metadata.PackageNotFoundError:
        scipy_version = "none"
    return (f"hybrid-handeye {__version__} source {h.hexdigest()}; Python {platform.python_version()} "
            f"({sys.implementation.name}); NumPy {np.__version__}; SciPy {scipy_version}; OpenCV {cv2.__version__}")


def solve_key(input_path, method: str, initial_guess, options) -> str:
    """The key of a solve of ``input_path`` (the module docstring)."""
    import numpy as np

    path = Path(input_path)
    opts = replace(options, report=True, solve_cache=True, load=replace(options.load, workers=None))
    h = hashlib.sha256(f"{MAGIC} {FORMAT}\n{software_text()}\n{method!r}\n{opts!r}\n".encode())
    if initial_guess is not None:
        for M in initial_guess:
            h.update(np.ascontiguousarray(M, dtype=float).tobytes())
    rig = options.load.bag.rig
    files = [(f, f.relative_to(path).as_posix() if path.is_dir() else path.name) for f in input_files(path)]
    if rig is not None and Path(rig).is_file():
        files.append((Path(rig), "--rig"))
    for f, name in files:
        h.update(f"\n{name} {f.stat().st_size}\n".encode())
        with open(f, "rb") as fh:
            while chunk := fh.read(_CHUNK):
                h.update(chunk)
    return h.hexdigest()


class SolveCache:
    """The cache entry of one solve: :meth:`load` the stored result (None: a miss), :meth:`store`
    a new one. ``notes``: anything the user should know (a damaged entry ignored)."""

    def __init__(self, input_path, method: str, initial_guess, options, directory: Path | None = None):
        self.key = solve_key(input_path, method, initial_guess, options)
        self.dir = cache_dir() if directory is None else Path(directory)
        self.path = self.dir / f"{self.key}.pickle"
        self.notes: list[str] = []

    def load(self):
        """The stored CalibrationResult, or None."""
        try:
            raw = self.path.read_bytes()
        except OSError:
            return None
        head, _, body = raw.partition(b"\n")
        if head.decode("utf-8", "replace") != f"{MAGIC} {FORMAT} sha256={hashlib.sha256(body).hexdigest()}":
            self.notes.append(f"the solve cache entry {self.path} is damaged; solving again.")
            return None
        try:
            result = pickle.loads(body)
        except Exception as exc:  # a class changed shape since it was written: a miss
            self.notes.append(f"the solve cache entry {self.path} cannot be read ({type(exc).__name__}); "
                              "solving again.")
            return None
        os.utime(self.path)  # recently used: kept longest
        return result

    def store(self, result) -> None:
        """Write ``result`` (as it is now) under the key; the oldest entries beyond MAX_ENTRIES go."""
        body = pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL)
        head = f"{MAGIC} {FORMAT} sha256={hashlib.sha256(body).hexdigest()}\n".encode()
        tmp = None
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=".tmp-", suffix=".part")
            with os.fdopen(fd, "wb") as f:
                f.write(head + body)
            os.replace(tmp, self.path)
            tmp = None
            entries = sorted(self.dir.glob("*.pickle"), key=lambda p: p.stat().st_mtime)
            for old in entries[:max(0, len(entries) - MAX_ENTRIES)]:
                old.unlink(missing_ok=True)
        except OSError as exc:
            self.notes.append(f"the solve could not be cached in {self.dir} ({exc.strerror or exc}).")
        finally:
            if tmp is not None:
                Path(tmp).unlink(missing_ok=True)

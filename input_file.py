"""The one preflight of a file the user names (a rig file, a recording, a pose table, ...):
missing, a directory, unreadable, or not UTF-8 text, each refused with a message that names the
file, the problem and the fix.

Every function takes ``where`` (how messages name the file: ``"rig file /x/rig.yaml"``),
``fix`` (the sentence that says what to give instead) and ``error`` (the caller's layer's error
class, which it raises), as the settings kit does.
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

UNREADABLE_FIX = "Check the file's permissions (or copy it somewhere readable)."


def check_file(path: str | Path, where: str, fix: str, error: type[Exception], *,
               directory: str = "is a directory") -> Path:
    """``path`` as a Path when it names an existing file; ``directory``: how the message says
    that it is a directory ("is a directory, not an .mcap file")."""
    path = Path(path)
    if not path.exists():
        raise error(f"{where} does not exist. {fix}")
    if path.is_dir():
        raise error(f"{where} {directory}. {fix}")
    return path


def open_file(path: str | Path, where: str, fix: str, error: type[Exception], *,
              directory: str = "is a directory") -> BinaryIO:
    """``path`` opened for binary reading (the caller closes it), after :func:`check_file`."""
    return _read(path, where, fix, error, directory, lambda p: open(p, "rb"))  # noqa: SIM115 - the caller's with


def read_bytes(path: str | Path, where: str, fix: str, error: type[Exception], *,
               directory: str = "is a directory") -> bytes:
    """The bytes of ``path``, after :func:`check_file`."""
    return _read(path, where, fix, error, directory, lambda p: p.read_bytes())


def read_text(path: str | Path, where: str, fix: str, error: type[Exception], *,
              directory: str = "is a directory") -> str:
    """The UTF-8 text of ``path`` (universal line ends), after :func:`check_file`."""
    return _read(path, where, fix, error, directory, lambda p: p.read_text(encoding="utf-8"))


def _read(path, where: str, fix: str, error: type[Exception], directory: str, read):
    path = check_file(path, where, fix, error, directory=directory)
    try:
        return read(path)
    except UnicodeDecodeError:
        raise error(f"{where} is not UTF-8 text. {fix}") from None
    except OSError as exc:
        raise error(f"{where} cannot be read: {exc.strerror or exc}. {UNREADABLE_FIX}") from None


__all__ = ["UNREADABLE_FIX", "check_file", "open_file", "read_bytes", "read_text"]

"""The ``handeye`` console script: one dispatcher for every subcommand.

Each layer contributes its own subcommands through a ``register(subparsers)`` function in its
``commands`` module (``calibrate.commands``, ``recordings.commands``, ``drivers.commands``,
``acquire.commands``). A subcommand sets ``handler`` (``args -> int``) on its parser. Heavy
imports (OpenCV, depthai, scipy) happen inside handlers so ``handeye --help`` stays fast.

Exit status (docs/CONTRACT.md): 0 success, 2 bad input (a one-paragraph message, no
traceback), 1 any other failure.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
import textwrap

from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.settings import SettingsError

USER_ERRORS = (CalibrationInputError, DriverError, RecordingError, SessionError, SettingsError)

# Operating-system errors a user can fix (a path, a permission, a full disk): exit 2 with the fix.
OS_ERROR_FIXES = {
    errno.ENOENT: "Check the path and try again.",
    errno.EACCES: "Check the permissions, or choose a path you can read and write.",
    errno.EPERM: "Check the permissions, or choose a path you can read and write.",
    errno.EROFS: "That file system is read-only; choose another output path.",
    errno.EISDIR: "That path is a folder; give a file.",
    errno.ENOTDIR: "A part of that path is a file, not a folder; check the path.",
    errno.EEXIST: "That path already exists; remove it or choose another.",
    errno.ENOSPC: "The disk is full; free some space and run again (what was written before stays).",
}

COMMAND_MODULES = tuple(f"hybrid_handeye.{layer}.commands" for layer in ("acquire", "calibrate", "recordings",
                                                                         "drivers"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handeye",
        description="Simultaneous hand-eye calibration of wrist and fixed cameras (AXB = YC).",
    )
    parser.add_argument("--version", action=_Version, nargs=0, help="show the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked (importlib.metadata costs
    tens of milliseconds at every start otherwise)."""

    def __call__(self, parser, namespace, values, option_string=None):
        from hybrid_handeye.recordings.meta import software_version

        print(f"{parser.prog} {software_version()}")
        parser.exit()


def user_message(exc: BaseException, wrap: bool | None = None) -> str:
    """The message of a user error; wrapped at 100 columns for a terminal (``wrap=None``: when
    stderr is one), one line per paragraph for logs and scripts, which grep for its words."""
    text = str(exc).strip() or exc.__class__.__name__
    if wrap is None:
        wrap = sys.stderr.isatty()
    if not wrap:
        return text
    return "\n".join(textwrap.fill(p, 100, break_on_hyphens=False, break_long_words=False) for p in text.split("\n"))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args) or 0)
    except USER_ERRORS as exc:
        print(f"handeye {args.command}: error: {user_message(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"handeye {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (e.g. `handeye inspect REC | head`): not an error
        # worth a traceback. Point stdout at devnull so the interpreter's final flush is quiet.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:
        fix = OS_ERROR_FIXES.get(exc.errno)
        where = f": {exc.filename}" if exc.filename else ""
        what = exc.strerror or str(exc)
        print(f"handeye {args.command}: error: {what}{where}. {fix or 'See the message above.'}", file=sys.stderr)
        return 2 if fix else 1


if __name__ == "__main__":
    sys.exit(main())

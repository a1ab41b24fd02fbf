"""SIGTERM (a service manager, ``kill``) and SIGHUP (a closed terminal) end a session the way
Ctrl-C does: the arm is stopped with ``stopL``, the recording is finished and the way to
``--resume`` is printed (:func:`acquire.resume.stopped`). :func:`as_interrupt` turns them into a
:class:`Terminated`, a ``KeyboardInterrupt``, while the session runs."""

from __future__ import annotations

import contextlib
import signal
import threading

SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


class Terminated(KeyboardInterrupt):
    """The session was ended by a signal (its name is the message)."""


def _raise(signum, frame) -> None:
    raise Terminated(signal.Signals(signum).name)


@contextlib.contextmanager
def as_interrupt():
    """Within the block, SIGTERM and SIGHUP raise :class:`Terminated` in the main thread. Signal
    handlers exist only there: in any other thread this does nothing (the process's own handling
    stands). The previous handlers are restored on leaving."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.signal(sig, _raise) for sig in SIGNALS}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)

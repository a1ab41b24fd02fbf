"""Errors a user can fix (the CLI turns them into a message and exit status 2)."""


class SessionError(Exception):
    """The session cannot go on for a reason the operator can fix (bad rig file setting,
    motion not allowed, board not seen); the message says what to do."""


class NotSteady(SessionError):
    """The arm did not come to rest within ``capture.steady_timeout_s``."""

"""Errors a user can fix (the CLI turns them into a message and exit status 2)."""


class SessionError(Exception):
    """The session cannot go on for a reason the operator can fix (bad rig file setting,
    motion not allowed, board not seen); the message says what to do."""

    says_how_to_continue = False  # the message already tells how to continue the recording (--resume)


class SessionGaveUp(SessionError):
    """The session stopped itself (board poses that failed again and again); the message says what
    to change and how to continue the recording."""

    says_how_to_continue = True


class NotSteady(SessionError):
    """The arm did not come to rest within ``capture.steady_timeout_s``."""


class RigSettingError(SessionError):
    """A driver refused a setting of the rig file: ``where`` names the file, ``problem`` is the
    driver's message (its :class:`drivers.errors.DriverError` is the ``__cause__``)."""

    def __init__(self, where: str, problem: str):
        super().__init__(f"{where}: {problem}")
        self.where = where
        self.problem = problem


class SessionStopped(SessionError):
    """A user-fixable error (the ``__cause__``, also in ``cause``) stopped a session after
    ``samples`` samples went to ``path``; the message adds that they are safe and ``hint``, how
    to continue once the cause is fixed."""

    says_how_to_continue = True

    def __init__(self, cause: BaseException, samples: int, path, hint: str):
        super().__init__(f"{str(cause).rstrip()} The {samples} samples recorded so far are safe in {path}; once "
                         f"that is fixed, {hint}.")
        self.cause = cause
        self.samples = samples
        self.path = path
        self.hint = hint

"""Errors a user can fix (the CLI turns them into a message and exit status 2)."""


class CalibrationInputError(Exception):
    """Bad input to a solve: an unreadable table, a non-rigid matrix, NaN, too little data."""


class DegenerateDataError(CalibrationInputError):
    """The data cannot determine X and Y (no rotation, one rotation axis, too little motion);
    the message says which motions to add."""


class NoSamplesError(CalibrationInputError):
    """A finished recording without a single sample (load_recording tells a cut-off one apart)."""


class InconsistentPosesError(CalibrationInputError):
    """Pose data that no X and Y fit (loop residuals far beyond sensor noise); ``mixups``: the
    frame mix-ups under which they do fit (the message names them), empty when none does."""

    def __init__(self, message: str, mixups: tuple[str, ...] = ()):
        super().__init__(message)
        self.mixups = tuple(mixups)


class PoseTableError(CalibrationInputError):
    """A pose table's solve refused (``cause``, a CalibrationInputError, also the ``__cause__``):
    the message puts ``path`` (the table, when the cause does not name it) before the cause's
    and ``hint`` (what else to try) after it."""

    def __init__(self, cause: CalibrationInputError, path=None, hint: str = ""):
        text = str(cause) if path is None else f"{path}: {cause}"
        super().__init__(f"{text} {hint}" if hint else text)
        self.cause = cause
        self.path = path
        self.hint = hint

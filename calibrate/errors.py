"""Errors a user can fix (the CLI turns them into a message and exit status 2)."""


class CalibrationInputError(Exception):
    """Bad input to a solve: an unreadable table, a non-rigid matrix, NaN, too little data."""


class DegenerateDataError(CalibrationInputError):
    """The data cannot determine X and Y (no rotation, one rotation axis, too little motion);
    the message says which motions to add."""


class NoSamplesError(CalibrationInputError):
    """A finished recording without a single sample (load_recording tells a cut-off one apart)."""

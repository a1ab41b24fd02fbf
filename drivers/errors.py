"""Errors a user can fix (the CLI turns them into a message and exit status 2)."""


class DriverError(Exception):
    """A device problem the user can act on: unreachable host, camera not found, stale data,
    protective stop, a bad driver setting in the rig file. The message names the problem and
    the fix."""


class RobotFault(DriverError):
    """The robot stopped itself (protective or emergency stop) or lost its connection."""


class LimitViolation(DriverError):
    """A commanded motion would leave the rig file's safety envelope; it was not sent."""


class FrameIntrinsicsMismatch(DriverError):
    """A camera's frames do not carry the intrinsics its driver reported at connect (an OAK whose
    sensor window changed mid-session: ``ImgFrame.getTransformation()``)."""

"""Errors a user can fix (the CLI turns them into a message and exit status 2)."""


class DriverError(Exception):
    """A device problem the user can act on: unreachable host, camera not found, stale data,
    protective stop, a bad driver setting in the rig file. The message names the problem and
    the fix."""


class RobotFault(DriverError):
    """The robot stopped itself (protective or emergency stop) or lost its connection.

    ``kind`` names what happened, so that a session can act on it: a fault name of the robot's
    state (``"protective_stop"``, ``"emergency_stop"``, ``"program_stopped"``, ``"power_off"``, ...)
    or one of :data:`LINK_LOST`, :data:`STALL`, :data:`MODE_WAIT`; ``""`` when the driver cannot
    tell. ``sent`` is True when the fault ended a move that had been sent (the move may have
    caused it), False when it was there before anything was sent."""

    def __init__(self, message: str = "", kind: str = "", sent: bool = False):
        super().__init__(message)
        self.kind = kind
        self.sent = sent


class MoveRejected(DriverError):
    """The controller refused a move it was sent (its program ended with a runtime error as the
    move started, or it would break a safety limit): nothing moved; sending the same move again
    would be refused again."""


LINK_LOST = "link_lost"  # the connection to the controller is gone: reconnect
STALL = "stall"  # the link is up but no fresh data came for longer than the driver waits
MODE_WAIT = "mode_wait"  # the arm stayed in a passing mode (booting, releasing brakes) too long


class LimitViolation(DriverError):
    """A commanded motion would leave the rig file's safety envelope; it was not sent."""


class FrameIntrinsicsMismatch(DriverError):
    """A camera's frames do not carry the intrinsics its driver reported at connect (an OAK whose
    sensor window changed mid-session: ``ImgFrame.getTransformation()``)."""


class ControlLinkLost(RobotFault):
    """The control interface's process ended or stopped answering: the RTDE link to the
    controller is gone until the driver reconnects."""

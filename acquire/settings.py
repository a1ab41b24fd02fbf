"""The acquisition's settings, parsed once from the rig file into typed frozen objects: ``plan``
(:class:`acquire.planner.PlanSettings`), ``capture`` (:class:`acquire.capture.CaptureSettings`),
``motion`` (:class:`acquire.limiter.MotionLimits`), ``session`` (:class:`SessionSettings`) and the
robot's stated ``kinematic_accuracy`` (:class:`calibrate.bundle.kinematic.KinematicAccuracy`, the
live estimate's share of the arm in its 1-sigma).

Rig file section ``session:`` (all optional)::

    session:
      robot_fault_wait_s: 1.0    # pause after a robot fault before retrying (simulated: 0.05)
      freedrive_timeout_s: 600   # a freedrive group ends after this long
      watch_board: false         # real rigs: watch the first fixed camera for the board to move
                                 # instead of asking the operator to press Enter
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hybrid_handeye.acquire.capture import CaptureSettings
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.acquire.limiter import MotionLimits
from hybrid_handeye.acquire.planner import PlanSettings
from hybrid_handeye.recordings.rig import Rig
from hybrid_handeye.settings import SettingsError, gather, parse_section, setting

if TYPE_CHECKING:
    from hybrid_handeye.calibrate.bundle.kinematic import KinematicAccuracy


@dataclass(frozen=True)
class SessionSettings:
    robot_fault_wait_s: float = setting(1.0, lo=0)
    freedrive_timeout_s: float = setting(600.0, lo=0)
    watch_board: bool = False


SIMULATED_SESSION = SessionSettings(robot_fault_wait_s=0.05)
RIG_SECTIONS = ("board", "cameras", "robot", "plan", "motion", "capture", "session")  # what the layers read


@dataclass(frozen=True)
class AcquireSettings:
    plan: PlanSettings
    capture: CaptureSettings
    motion: MotionLimits
    session: SessionSettings
    kinematic_accuracy: KinematicAccuracy

    def check_plan_fits_motion(self, where: str) -> None:
        """An automatic session's smallest planned turn must fit the motion envelope."""
        if self.plan.floor_angle_deg > self.motion.max_rotation_from_start_deg:
            raise SessionError(f"{where}: motion.max_rotation_from_start_deg "
                               f"({self.motion.max_rotation_from_start_deg:g}) is below plan.floor_angle_deg "
                               f"({self.plan.floor_angle_deg:g}), the smallest turn a planned move makes, so no move "
                               "could ever be allowed. Raise motion.max_rotation_from_start_deg or lower "
                               "plan.floor_angle_deg and min_angle_deg.")


def rig_where(rig: Rig) -> str:
    return f"rig file {rig.path}" if rig.path else "rig file"


def check_sections(rig: Rig, where: str) -> None:
    """A top-level section no layer reads (``plann:``) would be settings that silently do not
    happen: refused, with a close match. Only a new session's rig is checked, never the rig a
    recording keeps (an earlier version's recording stays readable)."""
    unknown = [str(k) for k in rig.raw if str(k) not in RIG_SECTIONS]
    if unknown:
        close = difflib.get_close_matches(unknown[0], RIG_SECTIONS, n=1)
        meant = f" (did you mean {close[0]}?)" if close else ""
        raise SessionError(f"{where}: unknown section '{unknown[0]}'{meant}; a rig file has the sections "
                           f"{', '.join(RIG_SECTIONS)}. Rename or remove it.")


def acquire_settings(rig: Rig) -> AcquireSettings:
    """The rig's plan, capture, motion and session sections and ``robot.kinematic_accuracy``;
    raises :class:`SessionError` (:class:`DriverError` for a camera section) naming the key of a
    bad or unknown setting, an unknown section or camera key included."""
    from hybrid_handeye.calibrate.board import corner_count
    from hybrid_handeye.calibrate.bundle.kinematic import KinematicAccuracy  # imports scipy: only here
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.drivers.errors import DriverError
    from hybrid_handeye.drivers.factory import check_camera_keys

    where, simulated = rig_where(rig), rig.is_simulated

    def accuracy():
        try:
            return KinematicAccuracy.parse(rig.robot.get("kinematic_accuracy"), where)
        except CalibrationInputError as e:
            raise SessionError(str(e)) from None

    # every section is checked and all of their problems reported together (settings.gather)
    parsed = gather({
        "sections": lambda: check_sections(rig, where),
        "cameras": lambda: check_camera_keys(rig.raw, where),
        "kinematic_accuracy": accuracy,
        "plan": lambda: PlanSettings.from_section(rig.section("plan"), where),
        "capture": lambda: CaptureSettings.from_section(rig.section("capture"), corner_count(rig.board), simulated,
                                                        where),
        "motion": lambda: MotionLimits.from_section(rig.section("motion"), simulated, where),
        "session": lambda: parse_section(SessionSettings, rig.section("session"), where, error=SessionError,
                                         prefix="session.", base=SIMULATED_SESSION if simulated else None),
    }, where, SessionError, (SessionError, DriverError, SettingsError))
    return AcquireSettings(plan=parsed["plan"], capture=parsed["capture"], motion=parsed["motion"],
                           session=parsed["session"], kinematic_accuracy=parsed["kinematic_accuracy"])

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

import contextlib
import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hybrid_handeye.acquire.capture import CaptureSettings
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.acquire.limiter import MotionLimits
from hybrid_handeye.acquire.planner import PlanSettings
from hybrid_handeye.recordings.rig import Rig
from hybrid_handeye.settings import SettingsError, gather, parse_section, raise_all, setting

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


def rig_where(rig: Rig) -> str:
    return f"rig file {rig.path}" if rig.path else "rig file"


def check_sections(raw: dict, where: str) -> None:
    """A top-level section no layer reads (``plann:``) would be settings that silently do not
    happen: each is refused, with a close match. Only a new session's rig is checked, never the
    rig a recording keeps (an earlier version's recording stays readable)."""
    problems = []
    for key in (str(k) for k in raw if str(k) not in RIG_SECTIONS):
        close = difflib.get_close_matches(key, RIG_SECTIONS, n=1)
        meant = f" (did you mean {close[0]}?)" if close else ""
        problems.append(SessionError(f"{where}: unknown section '{key}'{meant}; a rig file has the sections "
                                     f"{', '.join(RIG_SECTIONS)}. Rename or remove it."))
    raise_all(problems, where, SessionError)


def check_plan_fits_motion(plan: PlanSettings, motion: MotionLimits, where: str) -> None:
    """An automatic session's smallest planned turn must fit the motion envelope."""
    if plan.floor_angle_deg > motion.max_rotation_from_start_deg:
        raise SessionError(f"{where}: motion.max_rotation_from_start_deg ({motion.max_rotation_from_start_deg:g}) "
                           f"is below plan.floor_angle_deg ({plan.floor_angle_deg:g}), the smallest turn a planned "
                           "move makes, so no move could ever be allowed. Raise motion.max_rotation_from_start_deg "
                           "or lower plan.floor_angle_deg and min_angle_deg.")


def _section(raw: dict, key: str):
    value = raw.get(key)
    return {} if value is None else value  # a value that is no mapping: parse_section names it


def acquire_settings(rig: Rig, freedrive: bool | None = None) -> AcquireSettings:
    """The rig's plan, capture, motion and session sections and ``robot.kinematic_accuracy``;
    raises one :class:`SessionError` naming every bad or unknown setting (an unknown section,
    camera key and every driver's setting included, :func:`drivers.factory.check_rig_drivers`)
    and, unless the session is ``freedrive`` (``None``: as ``plan.mode`` says), a plan whose
    smallest turn the motion envelope forbids."""
    from hybrid_handeye.recordings.rig import rig_file_error

    where = rig_where(rig)
    try:
        parsed = gather(_parsers(rig.raw, where, rig.board, freedrive), where, SessionError, _catch())
    except _catch() as exc:  # each problem opened by the file (a driver's says only "rig file")
        raise rig_file_error([exc], where, None, SessionError) from None
    return AcquireSettings(plan=parsed["plan"], capture=parsed["capture"], motion=parsed["motion"],
                           session=parsed["session"], kinematic_accuracy=parsed["kinematic_accuracy"])


def load_session_rig(path, freedrive: bool | None = None) -> Rig:
    """The rig file of a new session (``handeye acquire``), with every problem of it named in one
    run: the rig parser's (keys given twice, board, cameras) and the session's
    (:func:`acquire_settings`) together, each with its line. Raises :class:`SessionError` (a
    :class:`RigFileError` for a file that is no readable YAML mapping)."""
    from hybrid_handeye.recordings.errors import RigFileError
    from hybrid_handeye.recordings.rig import load_rig, rig_file_error

    where = f"rig file {path}"
    rig_text = None
    with contextlib.suppress(OSError, UnicodeDecodeError):  # load_rig names a file it cannot read
        rig_text = Path(path).read_text(encoding="utf-8")
    try:
        rig = load_rig(path)
    except RigFileError as exc:
        if getattr(exc, "raw", None) is None:
            raise  # no mapping to check further
        problems: list[BaseException] = [exc]
        try:
            gather(_parsers(exc.raw, where, None, freedrive), where, SessionError, _catch())
        except _catch() as more:
            problems.append(more)
        raise rig_file_error(problems, where, rig_text, SessionError) from None
    try:
        acquire_settings(rig, freedrive)
    except _catch() as exc:
        raise rig_file_error([exc], where, rig_text, SessionError) from None
    return rig


def _catch() -> tuple[type[Exception], ...]:
    from hybrid_handeye.drivers.errors import DriverError
    from hybrid_handeye.recordings.errors import RigFileError

    return SessionError, SettingsError, DriverError, RigFileError  # every layer's error a rig's check raises


def _parsers(raw: dict, where: str, board, freedrive: bool | None) -> dict:
    """The session's checks of the rig mapping ``raw`` by name (:func:`settings.gather`);
    ``board`` None when the board section is itself wrong (the capture section is then checked
    without the board's corner count)."""
    from hybrid_handeye.calibrate.board import corner_count
    from hybrid_handeye.calibrate.bundle.kinematic import KinematicAccuracy  # imports scipy: only here
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.drivers.factory import check_rig_drivers

    robot = raw.get("robot") if isinstance(raw.get("robot"), dict) else {}
    simulated = robot.get("driver", "sim") == "sim"
    done: dict = {}

    def accuracy():
        try:
            return KinematicAccuracy.parse(robot.get("kinematic_accuracy"), where)
        except CalibrationInputError as e:
            raise SessionError(str(e)) from e

    def keep(name, parse):
        done[name] = parse()
        return done[name]

    def fits():  # the plan and the motion envelope, when both parsed
        if "plan" not in done or "motion" not in done:
            return
        mode = "freedrive" if freedrive else ("auto" if freedrive is False else done["plan"].mode)
        if mode == "auto":
            check_plan_fits_motion(done["plan"], done["motion"], where)

    return {
        "sections": lambda: check_sections(raw, where),
        "drivers": lambda: check_rig_drivers(raw, where),
        "kinematic_accuracy": accuracy,
        "plan": lambda: keep("plan", lambda: PlanSettings.from_section(_section(raw, "plan"), where)),
        "capture": lambda: CaptureSettings.from_section(_section(raw, "capture"),
                                                        None if board is None else corner_count(board), simulated,
                                                        where),
        "motion": lambda: keep("motion", lambda: MotionLimits.from_section(_section(raw, "motion"), simulated, where)),
        "session": lambda: parse_section(SessionSettings, _section(raw, "session"), where, error=SessionError,
                                         prefix="session.", base=SIMULATED_SESSION if simulated else None),
        "plan fits motion": fits,
    }

"""How ``handeye calibrate`` reads a ROS 2 bag (docs/ROS2.md): the rig file with the board, the
arm's frames or pose topic, the stillness a sample needs, where the board moved. Parsed once
from the command line into :class:`BagOptions` (calibrate.bag_dataset takes it)."""

from __future__ import annotations

from dataclasses import dataclass

BASE_FRAME, TOOL_FRAME = "base", "tool0"  # the UR ROS 2 driver's controller base and flange


@dataclass(frozen=True)
class BagOptions:
    rig: str | None = None  # the rig file: its board (required for a bag), cameras.<name>: {topic, mount}
    base_frame: str = BASE_FRAME
    tool_frame: str = TOOL_FRAME
    pose_topic: str | None = None  # a geometry_msgs/PoseStamped topic of T_base_tool instead of TF
    still_time_s: float = 0.5  # the arm stood still this long around each exposure
    still_mm: float = 0.3  # ... moving less than this
    still_deg: float = 0.03
    new_group_at_s: tuple[float, ...] = ()  # the user's marks: the board moved here (s from the bag's start)
    board_moved_mm: float = 3.0  # a group ends where the board's pose jumps by more than this
    board_moved_deg: float = 0.3
    # the wrist cameras' test (the screw invariants of AX = XB between two samples) allows a real arm's
    # errors: this much rotation plus a fraction of the motion (the turn, the camera's travel). The real
    # UR5 set (recordings/samples), board still: turns 0.63 deg apart, screw translations 8 mm apart
    # over 0.7 m of travel (its arm: 0.42 mm / 0.25 deg per axis of each pose)
    wrist_motion_deg: float = 1.5
    board_moved_fraction: float = 0.03

    @classmethod
    def from_args(cls, args) -> BagOptions:
        from hybrid_handeye.calibrate.errors import CalibrationInputError

        given = {n: getattr(args, n) for n in ("rig", "base_frame", "tool_frame", "pose_topic", "still_time_s")
                 if getattr(args, n, None) is not None}
        if given.get("still_time_s", 1.0) <= 0:
            raise CalibrationInputError(f"--still-time {given['still_time_s']} must be a positive number of "
                                        "seconds (the arm's stillness around each exposure; default 0.5).")
        marks = tuple(float(s) for s in (getattr(args, "new_group_at", None) or ()))
        return cls(new_group_at_s=marks, **given)


def add_arguments(parser) -> None:
    """The bag options, as their own group of ``handeye calibrate``'s parser."""
    g = parser.add_argument_group("ROS 2 bags (a rosbag2 .mcap or bag folder as INPUT; docs/ROS2.md)")
    g.add_argument("--rig", metavar="RIG.yaml", default=None,
                   help="the rig file: its board section (required for a bag) and optionally cameras.<name>: "
                        "{topic, mount} and robot: {model}")
    g.add_argument("--base-frame", default=None, metavar="FRAME",
                   help=f"the arm's base frame in the bag's TF tree (default {BASE_FRAME})")
    g.add_argument("--tool-frame", default=None, metavar="FRAME",
                   help=f"the arm's tool frame in the bag's TF tree (default {TOOL_FRAME}); X is T_tool_camera")
    g.add_argument("--pose-topic", default=None, metavar="TOPIC",
                   help="a geometry_msgs/PoseStamped topic of the tool's pose in the base frame, instead of TF")
    g.add_argument("--still-time", dest="still_time_s", type=float, default=None, metavar="S",
                   help="seconds the arm must stand still around an exposure for the image to be a sample "
                        "(default 0.5)")
    g.add_argument("--new-group-at", action="append", default=[], type=float, metavar="S",
                   help="the board was moved here (seconds from the bag's start; repeatable), besides the moves "
                        "found from the images")

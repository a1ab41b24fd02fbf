"""Adversarial checks of the acquisition session at the unit level (no full simulated sessions):
bad output and resume paths fail before any driver is built, a resume must use the rig the
recording was made with, a real robot's fault is never cleared without the operator, a dry run
is read-only, and the controller's own reachability check is honoured."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.acquire.errors import SessionError, SessionStopped
from hybrid_handeye.acquire.faults import FaultGuard
from hybrid_handeye.acquire.session import Session
from hybrid_handeye.drivers.base import RobotState
from hybrid_handeye.drivers.errors import DriverError, RobotFault
from hybrid_handeye.drivers.sim.example import example_rig
from hybrid_handeye.recordings import schemas
from hybrid_handeye.recordings.model import SessionMeta
from hybrid_handeye.recordings.rig import parse_rig
from hybrid_handeye.recordings.writer import RecordingWriter


def _sim_raw() -> dict:
    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500}}
    return raw


def _real_raw() -> dict:
    raw = _sim_raw()
    raw["robot"] = {"driver": "ur", "host": "192.168.1.10"}
    for cam in raw["cameras"].values():
        cam["driver"] = "oak"
        cam["resolution"] = cam["intrinsics"]["size"]  # an OAK delivers the intrinsics' size only when asked for it
        del cam["true_pose"]
    return raw


@pytest.fixture
def no_drivers(monkeypatch):
    """Fails the test if the session gets as far as building (connecting) drivers."""
    import hybrid_handeye.drivers.factory as factory

    built = []

    def build(raw):
        built.append(raw)
        raise AssertionError("drivers were built: the check should have failed before connecting")

    monkeypatch.setattr(factory, "build_rig_drivers", build)
    return built


def _recording(path, raw: dict) -> None:
    """A minimal recording made with rig ``raw`` (metadata only, no samples)."""
    rig = parse_rig(raw)
    cams = {n: {"mount": c.mount, "parent": c.parent, "driver": c.driver, "device_id": f"sim-{n}",
                "intrinsics": c.intrinsics.to_dict() if c.intrinsics else None, "locked": {}}
            for n, c in rig.cameras.items()}
    meta = SessionMeta(format_version=schemas.FORMAT_VERSION, software_version="test",
                       rig_yaml=yaml.safe_dump(raw), board=rig.board.to_dict(), cameras=cams,
                       robot={"driver": raw["robot"]["driver"]}, start_time_ns=1,
                       extra={"T_base_tcp_start": [0.4, -0.1, 0.3, np.pi, 0.0, 0.0]})
    with RecordingWriter(path, meta):
        pass


def _cli(tmp_path, raw, *args) -> tuple[int, str]:
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(raw))
    return main(["acquire", "--rig", str(rig), *args]), str(rig)


# --------------------------------------------------------------------------- output and resume paths
def test_existing_output_is_refused_before_connecting_and_left_untouched(tmp_path, capsys, no_drivers):
    out = tmp_path / "old.mcap"
    out.write_bytes(b"precious")
    rc, _ = _cli(tmp_path, _sim_raw(), "--out", str(out))
    err = capsys.readouterr().err
    assert rc == 2 and "already exists" in err and "--resume" in err and "Traceback" not in err
    assert out.read_bytes() == b"precious" and no_drivers == []


def test_output_in_a_missing_directory_is_refused_and_not_created(tmp_path, capsys, no_drivers):
    out = tmp_path / "no" / "such" / "dir" / "rec.mcap"
    rc, _ = _cli(tmp_path, _sim_raw(), "--out", str(out))
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 2 and str(out.parent) in err and "mkdir" in err
    assert not (tmp_path / "no").exists() and no_drivers == []
    rc, _ = _cli(tmp_path, _sim_raw(), "--out", str(tmp_path))  # a directory, not a file
    assert rc == 2 and "directory" in capsys.readouterr().err


@pytest.mark.parametrize("content", [None, b"", b"not an mcap file at all"])
def test_resume_of_a_missing_or_foreign_file_fails_before_connecting(tmp_path, capsys, no_drivers, content):
    rec = tmp_path / "rec.mcap"
    if content is not None:
        rec.write_bytes(content)
    rc, _ = _cli(tmp_path, _sim_raw(), "--resume", str(rec))
    err = capsys.readouterr().err
    assert rc == 2 and str(rec) in err and "Traceback" not in err and no_drivers == []
    if content is not None:
        assert rec.read_bytes() == content  # a foreign file is never rewritten


@pytest.mark.parametrize("change, field", [
    (lambda r: r["board"].__setitem__("square_length_m", 0.035), "board"),
    (lambda r: r["cameras"]["wrist"]["intrinsics"]["K"][0].__setitem__(0, 500.0), "cameras.wrist.intrinsics"),
    (lambda r: r["cameras"]["fixed"].__setitem__("mount", "wrist"), "cameras.fixed.mount"),
    (lambda r: r["cameras"].pop("fixed"), "fixed"),
    (lambda r: r["cameras"]["wrist"]["true_pose"][0].__setitem__(3, 0.01), "cameras.wrist.true_pose"),
    (lambda r: r.__setitem__("robot", {"driver": "ur", "host": "127.0.0.2"}), "robot"),  # the emulated UR
    (lambda r: r["cameras"]["wrist"].__setitem__("device_id", "sim-other"), "cameras.wrist.device_id"),
])
def test_resume_with_a_different_rig_is_refused(tmp_path, capsys, no_drivers, change, field):
    rec = tmp_path / "rec.mcap"
    _recording(rec, _sim_raw())
    before = rec.read_bytes()
    other = _sim_raw()
    change(other)
    rc, _ = _cli(tmp_path, other, "--resume", str(rec), "--move")
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 2 and field in err and "rig file the recording was made with" in err, err
    assert rec.read_bytes() == before and no_drivers == []


def test_resume_may_change_the_session_settings(tmp_path, no_drivers):
    rec = tmp_path / "rec.mcap"
    _recording(rec, _sim_raw())
    other = _sim_raw()
    other["motion"] = {"max_distance_from_start_m": 0.4}  # "widen the motion section, then --resume"
    other["plan"] = {"groups": 3}
    other["robot"]["sim"] = {"time_scale": 100}
    with pytest.raises(AssertionError, match="drivers were built"):
        Session(parse_rig(other), None, resume=rec, progress=lambda line: None).run()


# --------------------------------------------------------------------------- real robot safety
class FaultedRobot:
    """A 'real' robot in a protective stop that records what the session asks of it."""

    def __init__(self):
        self.calls = []
        self.fault = "protective_stop"

    def state(self):
        self.calls.append("state")
        return RobotState(T_base_tcp=np.eye(4), joints=np.zeros(6), controller_time_s=0.0, host_time_ns=0,
                          fault=self.fault)

    def clear_fault(self):
        self.calls.append("clear_fault")
        self.fault = None

    def reconnect(self):
        self.calls.append("reconnect")


class PlacingOnly:
    def place_board(self, group, n_groups=None, hint=""):
        pass


def test_a_real_robots_protective_stop_is_never_cleared_without_the_operator():
    def guard(robot, operator):
        return FaultGuard(robot, operator, simulated=False, wait_s=1.0, progress=lambda line: None,
                          event=lambda *a: None, sleep=lambda dt: None)

    robot = FaultedRobot()
    with pytest.raises(SessionError, match="terminal"):  # asks on the terminal; there is none in tests
        guard(robot, PlacingOnly()).recover(RobotFault("protective stop"), 0)
    assert "clear_fault" not in robot.calls

    confirmed = []

    class Confirming(PlacingOnly):
        def wait_for_fault_cleared(self, message):
            confirmed.append(list(robot.calls))

    robot = FaultedRobot()
    guard(robot, Confirming()).recover(RobotFault("protective stop"), 0)
    assert confirmed == [[]]  # the operator confirmed before anything was asked of the robot
    assert robot.calls[-1] == "clear_fault"


class EStopped(FaultedRobot):
    """An emergency stop: only the pendant releases it, clear_fault() refuses while it is pressed."""

    def __init__(self):
        super().__init__()
        self.fault = "emergency_stop"

    def clear_fault(self):
        self.calls.append("clear_fault")
        raise RobotFault("emergency stop cannot be cleared remotely")


def test_a_fault_still_there_when_the_operator_confirms_is_asked_about_again():
    from hybrid_handeye.acquire.faults import MAX_FAULT_RECOVERIES

    def guard(robot, operator, events):
        return FaultGuard(robot, operator, simulated=False, wait_s=1.0, progress=lambda line: None,
                          event=lambda kind, *a: events.append(kind), sleep=lambda dt: None)

    robot, asked, events = EStopped(), [], []

    class Hasty(PlacingOnly):  # presses Enter before releasing the e-stop, then releases it
        def wait_for_fault_cleared(self, message):
            asked.append(message)
            if len(asked) == 2:
                robot.fault = None

    guard(robot, Hasty(), events).recover(RobotFault("emergency stop"), 0)
    assert len(asked) == 2 and asked[1].startswith("The robot is still not ready"), asked
    assert "cannot be cleared remotely" in asked[1] and events == ["fault", "resume"]

    robot, asked, events = EStopped(), [], []

    class Never(PlacingOnly):
        def wait_for_fault_cleared(self, message):
            asked.append(message)

    with pytest.raises(SessionError, match="still not ready.*--resume"):
        guard(robot, Never(), events).recover(RobotFault("emergency stop"), 0)
    assert len(asked) == MAX_FAULT_RECOVERIES + 1 and events == ["fault"]


def test_a_dry_run_connects_read_only_even_with_move(tmp_path):
    for kw in ({"move": True}, {"move": None}, {"freedrive": True}):
        session = Session(parse_rig(_real_raw()), None, dry_run=True, progress=lambda line: None, **kw)
        assert session._raw_for_drivers()["robot"]["control"] is False, kw
    moving = Session(parse_rig(_real_raw()), tmp_path / "m.mcap", move=True, progress=lambda line: None)
    assert moving._raw_for_drivers()["robot"].get("control", True) is True


def test_the_controllers_reachability_check_is_honoured_and_unknown_is_not_a_refusal(tmp_path):
    from hybrid_handeye.acquire.limiter import MotionLimiter, MotionLimits

    session = Session(parse_rig(_real_raw()), tmp_path / "m.mcap", move=True, progress=lambda line: None)
    start = tf.make_T(tf.exp_so3([np.pi, 0, 0]), [0.4, -0.1, 0.3])
    session.limiter = MotionLimiter(FaultedRobot(), MotionLimits.from_section({}, False), start, True)
    near = start.copy()
    near[2, 3] += 0.02
    asked, confirmed, events = [], [], []

    class Confirming(PlacingOnly):
        def wait_for_fault_cleared(self, message):
            confirmed.append(message)

    session.faults = FaultGuard(FaultedRobot(), Confirming(), simulated=False, wait_s=1.0, progress=lambda line: None,
                                event=lambda kind, *a: events.append(kind), sleep=lambda dt: None)
    for answer, refused in ((True, False), (False, True), (None, False)):
        session.reachable = lambda T, a=answer: asked.append(T) or a
        assert (session._admissible(near) is not None) == refused, answer
    far = start.copy()
    far[0, 3] += 1.0
    assert "max_distance_from_start_m" in session._admissible(far)
    assert len(asked) == 3  # the envelope is checked first: the controller is not asked about 'far'

    def dropped_once(T):  # the link drops while the session plans: a pause, then the question again
        asked.append(T)
        if len(asked) == 4:
            raise RobotFault("lost the RTDE connection")
        return False

    session.reachable = dropped_once
    assert session._admissible(near) is not None and len(asked) == 5
    assert events == ["fault", "resume"] and len(confirmed) == 1


# --------------------------------------------------------------------------- the one motion gate
MOTION_CALLS = {"move_to", "moveL", "moveJ", "speedL", "servoL", "movePath", "teleport", "drag_to"}


def test_only_the_limiter_sends_motion_commands_to_a_robot():
    """Static proof that every motion command of acquire/ goes through MotionLimiter.move_to: no
    module calls a robot's motion methods except the limiter itself, and everyone else only calls
    ``<...>.limiter.move_to``. Freedrive (the operator moves the arm) and fault clearing are each
    called from one reviewed place each (the freedrive group, the fault guard)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "acquire"
    seen = {"set_freedrive": [], "clear_fault": []}
    for path in sorted(root.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            name, receiver = node.func.attr, ast.unparse(node.func.value)
            where = f"{path.name}:{node.lineno}"
            if name in MOTION_CALLS:
                if path.name == "limiter.py":
                    assert receiver == "self.robot" and name == "move_to", where
                else:
                    assert name == "move_to" and receiver.endswith("limiter"), f"{where}: {receiver}.{name}"
            if name in seen:
                seen[name].append((path.name, receiver))
    assert {p for p, _ in seen["set_freedrive"]} <= {"freedrive.py"}
    assert seen["clear_fault"] == [("faults.py", "self.robot")]  # in FaultGuard.recover, after the operator confirmed


def test_an_error_mid_session_says_the_samples_are_safe_and_how_to_resume(tmp_path):
    from hybrid_handeye.recordings.reader import open_recording

    raw = _sim_raw()
    raw["plan"] = {"groups": 1, "moves_per_group": 4}
    raw["capture"] = {"settle_s": 0.0}
    out = tmp_path / "cut.mcap"

    def progress(line):
        if "move 2 of 4" in line:
            raise DriverError("camera 'fixed' was unplugged.")

    with pytest.raises(SessionStopped) as err:
        Session(parse_rig(raw), out, progress=progress).run()
    msg = str(err.value)
    assert msg.startswith("camera 'fixed' was unplugged.")
    assert "2 samples" in msg and f"--resume {out}" in msg
    # a new error with the context as fields, raised from the driver's (which is left as it was)
    assert isinstance(err.value.__cause__, DriverError) and err.value.cause is err.value.__cause__
    assert str(err.value.__cause__) == "camera 'fixed' was unplugged."
    assert (err.value.samples, err.value.path) == (2, out)
    assert len(open_recording(out).samples(load_images=False)) == 2


def test_a_bad_driver_setting_names_the_rig_file(tmp_path, capsys):
    raw = _sim_raw()
    raw["robot"]["sim"]["tiem_scale"] = 5
    rc, rig = _cli(tmp_path, raw, "--dry-run")
    err = " ".join(capsys.readouterr().err.split())
    line = next(i for i, text in enumerate(Path(rig).read_text().splitlines(), 1) if "tiem_scale:" in text)
    problem = "unknown key robot.sim.tiem_scale (did you mean time_scale?)"
    assert rc == 2 and f"rig file {rig}: line {line}: {problem}" in err
    assert "rig file: " not in err and "Traceback" not in err  # named once, by the session
    with pytest.raises(SessionError) as info:  # the session refuses it where it parses the rig, before any driver
        Session(parse_rig(raw, path=Path(rig)), None, dry_run=True, progress=lambda line: None)
    assert str(info.value).startswith(f"rig file {rig}: {problem}")


def test_freedrive_nobody_moves_ends_with_a_freedrive_message(tmp_path):
    raw = _sim_raw()
    raw["plan"] = {"groups": 1, "moves_per_group": 2, "mode": "freedrive"}
    raw["capture"] = {"settle_s": 0.0}
    raw["session"] = {"freedrive_timeout_s": 0.05}
    with pytest.raises(SessionError, match="freedrive.*by hand.*--resume") as err:
        Session(parse_rig(raw), tmp_path / "fd.mcap", progress=lambda line: None).run()
    assert "widen the motion section" not in str(err.value)


@pytest.mark.parametrize("kw", [{"move": True}, {"freedrive": True}])
def test_a_read_only_robot_with_move_or_freedrive_is_refused_before_connecting(tmp_path, no_drivers, kw):
    raw = _real_raw()
    raw["robot"]["control"] = False
    with pytest.raises(SessionError, match="robot.control"):
        Session(parse_rig(raw), tmp_path / "ro.mcap", progress=lambda line: None, **kw).run()
    assert no_drivers == []
    Session(parse_rig(raw), None, dry_run=True, move=True, progress=lambda line: None)  # a dry run may


def test_every_command_of_a_session_with_a_workspace_box_stays_in_the_box(tmp_path):
    """A simulated session whose box cuts the planned moves off on one side: the arm is sent only
    inside the box, at the capped speed and acceleration (aiming, moves, replacements, return)."""
    from hybrid_handeye.drivers.factory import build_rig_drivers

    raw = _sim_raw()
    raw["plan"] = {"groups": 1, "moves_per_group": 3}
    raw["capture"] = {"settle_s": 0.0}
    with build_rig_drivers(raw) as d:  # the start pose the simulation will use (deterministic)
        p0 = d.robot.state().T_base_tcp[:3, 3]
    lo, hi = p0 - [0.02, 0.3, 0.3], p0 + [0.3, 0.3, 0.3]  # 2 cm of room in -x (unboxed, this plan goes 11 cm)
    raw["motion"] = {"workspace_box_m": {"min": lo.tolist(), "max": hi.tolist()},
                     "max_speed_m_s": 0.2, "max_acceleration_m_s2": 0.8}
    session = Session(parse_rig(raw), tmp_path / "box.mcap", progress=lambda line: None)
    try:
        session.run()
    except SessionError:
        pass  # a tight box may end the session; it must still never be left
    sent = session.robot.commanded_targets
    assert sent and np.allclose(session.limiter.T_start[:3, 3], p0, atol=1e-6)
    for c in sent:
        p = np.asarray(c.T_base_tcp)[:3, 3]
        assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12), p
        assert c.speed <= 0.2 and c.acceleration <= 0.8


def test_an_envelope_narrower_than_the_smallest_planned_turn_is_refused_before_connecting(tmp_path, no_drivers):
    raw = _sim_raw()
    raw["motion"] = {"max_rotation_from_start_deg": 4}  # the planner never turns less than floor_angle_deg (6)
    with pytest.raises(SessionError, match="max_rotation_from_start_deg.*floor_angle_deg"):
        Session(parse_rig(raw), tmp_path / "r.mcap", progress=lambda line: None).run()
    raw["plan"] = {"floor_angle_deg": 3, "min_angle_deg": 3, "max_angle_deg": 4}
    Session(parse_rig(raw), tmp_path / "r.mcap", progress=lambda line: None)  # consistent: accepted
    raw["plan"] = {"mode": "freedrive"}  # the operator moves the arm: no planned turns
    del raw["motion"]
    Session(parse_rig(raw), tmp_path / "r.mcap", progress=lambda line: None)


def test_an_error_that_already_says_how_to_continue_is_not_wrapped_again(tmp_path):
    """acquire.resume.stopped: a user error after some samples gains 'the samples are safe; continue
    with --resume', unless it is one that already says how to continue (typed, not read from the text)."""
    from hybrid_handeye.acquire.errors import SessionGaveUp
    from hybrid_handeye.acquire.resume import resume_hint, stopped

    path = tmp_path / "rec.mcap"
    plain = stopped(SessionError("the board is not seen"), 7, path, print, resume_hint)
    assert isinstance(plain, SessionStopped) and "7 samples" in str(plain) and f"--resume {path}" in str(plain)
    gave_up = SessionGaveUp("3 board poses in a row gave too few samples ... then go on")  # no '--resume' in it
    assert stopped(gave_up, 7, path, print, resume_hint) is None  # raised as it is
    assert stopped(plain, 7, path, print, resume_hint) is None  # never wrapped twice

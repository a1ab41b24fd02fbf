"""A whole ``handeye acquire`` session through the real ur_rtde client: the emulated UR controller
(a child process) runs the rig's simulated arm, the session's simulated cameras see that arm
through its mirror (drivers.sim.emulated), the recording solves to the simulated truth."""

from __future__ import annotations

import queue
import re
import sys
import threading
import time

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.live_estimate import estimate
from hybrid_handeye.acquire.session import Session
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.factory import build_rig_drivers, emulator_robot
from hybrid_handeye.drivers.sim.example import example_rig
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.rig import parse_rig

from tests.fakes.rtde import emulated_controller, wait_until
from tests.support.report_residuals import assert_report_is_the_solves

pytest.importorskip("rtde_control")


def emulated_rig(host: str, **sections) -> dict:
    """The example cell at 640x480 on an emulated UR at ``host``: a UR5-typical arm error,
    2 board poses x 4 moves."""
    raw = example_rig(640, 480)
    # stale data only after 3 s: a loaded test machine can hold a package back for a second
    raw["robot"] = {"driver": "ur", "host": host, "stale_timeout_s": 3.0, "sim": {"seed": 3}}
    raw["plan"] = {"groups": 2, "moves_per_group": 4, "min_angle_deg": 15, "max_angle_deg": 30}
    raw["motion"] = {"speed_m_s": 0.5, "acceleration_m_s2": 1.5, "max_speed_m_s": 0.5,
                     "max_acceleration_m_s2": 2.0, "max_distance_from_start_m": 0.5,
                     "max_rotation_from_start_deg": 70}
    raw["capture"] = {"settle_s": 0.05}
    raw.update(sections)
    return raw


def _run(raw, out, **kw) -> tuple[Session, list[str]]:
    lines: list[str] = []
    session = Session(parse_rig(raw), out, progress=lines.append, **kw)
    session.run()
    return session, lines


def _commands(sp) -> list[str]:
    """The control script's latest commands as the emulator carried them out (``program``)."""
    reply = sp.command("program", timeout_s=OPERATOR_S)
    return reply.split("commands=", 1)[1].split(" log=", 1)[0].split(",")


def _targets(sp) -> list[tuple[bool, np.ndarray, float, float]]:
    reply = sp.command("targets", timeout_s=OPERATOR_S)
    out = []
    for item in filter(None, reply.split(";")):
        v = [float(x) for x in item.split()]
        out.append((bool(v[0]), tf.T_from_pose6(v[1:7]), v[7], v[8]))
    return out


# The faults the 2x4 --move session meets, each injected through the emulator right after the
# session sent move number ``after`` (so while the arm is on its way): the emulator command, and what
# the operator does on the pendant before pressing Enter at the session's prompt. A protective stop
# the tool unlocks itself through the dashboard once the operator confirms; after a script stopped
# from the pendant the tool uploads the control script again; a dropped link it reconnects.
FAULTS = (
    (2, "fault protective_stop", (), r"protective stop"),
    (4, "script_stop", (), r"control program (was )?stopped"),  # seen mid-move, or as the move was sent
    (6, "fault emergency_stop", ("clear", "power on", "power release"), r"emergency stop"),
    (8, "power off", ("power on", "power release"), r"power off|control program stopped"),
    (10, "drop", (), r"lost the (RTDE|control) connection|stopped sending fresh data"),
)
OPERATOR_S = 60.0  # bound on each wait of the injector (its control lines: a loaded emulator answers late) and terminal
# bound on the wait for the session to reach a fault's move (its start, planning and captures take
# over a minute at a load of 30 on 2 cores; the session's end ends the wait at once)
SESSION_S = 900.0
REFUSED = 13  # the arm's target the controller refuses as a runtime error, after the faults' moves


class Terminal:
    """The operator at the terminal: a real rig's session asks there to confirm that a fault is
    cleared (acquire.operator.PromptOperator reads ``sys.stdin``); Enter is pressed once the
    injector has done the operator's part on the pendant, "q" when nobody answers in time."""

    def __init__(self):
        self.enter: queue.Queue[str] = queue.Queue()

    def isatty(self) -> bool:
        return True

    def readline(self) -> str:
        try:
            return self.enter.get(timeout=OPERATOR_S)
        except queue.Empty:
            return "q\n"


PROMPT, RESUMED = "press Enter to continue", "robot fault cleared; continuing"


def _said(lines: list[str]) -> tuple[int, int]:
    """How often the session has asked the operator so far, and how often it went on after a fault."""
    said = list(lines)
    return sum(PROMPT in line for line in said), sum(line == RESUMED for line in said)


def _inject_faults(sp, lines: list[str], terminal: Terminal, done: threading.Event, log: list) -> None:
    """The test's hand on the pendant while the session runs (a bounded background thread): each
    fault of FAULTS at its move, then, once the session asks, the operator's part on the pendant,
    a moment to look (as a person would), and Enter at every prompt until the session goes on."""
    try:
        _inject(sp, lines, terminal, done, log)
    except Exception as exc:  # noqa: BLE001 - e.g. the emulator did not answer: said, not a silent thread
        log.append(("injector", repr(exc)))


def _inject(sp, lines: list[str], terminal: Terminal, done: threading.Event, log: list) -> None:
    def until(pred, bound_s: float = OPERATOR_S) -> bool:
        return wait_until(lambda: done.is_set() or pred(), bound_s) and not done.is_set()

    for after, command, _, _ in FAULTS:  # armed in the controller: it sees the move start at once
        sp.command(f"after {after} {command}", timeout_s=OPERATOR_S)
    sp.command(f"refuse {REFUSED}", timeout_s=OPERATOR_S)  # and the controller refuses one move (a runtime error)
    asked = 0  # prompts seen up to the last Enter: any later one belongs to the next fault
    for resumed, (after, command, pendant, _) in enumerate(FAULTS):  # each fault resumes once
        sent = after
        if not until(lambda n=after: len(_targets(sp)) >= n, SESSION_S):
            log.append((command, f"the session never sent move {after}"))
            return
        t0 = time.monotonic()
        for _ in range(4):  # the session may ask again while the fault is still there
            if not until(lambda n=asked: _said(lines)[0] > n):
                log.append((command, "the session did not ask the operator"))
                return
            if pendant is not None:
                program = _commands(sp)  # the program the fault interrupted, before any re-upload
            for line in pendant or ():
                sp.command(line, timeout_s=OPERATOR_S)
            pendant = None
            time.sleep(0.2)
            asked = _said(lines)[0]
            terminal.enter.put("\n")
            if not until(lambda a=asked, r=resumed: _said(lines)[0] > a or _said(lines)[1] > r):
                log.append((command, "the session neither went on nor asked again"))
                return
            if _said(lines)[1] > resumed:
                break
        else:
            log.append((command, "the session asked four times and did not go on"))
            return
        log.append((command, sent, time.monotonic() - t0, program))


@pytest.fixture(scope="module")
def auto(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("emulated")
    rig_file = tmp / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(emulated_rig("127.0.0.1")))
    with emulated_controller(rig=str(rig_file), perfect_robot=False) as sp:
        raw = emulated_rig(sp.host)
        lines: list[str] = []
        terminal, done, log = Terminal(), threading.Event(), []
        injector = threading.Thread(target=_inject_faults, args=(sp, lines, terminal, done, log), daemon=True)
        session = Session(parse_rig(raw), tmp / "auto.mcap", progress=lines.append, move=True)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(sys, "stdin", terminal)  # the session asks the operator there
            injector.start()
            try:
                session.run()
            except BaseException:  # what the arm was sent, what the session said, the injector's log (an
                # interrupted session too: the terminal's "q" when nobody pressed Enter in time)
                said = [f"target {'accepted' if ok else 'refused'} {np.round(tf.pose6_from_T(T)[:3], 4)}"
                        for ok, T, *_ in _targets(sp)] + lines + [repr(log)]
                (tmp / "diagnostics.txt").write_text("\n".join(said))  # kept by a worker that crashes too
                print("\n".join(said))
                raise
            finally:
                done.set()
                injector.join(OPERATOR_S)
        yield sp, raw, session, lines, tmp / "auto.mcap", _targets(sp), _commands(sp), log


def test_move_session_through_ur_rtde_records_every_group(auto):
    sp, raw, session, lines, out, _, program, log = auto
    rec = open_recording(out)
    assert rec.complete
    assert {g: len(ix) for g, ix in rec.groups().items()} == {0: 4, 1: 4}
    for s in rec.samples(load_images=False):
        assert set(s.views) == {"wrist", "fixed"} and all(v.accepted for v in s.views.values())
    assert rec.meta.robot["controller_version"].startswith("5.11")
    assert rec.meta.robot["driver"] == "ur" and rec.meta.robot["control"] is True
    # the moves went through ur_rtde's control script on the emulator (the latest program is the
    # one uploaded after the last fault: the earlier ones as they were just before each fault)
    carried_out = set(program).union(*(entry[-1] for entry in log if len(entry) == 4))
    assert "movel" in program and {"movel", "is_pose_within_safety_limits"} <= carried_out


def test_every_fault_mid_move_pauses_until_the_operator_confirms_and_no_sample_is_lost(auto):
    _, _, session, lines, out, targets, _, log = auto
    # every fault was injected, the session asked the operator and went on after the Enter
    assert [entry[0] for entry in log] == [command for _, command, _, _ in FAULTS], log
    assert all(len(entry) == 4 for entry in log), log
    # ... each one mid-move: the interrupted move was sent again once the fault was cleared, except
    # after a protective stop (the move may have caused it): the arm backed off to where it started
    for command, sent, _, _ in log:
        again = np.allclose(targets[sent - 1][1], targets[sent][1], atol=1e-9)
        assert again == (command != "fault protective_stop"), (command, sent)
        if not again:
            assert np.abs(targets[sent][1] - targets[sent - 2][1]).max() < 2e-3  # back to the move's start
    rec = open_recording(out)
    assert rec.complete
    # none lost, none twice: every planned sample of every group, each index once
    assert {g: len(ix) for g, ix in rec.groups().items()} == {0: 4, 1: 4}
    indices = [s.index for s in rec.samples(load_images=False)]
    assert len(set(indices)) == len(indices) == 8
    # the recording and the operator's output show each fault as a pause and a resume, in order
    pauses = [e for e in rec.events if e.kind in ("fault", "resume")]
    assert [e.kind for e in pauses] == ["fault", "resume"] * len(FAULTS), [(e.kind, e.message) for e in pauses]
    for fault, (_, command, _, why) in zip(pauses[::2], FAULTS):
        assert re.search(why, fault.message), (command, fault.message)
    said = [line for line in lines if line.endswith("; pausing") or line == RESUMED]
    assert [line == RESUMED for line in said] == [False, True] * len(FAULTS), said
    assert session.summary.events["fault"] == session.summary.events["resume"] == len(FAULTS)
    # no pose was given up for a fault but the protective stop's (a view the judge rejects, and that
    # pose, are replaced, as without faults)
    skips = [e.message for e in rec.events if e.kind == "skip"]
    assert [m for m in skips if "protective stop ended the move" in m and "backed off" in m], skips
    skips = [m for m in skips if "protective stop ended the move" not in m]
    assert not [m for m in skips if "robot faults" in m or any(re.search(why, m) for *_, why in FAULTS)], skips


# the TCP error of the arm's default kinematic error (drivers/sim/robot_settings.py): ~0.75 mm RMS
# and ~0.055 deg; the reported poses carry it, the cameras do not
ARM_ERROR_MM, ARM_ERROR_DEG = 0.75, 0.055


def test_move_session_solves_to_the_simulated_truth(auto):
    _, raw, session, _, out, _, _, _ = auto
    rec = open_recording(out)
    truth = {n: np.asarray(raw["cameras"][n]["true_pose"]) for n in ("wrist", "fixed")}
    assert set(session.summary.truth) == {"wrist", "fixed"}  # the session knows the simulated truth ...
    assert np.allclose(rec.meta.extra["sim_truth"]["wrist"]["matrix"], truth["wrist"])  # ... and records it
    est = estimate(rec.samples(load_images=False), "wrist", "fixed")
    assert est.problem is None
    # 4 sigma of the solution plus twice the arm's own error; a mount off by 5 mm or 0.5 deg fails
    for T, name, sigma in ((est.X, "wrist", est.sigma_X), (est.Y, "fixed", est.sigma_Y)):
        rot, trans = tf.pose_error(T, truth[name])
        tol_mm, tol_deg = 4 * sigma[1] + 2 * ARM_ERROR_MM, 4 * sigma[0] + 2 * ARM_ERROR_DEG
        assert trans * 1e3 < tol_mm and np.degrees(rot) < tol_deg, (name, trans * 1e3, np.degrees(rot), sigma)
        assert tol_mm < 5.0 and tol_deg < 0.5
    wrong = truth["wrist"].copy()
    wrong[:3, 3] += [0.005, 0, 0]
    assert tf.pose_error(est.X, wrong)[1] * 1e3 > 4 * est.sigma_X[1] + 2 * ARM_ERROR_MM


def test_the_sessions_report_shows_the_solves_residuals(auto, tmp_path):
    """The report of a session through ur_rtde: its per-camera and per-view RMS are the solve's own,
    as calibration.yaml holds them (the report once re-estimated the board poses and showed
    1.08 px against the bundle's 0.055 px on such a session)."""
    from hybrid_handeye.calibrate import pipeline
    from hybrid_handeye.calibrate.dataset import load_dataset
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    out, opts = auto[4], SolveOptions()
    result = pipeline.calibrate_path(out, tmp_path / "cal", options=opts)
    data = assert_report_is_the_solves(result, load_dataset(out, opts.load), tmp_path / "cal")
    assert {v.camera for v in data.views} == {"wrist", "fixed"} and len(data.views) == 16
    # simulated renders: the solve's residuals are the corner noise, a fraction of a pixel
    assert max(v.rms_px for v in data.views if not v.outlier) < 0.3


def test_the_emulator_reports_through_the_calibrated_table_the_mirror_holds(auto):
    """The poses recorded over RTDE are the emulator's calibrated table at the recorded joints, the
    table the session's mirror holds (to the reading noise: 0.02 mm, 0.001 deg per axis), and miss
    the nominal table's as a real UR's factory calibration does."""
    from hybrid_handeye.calibrate.bundle.arm_models import choose_arm, consistency

    _, raw, _, _, out, _, _, _ = auto
    mirror = build_rig_drivers(raw).world.robot  # not connected: its kinematics only
    rec = open_recording(out)
    samples = rec.samples(load_images=False)
    Q = np.array([s.joints for s in samples])
    A = np.array([s.T_base_tcp for s in samples])
    for q, a in zip(Q, A):
        T = mirror.kin.fk(q)
        assert np.linalg.norm(a[:3, 3] - T[:3, 3]) < 2e-4
        assert np.degrees(tf.rotation_angle(a[:3, :3] @ T[:3, :3].T)) < 0.01
    T_ft = mirror.kin.T_flange_tcp
    mm, _ = consistency(mirror.nominal_kin.params, Q, A, T_ft)
    assert mm > 0.5  # the nominal table misses them ...
    choice = choose_arm(rec.meta.robot, Q, A, T_ft)
    assert choice.name == "UR5", choice.note  # ... and the solve still takes it for the arm


def test_every_pose_the_emulator_was_sent_is_inside_the_rig_limits(auto):
    _, raw, session, _, out, targets, _, _ = auto
    m = raw["motion"]
    T0 = tf.T_from_pose6(open_recording(out).meta.extra["T_base_tcp_start"])
    # (the emulated arm may refuse a path near a singularity: the session then skips that pose)
    assert sum(ok for ok, *_ in targets) >= 2 * 4
    for _, T, speed, acc in targets:
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) <= m["max_distance_from_start_m"] + 1e-6
        assert np.degrees(tf.rotation_angle(T[:3, :3] @ T0[:3, :3].T)) <= m["max_rotation_from_start_deg"] + 1e-4
        assert speed <= m["max_speed_m_s"] + 1e-9 and acc <= m["max_acceleration_m_s2"] + 1e-9


def test_freedrive_session_moves_the_emulated_arm_by_hand_in_teach_mode(tmp_path):
    raw = emulated_rig("127.0.0.1", plan={"groups": 1, "moves_per_group": 3, "mode": "freedrive"})
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(raw))
    with emulated_controller(rig=str(rig_file), perfect_robot=False) as sp:
        raw["robot"]["host"] = sp.host
        _run(raw, tmp_path / "free.mcap", freedrive=True)
        program = _commands(sp)
        targets = _targets(sp)
        hands = [c for c in sp.command("dashboard").split("|") if c.startswith("sim hand_guide")]
    rec = open_recording(tmp_path / "free.mcap")
    assert rec.complete and len(rec.samples(load_images=False)) >= 3
    assert "teach_mode" in program and program.index("teach_mode") < program.index("end_teach_mode")
    assert len(hands) >= 2  # the simulated hand moved the arm to every view after the home one ...
    assert not [T for ok, T, *_ in targets if ok]  # ... and no move was commanded
    poses = [s.T_base_tcp for s in rec.samples(load_images=False)]
    assert min(np.linalg.norm(a[:3, 3] - b[:3, 3]) + tf.rotation_angle(a[:3, :3] @ b[:3, :3].T)
               for i, a in enumerate(poses) for b in poses[i + 1:]) > 0.01


def test_simulated_cameras_need_a_loopback_host_and_robot_sim_an_emulator():
    raw = emulated_rig("192.168.1.10")
    with pytest.raises(DriverError, match="robot.sim describes an emulated arm"):
        build_rig_drivers(raw)
    del raw["robot"]["sim"]
    with pytest.raises(DriverError, match="loopback address"):
        build_rig_drivers(raw)
    raw["robot"]["host"] = "127.0.0.1"
    raw["robot"]["sim"] = {"seed": 3, "no_such_key": 1}
    with pytest.raises(DriverError, match="robot.sim.no_such_key"):
        build_rig_drivers(raw)


def test_both_processes_start_the_arm_at_the_same_joints():
    """The example rig: the session's mirror and the emulator's arm agree before anything connects."""
    from pathlib import Path

    raw = yaml.safe_load((Path(__file__).resolve().parents[1] / "examples" / "emulated_ur_rig.yaml").read_text())
    assert parse_rig(raw).robot["driver"] == "ur"
    drivers = build_rig_drivers(raw)  # not connected: the mirror shows the computed start
    arm = emulator_robot(raw)
    mirror = drivers.world.robot
    assert np.array_equal(mirror.joints_at(), arm.joints_at())
    assert np.array_equal(mirror.true_T_base_tcp_at(), arm.true_T_base_tcp_at())
    # the same controller's table (the rig's factory calibration), off the nominal one by millimetres
    assert mirror.kin.params == arm.kin.params != arm.nominal_kin.params
    assert 1e-4 < np.linalg.norm(arm.T_base_tcp_at()[:3, 3] - arm.nominal_kin.fk(arm.joints_at())[:3, 3]) < 2e-2
    # the arm has the rig's kinematic error: the true pose is not the one the controller computes
    assert 1e-5 < np.linalg.norm(arm.true_T_base_tcp_at()[:3, 3] - arm.T_base_tcp_at()[:3, 3]) < 5e-3
    assert drivers.world.visible("wrist") > 0.9 and drivers.world.visible("fixed") > 0.9


def test_the_simulated_hand_moves_the_emulated_arm_only_in_teach_mode():
    from hybrid_handeye.drivers.sim.controller import dashboard
    from hybrid_handeye.drivers.sim.controller.server import RTDEServer
    from hybrid_handeye.drivers.sim.controller.sources import robot_state_source
    from hybrid_handeye.drivers.sim.robot import SimRobot

    robot = SimRobot({"driver": "sim", "sim": {"realtime": True}})
    robot.connect()
    server = RTDEServer(state_source=robot_state_source(robot))  # not started: the dashboard's replies only
    T = robot.T_base_tcp_at()
    T[:3, 3] += [0.03, -0.02, 0.01]
    cmd = dashboard.HAND_COMMAND + " " + " ".join(f"{v:.12f}" for v in tf.pose6_from_T(T))
    q0 = robot.joints_at()
    assert dashboard.reply(server, cmd).startswith("hand_guide: refused (the arm can be moved by hand only")
    assert np.array_equal(robot.joints_at(), q0)  # a programmed arm does not give way to a hand
    robot.set_freedrive(True)  # what the control script's teach_mode does
    words = dashboard.reply(server, cmd).split()
    assert words[:2] == ["hand_guide:", "ok"]
    assert np.allclose([float(w) for w in words[2:]], robot.joints_at(), atol=1e-10)
    assert np.abs(robot.T_base_tcp_at() - T).max() < 1e-9
    assert dashboard.reply(server, dashboard.HAND_COMMAND + " 1 2 3").startswith("hand_guide: refused (give six")


def test_teach_mode_ends_with_the_control_program():
    from hybrid_handeye.drivers.sim.controller import dashboard
    from hybrid_handeye.drivers.sim.controller.program import ControlProgram
    from hybrid_handeye.drivers.sim.controller.script import ControlScript
    from hybrid_handeye.drivers.sim.controller.server import RTDEServer
    from hybrid_handeye.drivers.sim.controller.sources import robot_state_source
    from hybrid_handeye.drivers.sim.robot import SimRobot

    robot = SimRobot({"driver": "sim", "sim": {"realtime": True}})
    robot.connect()
    server = RTDEServer(state_source=robot_state_source(robot), dashboard_port=None)
    names = ("movel", "stopl", "is_pose_within_safety_limits", "is_steady", "get_tcp_offset", "teach_mode",
             "end_teach_mode", "stop_script")
    prog = ControlProgram(server, ControlScript({n: i + 1 for i, n in enumerate(names)}, 0, 0), robot).start()
    server.program = prog
    try:
        server.store_inputs({"input_int_register_0": names.index("teach_mode") + 1})
        assert wait_until(lambda: robot.freedrive, 5.0)
        server.store_inputs({"input_int_register_0": 0})
        time.sleep(0.05)
        pose = " ".join(f"{v:.12f}" for v in tf.pose6_from_T(robot.T_base_tcp_at()))
        assert dashboard.reply(server, f"{dashboard.HAND_COMMAND} {pose}").startswith("hand_guide: ok")
        server.store_inputs({"input_int_register_0": names.index("stop_script") + 1})
        assert wait_until(lambda: not prog.running, 5.0) and prog.ended == "stopScript"
        assert wait_until(lambda: not robot.freedrive, 5.0)
        assert dashboard.reply(server, f"{dashboard.HAND_COMMAND} {pose}").startswith("hand_guide: refused")
    finally:
        prog.end("test over")


def test_sim_robot_refuses_a_rig_whose_host_is_not_loopback(tmp_path, capsys):
    from hybrid_handeye.acquire.cli import main

    rig = tmp_path / "rig.yaml"
    raw = emulated_rig("192.168.1.10")
    rig.write_text(yaml.safe_dump(raw))
    assert main(["sim-robot", "--rig", str(rig)]) == 2
    assert "loopback address only" in capsys.readouterr().err
    raw["robot"]["host"] = "127.0.0.1"
    raw["robot"]["sim"] = {"kinematic_error": {"link_mm": -1}}
    rig.write_text(yaml.safe_dump(raw))
    assert main(["sim-robot", "--rig", str(rig), "--host", "127.0.0.1"]) == 2
    assert "robot.sim.kinematic_error.link_mm" in capsys.readouterr().err


def test_a_move_the_controller_refuses_is_skipped_with_a_note_and_never_sent_again(auto):
    _, _, session, lines, out, targets, _, _ = auto
    refused = targets[REFUSED - 1]
    assert not refused[0]  # the controller refused it (its program ended with a runtime error)
    assert not [t for t in targets[REFUSED:] if np.allclose(t[1], refused[1], atol=1e-9)]  # never again
    rec = open_recording(out)
    notes = [e for e in rec.events if e.kind == "skip" and "refused the move, not sent again" in e.message]
    assert len(notes) == 1 and np.allclose(tf.T_from_pose6(notes[0].data["target"]), refused[1], atol=1e-6)
    # not taken for a stop: no prompt, no pause for it (the faults' pauses only)
    assert session.summary.events["fault"] == len(FAULTS)
    assert sum(line.endswith("; pausing") for line in lines) == len(FAULTS)

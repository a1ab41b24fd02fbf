"""Guided acquisition on the simulated rig: full session, envelope, faults, resume, truth."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.acquire.limiter import MotionLimits
from hybrid_handeye.acquire.session import Session, run_session
from hybrid_handeye.drivers.sim.example import example_rig
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.rig import parse_rig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def small_rig(**sections) -> dict:
    """The contract's simulated rig at 640x480, sped up; extra sections merged in."""
    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 500}}
    raw["capture"] = {"settle_s": 0.0}
    raw.update(copy.deepcopy(sections))
    return raw


def _session(raw, out, **kw):
    lines = kw.pop("lines", [])
    hook = kw.pop("hook", None)

    def progress(line):
        lines.append(line)
        if hook is not None:
            hook(line, session)

    session = Session(parse_rig(raw), out, progress=progress, **kw)
    return session, lines


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    out = tmp_path_factory.mktemp("acq") / "sim.mcap"
    session, lines = _session(small_rig(plan={"groups": 3}), out)
    summary = session.run()
    return session, summary, lines, out


def test_full_session_records_every_move_with_every_view_detected(full):
    session, summary, lines, out = full
    rec = open_recording(out)
    assert rec.complete
    samples = rec.samples(load_images=True)
    assert len(samples) == 30 and summary.samples == 30
    assert {g: len(ix) for g, ix in rec.groups().items()} == {0: 10, 1: 10, 2: 10}
    for s in samples:
        assert set(s.views) == {"wrist", "fixed"}
        for v in s.views.values():
            assert v.accepted and v.detection is not None and v.detection.count >= 12
            assert v.T_cam_board is not None and v.reprojection_rms_px < 1.0
            assert v.decode_image().shape[:2] == (480, 640)
    kinds = [e.kind for e in rec.events()]
    assert kinds.count("group_start") == 3 and kinds.count("group_end") == 3
    assert summary.accepted == {"wrist": 30, "fixed": 30} and not summary.rejected
    meta = rec.meta
    assert meta.rig_yaml and yaml.safe_load(meta.rig_yaml)["board"]["squares"] == [7, 5]
    assert meta.robot["controller_version"] and len(meta.robot["tcp_offset"]) == 6
    assert meta.cameras["wrist"]["mount"] == "wrist" and meta.cameras["fixed"]["device_id"]
    assert np.allclose(meta.cameras["fixed"]["intrinsics"]["K"], small_rig()["cameras"]["fixed"]["intrinsics"]["K"])
    assert any("group 3 of 3, move 10 of 10" in line for line in lines)
    assert any("1-sigma" in line for line in lines)


def test_every_commanded_target_is_inside_the_envelope(full):
    session, *_ = full
    limits = session.limits
    T0 = session.limiter.T_start
    sent = session.robot.commanded_targets
    assert len(sent) >= 30
    for c in sent:
        T = np.asarray(c.T_base_tcp)
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) <= limits.max_distance_from_start_m + 1e-9
        assert np.degrees(tf.rotation_angle(T[:3, :3] @ T0[:3, :3].T)) <= limits.max_rotation_from_start_deg + 1e-9
        assert c.speed <= limits.max_speed_m_s and c.acceleration <= limits.max_acceleration_m_s2


def test_solving_the_recorded_poses_recovers_the_simulated_truth(full):
    from hybrid_handeye.acquire.live_estimate import pose_data
    from hybrid_handeye.calibrate.solvers import solve

    session, summary, _, out = full
    data = pose_data(open_recording(out).samples(load_images=False), "wrist", "fixed")
    sol = solve(data)
    for T, truth in ((sol.X, summary.truth["wrist"]), (sol.Y, summary.truth["fixed"])):
        rot, trans = tf.pose_error(T, truth)
        assert trans < 2e-3 and np.degrees(rot) < 0.2
    # the live estimate shown after the last group is the same calibration
    est = summary.estimates[0]
    assert tf.pose_error(est.X, summary.truth["wrist"])[1] < 2e-3
    assert est.axis_spread > 0.2


def test_interrupted_session_is_closed_cleanly_and_resumes_to_completion(tmp_path):
    out = tmp_path / "cut.mcap"
    raw = small_rig(plan={"groups": 2, "moves_per_group": 6})

    def cut(line, session):
        if line.startswith("group 2 of 2, move 3 of 6"):
            raise KeyboardInterrupt

    session, lines = _session(raw, out, hook=cut)
    with pytest.raises(KeyboardInterrupt):
        session.run()
    rec = open_recording(out)
    assert rec.complete  # closed cleanly
    assert len(rec.samples(load_images=False)) == 9
    assert any("--resume" in line for line in lines)
    session2, lines2 = _session(raw, None, resume=out)
    summary = session2.run()
    rec = open_recording(out)
    complete = [e.group for e in rec.events() if e.kind == "group_end" and e.data.get("complete")]
    assert len(complete) == 2 and summary.groups_completed == 2
    assert len(rec.samples(load_images=False)) == 9 + 6  # nothing lost, one more group
    assert any(e.kind == "resume" for e in rec.events())
    # the summary counts the groups inspect lists: the interrupted one stays in the file
    assert len(rec.groups()) == 3
    assert summary.groups_text().startswith("2 of 2 groups (the file holds 3 groups: 1 more incomplete group")
    assert any(line.startswith("resuming") and "1 incomplete group" in line for line in lines2), lines2
    interrupted = [e for e in rec.events() if e.kind == "fault"]
    assert interrupted and interrupted[0].message.startswith("session interrupted")


def test_robot_faults_mid_group_are_recovered(tmp_path):
    out = tmp_path / "fault.mcap"
    raw = small_rig(plan={"groups": 1, "moves_per_group": 5})
    injected = []

    def fault(line, session):
        if "move 2 of 5" in line and not injected:
            session.robot.inject_fault("protective_stop", after_s=0.05)
            injected.append("stop")
        elif "move 4 of 5" in line and len(injected) == 1:
            session.robot.inject_disconnect(after_s=0.0)
            injected.append("link")

    session, lines = _session(raw, out, hook=fault)
    summary = session.run()
    assert injected == ["stop", "link"]
    rec = open_recording(out)
    kinds = [e.kind for e in rec.events()]
    assert kinds.count("fault") == 2 and kinds.count("resume") >= 2
    assert len(rec.samples(load_images=False)) == 5 and summary.groups_completed == 1


def test_camera_timeout_is_retried(tmp_path):
    out = tmp_path / "cam.mcap"
    raw = small_rig(plan={"groups": 1, "moves_per_group": 3})

    def unplug(line, session):
        if "move 1 of 3" in line:
            session.cameras["fixed"].inject_failure()

    session, _ = _session(raw, out, hook=unplug)
    session.run()
    rec = open_recording(out)
    assert len(rec.samples(load_images=False)) == 3
    assert any(e.kind == "retry" and "fixed" in e.message for e in rec.events())


class RecordingRealRobot:
    """A 'real' robot at the library boundary: a simulated UR5 underneath, but every command is
    recorded and the session must treat it as real (no motion without --move)."""

    def __init__(self, sim):
        self.sim = sim
        self.sent = []

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def __enter__(self):
        self.sim.connect()
        return self

    def __exit__(self, *exc):
        self.sim.close()

    def move_to(self, T, speed, acceleration):
        self.sent.append((np.array(T), speed, acceleration))
        self.sim.move_to(T, speed, acceleration)


@pytest.fixture
def real_rig(monkeypatch):
    """A rig whose robot driver is 'ur' but whose drivers are built from the simulation (no network)."""
    import hybrid_handeye.drivers.factory as factory
    from hybrid_handeye.drivers.sim.camera import SimCamera
    from hybrid_handeye.drivers.sim.robot import SimRobot
    from hybrid_handeye.drivers.sim.world import SimWorld
    from hybrid_handeye.drivers.ur_settings import URSettings

    built = {}

    class InFrontOperator:
        def __init__(self, world):
            self.world = world

        def place_board(self, group, n_groups=None, hint=""):
            w = self.world
            T_cam = w.T_base_camera("wrist")
            R = T_cam[:3, :3]
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = T_cam[:3, 3] + 0.45 * R[:, 2] - R @ w.board.centre()
            w.set_board_pose(T)

    def build(raw):
        sim = SimRobot({"driver": "sim", "sim": {"time_scale": 500}})
        world = SimWorld(sim, raw["board"])
        cams = {n: SimCamera(n, c, world) for n, c in raw["cameras"].items()}
        robot = RecordingRealRobot(sim)
        built["robot"] = robot
        return factory.RigDrivers(robot=robot, cameras=cams, world=world, operator=InFrontOperator(world))

    monkeypatch.setattr(factory, "build_rig_drivers", build)
    real_check = factory.check_rig_drivers

    def check(raw, where="rig file"):  # the rig as its drivers see it: a UR and the cameras the test simulates
        real_check({**raw, "robot": {"driver": "sim"}}, where)
        URSettings.parse(raw["robot"])

    monkeypatch.setattr(factory, "check_rig_drivers", check)
    raw = small_rig(plan={"groups": 1, "moves_per_group": 4})
    raw["robot"] = {"driver": "ur", "host": "192.168.1.10"}
    del raw["cameras"]["fixed"]
    return raw, built


def test_real_robot_does_not_move_without_move(real_rig, tmp_path):
    raw, built = real_rig
    with pytest.raises(SessionError, match="--move"):
        run_session(parse_rig(raw), tmp_path / "real.mcap", progress=lambda line: None)
    assert "robot" not in built or built["robot"].sent == []  # refused before connecting
    assert not (tmp_path / "real.mcap").exists()
    # motion.allow: true in the rig file is the other way to allow it; move=False overrides it
    raw["motion"] = {"allow": True}
    with pytest.raises(SessionError, match="--move"):
        run_session(parse_rig(raw), tmp_path / "real.mcap", move=False, progress=lambda line: None)
    assert Session(parse_rig(raw), tmp_path / "real.mcap").allowed


def test_dry_run_plans_without_moving_or_recording(real_rig, tmp_path):
    raw, built = real_rig
    lines = []
    summary = run_session(parse_rig(raw), tmp_path / "dry.mcap", dry_run=True, move=True, progress=lines.append)
    assert len(summary.planned) == 4 and built["robot"].sent == []
    assert not (tmp_path / "dry.mcap").exists()
    assert sum(1 for line in lines if "rotvec" in line) == 4


def test_real_robot_with_move_stays_inside_conservative_defaults(real_rig, tmp_path):
    raw, built = real_rig
    summary = run_session(parse_rig(raw), tmp_path / "moved.mcap", move=True, progress=lambda line: None)
    assert summary.samples == 4
    lim = MotionLimits.from_section({}, simulated=False)
    sent = built["robot"].sent
    T0 = tf.T_from_pose6(np.asarray(open_recording(tmp_path / "moved.mcap").meta.extra["T_base_tcp_start"]))
    assert len(sent) >= 5
    for T, s, a in sent:
        assert s <= lim.max_speed_m_s and a <= lim.max_acceleration_m_s2
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) <= lim.max_distance_from_start_m + 1e-9
        assert np.degrees(tf.rotation_angle(T[:3, :3] @ T0[:3, :3].T)) <= lim.max_rotation_from_start_deg + 1e-9


def test_cli_runs_a_small_simulated_rig_and_reports_user_errors(tmp_path, capsys):
    from hybrid_handeye.acquire.cli import main

    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(small_rig(plan={"groups": 1, "moves_per_group": 3})))
    out = tmp_path / "cli.mcap"
    assert main(["acquire", "--rig", str(rig), "--out", str(out), "--quiet"]) == 0
    assert "recorded 3 samples" in capsys.readouterr().out
    assert main(["acquire", "--rig", str(rig), "--out", str(out)]) == 2  # never overwritten
    assert "already exists" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(small_rig(motion={"max_speed_m_s": -1})))
    assert main(["acquire", "--rig", str(bad), "--out", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert "motion.max_speed_m_s" in err and "Traceback" not in err


def test_freedrive_captures_each_new_still_pose(real_rig, tmp_path):
    from hybrid_handeye.acquire.planner import rotate_about_point, spread_axes

    raw, built = real_rig
    raw["plan"] = {"groups": 1, "moves_per_group": 4, "mode": "freedrive"}
    state = {"dragged": 0, "targets": None}

    def hand(dt):
        # the operator's hand: after every capture, drag the arm to the next view and let go
        s = session
        if not getattr(s.robot, "freedrive", False) or s.summary.samples < state["dragged"]:
            return
        if state["targets"] is None:
            T0 = s.robot.T_base_tcp_at()
            pivot = s.cameras["wrist"].world.board_centre_base()
            axes = spread_axes(6, np.random.default_rng(0))
            R = T0[:3, :3]
            state["targets"] = [rotate_about_point(T0, R @ a, np.radians(12 * (-1) ** k), pivot)
                                for k, a in enumerate(axes)]
        if state["dragged"] < len(state["targets"]):
            s.robot.sim.drag_to(state["targets"][state["dragged"]])
            state["dragged"] += 1

    session = Session(parse_rig(raw), tmp_path / "free.mcap", progress=lambda line: None, move=False)
    session.sleep = hand
    summary = session.run()
    assert summary.samples == 4 and built["robot"].sent == []  # nothing commanded: the hand moved it
    rec = open_recording(tmp_path / "free.mcap")
    poses = np.array([s.T_base_tcp for s in rec.samples(load_images=False)])
    for i in range(4):
        for j in range(i):
            assert np.degrees(tf.rotation_angle(poses[i][:3, :3] @ poses[j][:3, :3].T)) > 5.0


def test_session_killed_hard_leaves_a_file_that_resumes_to_completion(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    rig = tmp_path / "rig.yaml"
    raw = small_rig(plan={"groups": 2, "moves_per_group": 4})
    rig.write_text(yaml.safe_dump(raw))
    out = tmp_path / "killed.mcap"
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "hybrid_handeye.acquire.cli", "acquire", "--rig", str(rig), "--out", str(out)]
    proc = subprocess.Popen(cmd,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=root)
    seen = []
    try:
        for line in proc.stdout:
            seen.append(line)
            if line.startswith("group 2 of 2, move 2 of 4"):
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "".join(seen)
    summary = run_session(parse_rig(raw), None, resume=out, progress=lambda line: None)
    rec = open_recording(out)
    assert rec.complete and summary.groups_completed == 2
    complete = [e.group for e in rec.events() if e.kind == "group_end" and e.data.get("complete")]
    assert len(complete) == 2
    n = len(rec.samples(load_images=False))
    assert n >= 4 + 2 + 4  # the killed group's flushed samples are kept


def test_contract_only_sim_rig_runs_with_defaults(tmp_path):
    raw = example_rig(640, 480)  # board, robot: {driver: sim}, cameras with true_pose + intrinsics only
    summary = run_session(parse_rig(raw), tmp_path / "contract.mcap", groups=1, progress=lambda line: None)
    assert summary.samples == 10 and summary.groups_completed == 1
    assert summary.accepted == {"wrist": 10, "fixed": 10}


def test_target_uncertainty_stops_the_session_early(tmp_path):
    raw = small_rig(plan={"groups": 4, "moves_per_group": 5})
    session, lines = _session(raw, tmp_path / "target.mcap", target_sigma_mm=20.0)
    summary = session.run()
    assert summary.stopped_early and summary.groups_completed == 2  # never before two board poses
    assert summary.estimates[0].worst_sigma_mm() <= 20.0
    assert any("target uncertainty" in line for line in lines)
    # said with --quiet too (the acquire command prints the notes after its summary line)
    assert summary.notes() == ["stopped early after 2 of 4 groups: every camera's 1-sigma translation reached "
                               "the target of 20 mm (--target-sigma-mm)."]


def test_a_pose_whose_views_fail_is_retried_then_replaced(tmp_path, monkeypatch):
    import hybrid_handeye.acquire.session as session_mod

    calls = {"wrist": 0}

    class BlurringJudge(session_mod.ViewJudge):
        def __call__(self, cam, frame, reference=None):
            view, sharp = super().__call__(cam, frame, reference)
            if cam.name == "wrist":
                calls["wrist"] += 1
                if calls["wrist"] in (3, 4):  # the second move's capture and its retry come out blurred
                    view.accepted, view.reject_reason = False, "blur"
            return view, sharp

    monkeypatch.setattr(session_mod, "ViewJudge", BlurringJudge)
    raw = small_rig(plan={"groups": 1, "moves_per_group": 4}, capture={"settle_s": 0.0, "pose_retries": 1})
    session, _ = _session(raw, tmp_path / "replace.mcap")
    summary = session.run()
    rec = open_recording(tmp_path / "replace.mcap")
    samples = rec.samples(load_images=False)
    good = [s for s in samples if all(v.accepted for v in s.views.values())]
    assert len(good) == 4 and summary.groups_completed == 1
    bad = [s for s in samples if not s.views["wrist"].accepted]
    assert len(bad) == 1 and bad[0].views["wrist"].reject_reason == "blur" and bad[0].views["fixed"].accepted
    kinds = [e.kind for e in rec.events()]
    assert "retry" in kinds and "skip" in kinds


def test_board_never_seen_is_a_session_error_and_the_file_is_closed(tmp_path):
    from hybrid_handeye.acquire.cli import main

    raw = small_rig(plan={"groups": 1, "moves_per_group": 3}, capture={"settle_s": 0.0, "max_reprojection_px": 1e-6})
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(raw))
    with pytest.raises(SessionError, match="do not all see the board"):
        run_session(parse_rig(raw), tmp_path / "unseen.mcap", progress=lambda line: None)
    assert open_recording(tmp_path / "unseen.mcap").complete
    assert main(["acquire", "--rig", str(rig), "--out", str(tmp_path / "u2.mcap"), "--quiet"]) == 2


def test_example_rig_files(tmp_path):
    from pathlib import Path

    from hybrid_handeye.recordings.rig import load_rig

    root = Path(__file__).resolve().parents[1] / "examples"
    sim = Session(load_rig(root / "sim_rig.yaml"), tmp_path / "a.mcap")
    assert sim.simulated and sim.allowed and sim.n_groups == 5 and sim.n_moves == 10
    real = Session(load_rig(root / "ur5_two_oak.yaml"), tmp_path / "b.mcap")
    assert not real.simulated and not real.allowed
    assert real.rig.cameras["wrist"].driver == "oak" and real.rig.cameras["fixed"].driver == "oak"
    lim = real.limits
    assert lim.max_speed_m_s <= 0.1 and lim.max_distance_from_start_m <= 0.25 and lim.max_rotation_from_start_deg <= 35
    with pytest.raises(SessionError, match="--move"):
        real.run()  # refused before any driver is built: nothing connects to 192.168.1.10
    assert real._raw_for_drivers()["robot"]["control"] is False  # read-only unless motion is allowed


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(max_dist=st.floats(0.03, 0.5), max_rot=st.floats(8.0, 80.0), speed=st.floats(0.01, 1.0),
       cap=st.floats(0.02, 0.5), seed=st.integers(0, 1000))
def test_no_command_ever_leaves_a_random_envelope(tmp_path_factory, max_dist, max_rot, speed, cap, seed):
    raw = small_rig(plan={"groups": 1, "moves_per_group": 3, "seed": seed},
                    motion={"max_distance_from_start_m": max_dist, "max_rotation_from_start_deg": max_rot,
                            "speed_m_s": speed, "max_speed_m_s": cap})
    out = tmp_path_factory.mktemp("env") / "env.mcap"
    session, _ = _session(raw, out)
    try:
        session.run()
    except SessionError:
        pass  # a tight envelope may make the session give up; it must still never leave it
    T0 = session.limiter.T_start
    for c in session.robot.commanded_targets:
        T = np.asarray(c.T_base_tcp)
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) <= max_dist + 1e-9
        assert np.degrees(tf.rotation_angle(T[:3, :3] @ T0[:3, :3].T)) <= max_rot + 1e-9
        assert c.speed <= min(speed, cap) + 1e-12


def test_an_envelope_too_small_for_any_move_ends_with_a_session_error(tmp_path):
    raw = small_rig(plan={"groups": 2, "moves_per_group": 3},
                    motion={"max_distance_from_start_m": 0.002, "max_rotation_from_start_deg": 8.0})
    with pytest.raises(SessionError, match="(in a row|do not all see)"):
        run_session(parse_rig(raw), tmp_path / "tiny.mcap", progress=lambda line: None)
    rec = open_recording(tmp_path / "tiny.mcap")
    ends = [e for e in rec.events() if e.kind == "group_end"]
    assert rec.complete and ends and not any(e.data.get("complete") for e in ends)
    assert any(e.kind == "note" and "max_distance_from_start_m" in e.message for e in rec.events())


def test_cli_refuses_to_move_the_real_example_rig_without_move(tmp_path, capsys):
    from pathlib import Path

    from hybrid_handeye.acquire.cli import main

    rig = Path(__file__).resolve().parents[1] / "examples" / "ur5_two_oak.yaml"
    assert main(["acquire", "--rig", str(rig), "--out", str(tmp_path / "r.mcap")]) == 2
    err = capsys.readouterr().err
    assert "--move" in err and "Traceback" not in err
    assert not (tmp_path / "r.mcap").exists()
    assert main(["acquire", "--rig", str(rig)]) == 2  # neither --out nor --resume nor --dry-run
    assert "--out" in capsys.readouterr().err


def test_planning_from_a_rough_mount_guess_still_keeps_the_board_in_view(tmp_path):
    # the planner only knows "camera at the tcp, looking along the tool axis", not the simulated truth
    raw = small_rig(plan={"groups": 1, "moves_per_group": 6, "wrist_guess": [0, 0, 0, 0, 0, 0]})
    summary = run_session(parse_rig(raw), tmp_path / "guess.mcap", progress=lambda line: None)
    assert summary.samples == 6 and summary.accepted["wrist"] == 6 and not summary.rejected


def test_the_captures_detections_fill_the_recordings_detection_cache_exactly(full, monkeypatch):
    # acquire.detection_prefill: the first offline load detects nothing, and what it reads from
    # the cache is bit for bit what detecting the stored images again gives
    from hybrid_handeye.calibrate import detect_run
    from hybrid_handeye.calibrate.dataset import LoadOptions, load_dataset

    session, summary, lines, out = full
    detected = []
    real = detect_run._run
    monkeypatch.setattr(detect_run, "_run", lambda todo, *a, **k: detected.extend(todo) or real(todo, *a, **k))
    cached = load_dataset(out, LoadOptions(workers=1))
    assert detected == [] and len(cached.views) == 60
    fresh = load_dataset(out, LoadOptions(workers=1, detection_cache=False))
    assert len(detected) == 60
    assert [(v.camera, v.sample, v.detector) for v in cached.views] == [(v.camera, v.sample, v.detector)
                                                                         for v in fresh.views]
    for a, b in zip(cached.views, fresh.views):
        np.testing.assert_array_equal(a.corner_ids, b.corner_ids)
        np.testing.assert_array_equal(a.corners_px, b.corners_px)

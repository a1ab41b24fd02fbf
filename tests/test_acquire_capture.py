"""Capture pieces without a session: settings, waiting for a still arm, camera retries, view
judging, the operator who watches the board."""

from __future__ import annotations

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.capture import (
    CameraModel,
    CaptureSettings,
    ViewJudge,
    grab_all,
    wait_until_steady,
)
from hybrid_handeye.acquire.errors import NotSteady, SessionError
from hybrid_handeye.acquire.operator import PromptOperator, WatchingOperator
from hybrid_handeye.drivers.base import Frame, RobotState
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.recordings.rig import BoardSpec


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


class ScriptedRobot:
    """Reports poses from a script, one per state() call (then the last one forever)."""

    def __init__(self, poses, moving=None):
        self.poses = list(poses)
        self.moving = list(moving or [False] * len(self.poses))
        self.i = 0

    def state(self):
        k = min(self.i, len(self.poses) - 1)
        self.i += 1
        return RobotState(self.poses[k], np.zeros(6), float(k), k, moving=self.moving[k])


def _T(x=0.0, angle_deg=0.0):
    return tf.make_T(tf.exp_so3([0, 0, np.radians(angle_deg)]), [x, 0.2, 0.3])


def test_settings_defaults_and_errors():
    s = CaptureSettings.from_section({}, board_corners=24, simulated=False)
    assert s.min_corners == 10 and s.settle_s == 0.5 and s.image_format == "png"
    assert CaptureSettings.from_section({}, 24, simulated=True).settle_s < 0.1
    for section, key in (({"min_corners": 2}, "min_corners"), ({"image_format": "tiff"}, "image_format"),
                         ({"max_reprojection_px": -1}, "max_reprojection_px"), ({"blur": 3}, "blur")):
        with pytest.raises(SessionError, match=key):
            CaptureSettings.from_section(section, 24, simulated=False)


def test_wait_until_steady_needs_the_pose_to_hold_for_settle_time():
    clock = FakeClock()
    s = CaptureSettings.from_section({"settle_s": 0.2}, 24, simulated=False)
    # moving (flag), then creeping 1 mm per reading, then still
    poses = [_T(0.0)] * 3 + [_T(0.001 * k) for k in range(1, 6)] + [_T(0.005)]
    robot = ScriptedRobot(poses, moving=[True] * 3 + [False] * 6)
    st = wait_until_steady(robot, s, sleep=clock.sleep, clock=clock)
    assert np.allclose(st.T_base_tcp, _T(0.005))
    assert clock.t >= 0.2 + 8 * 0.005 - 1e-9  # it waited through the motion and the settle time
    with pytest.raises(NotSteady, match="steady_timeout_s"):
        wait_until_steady(ScriptedRobot([_T(0.002 * k) for k in range(10000)]),
                          CaptureSettings.from_section({"settle_s": 0.2, "steady_timeout_s": 1.0}, 24, False),
                          sleep=clock.sleep, clock=clock)


class FlakyCamera:
    def __init__(self, name, failures):
        self.name = name
        self.failures = failures
        self.reconnects = 0

    def grab(self, timeout_s=2.0):
        if self.failures > 0:
            self.failures -= 1
            raise DriverError(f"camera {self.name}: no frame within {timeout_s} s")
        return Frame(np.zeros((4, 4), np.uint8), 1)

    def close(self):
        pass

    def connect(self):
        self.reconnects += 1

    def lock_focus_and_exposure(self):
        return {}


def test_camera_timeouts_are_retried_then_reported():
    s = CaptureSettings.from_section({"grab_retries": 3}, 24, simulated=True)
    retries = []
    cams = {"a": FlakyCamera("a", 2), "b": FlakyCamera("b", 0)}
    frames = grab_all(cams, s, on_retry=lambda n, why: retries.append(n))
    assert set(frames) == {"a", "b"} and retries == ["a", "a"] and cams["a"].reconnects == 1
    with pytest.raises(DriverError, match="after 4 tries"):
        grab_all({"c": FlakyCamera("c", 10)}, s)


def test_view_judge_accepts_a_sharp_view_and_rejects_blur_and_missing_board():
    import cv2
    from hybrid_handeye.drivers.sim.board import BoardTexture, SimBoard
    from hybrid_handeye.drivers.sim.render import BoardRenderer

    spec = BoardSpec()
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    dist = np.zeros(5)
    r = BoardRenderer(640, 480, K, dist, BoardTexture(SimBoard.from_config(spec.to_dict())), noise_sigma=1.0)
    T = tf.make_T(tf.exp_so3([0.2, -0.1, 0.05]), [-0.14, -0.10, 0.5])
    img = r.render(T)
    cam = CameraModel("wrist", K, dist)
    judge = ViewJudge(spec, CaptureSettings.from_section({"min_sharpness": 20.0}, 24, simulated=True))
    view, sharp = judge(cam, Frame(img, 5))
    assert view.accepted and view.detection.count == 24 and view.reprojection_rms_px < 0.5
    rot, trans = tf.pose_error(view.T_cam_board, T)
    assert trans < 2e-3 and np.degrees(rot) < 0.3
    blurred, _ = judge(cam, Frame(cv2.GaussianBlur(img, (0, 0), 4.0), 6))
    assert not blurred.accepted and blurred.reject_reason in ("blur", "not_seen", "too_few_corners")
    # relative test: a view far less sharp than the same camera's home view is blurred
    soft = cv2.GaussianBlur(img, (0, 0), 1.2)
    assert judge(cam, Frame(soft, 9))[0].accepted
    assert judge(cam, Frame(soft, 9), reference=sharp)[0].reject_reason == "blur"
    assert judge(cam, Frame(img, 9), reference=sharp)[0].accepted
    empty, _ = judge(cam, Frame(np.full((480, 640), 120, np.uint8), 7))
    assert not empty.accepted and empty.reject_reason == "not_seen"
    strict = ViewJudge(spec, CaptureSettings.from_section({"max_reprojection_px": 1e-4}, 24, simulated=True))
    assert strict(cam, Frame(img, 8))[0].reject_reason == "high_reprojection"


def test_prompt_operator_waits_for_enter_and_q_stops():
    asked = []
    op = PromptOperator(progress=lambda line: None, read=lambda prompt: asked.append(prompt) or "")
    op.place_board(1, 5)
    assert "Board pose 2 of 5" in asked[0]
    with pytest.raises(KeyboardInterrupt):
        PromptOperator(read=lambda prompt: "q").place_board(0)


def test_watching_operator_goes_on_once_the_board_moved_and_settled():
    clock = FakeClock()
    old = tf.make_T(np.eye(3), [0.0, 0.0, 0.6])
    new = tf.make_T(tf.exp_so3([0.3, 0, 0]), [0.1, 0.0, 0.6])
    moving = [tf.make_T(np.eye(3), [0.05 + 0.005 * k, 0, 0.6]) for k in range(10)]
    seq = [old] * 20 + [None] * 5 + moving + [new] * 40
    it = iter(seq)
    op = WatchingOperator(lambda: next(it), progress=lambda line: None, settle_s=1.5, sleep=clock.sleep,
                          clock=clock)
    op.last = old
    op.place_board(1)
    assert np.allclose(op.last, new)
    assert clock.t >= 3.5 + 1.5 - 1e-9  # not before the board stopped moving and held still
    still = WatchingOperator(lambda: old, progress=lambda line: None, timeout_s=5.0, sleep=clock.sleep, clock=clock)
    still.last = old  # the board was never moved from the last group's pose
    with pytest.raises(SessionError, match="did not move") as err:
        still.place_board(2)
    assert "session.watch_board: false" in str(err.value)  # the setting that exists (no --watch-board option)


def test_settings_no_view_could_pass_are_refused():
    for section, key, fix in (({"min_corners": 25}, "min_corners", "24"),  # more than the board has
                              ({"max_reprojection_px": 0}, "max_reprojection_px", "> 0"),
                              ({"grab_timeout_s": 0}, "grab_timeout_s", "> 0"),
                              ({"steady_timeout_s": 0}, "steady_timeout_s", "> 0"),
                              ({"still_tolerance_mm": 0}, "still_tolerance_mm", "> 0")):
        with pytest.raises(SessionError, match=key) as err:
            CaptureSettings.from_section(section, 24, simulated=False)
        assert fix in str(err.value)
    assert CaptureSettings.from_section({"min_corners": 24}, 24, simulated=False).min_corners == 24

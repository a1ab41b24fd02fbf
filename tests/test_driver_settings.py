"""Hardware drivers' rig-file settings: a wrong type or range names the field (no traceback,
and a quoted "false" is never true). Constructors only: nothing connects."""

from __future__ import annotations

import pytest
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.oak import OakCamera
from hybrid_handeye.drivers.opencv_camera import OpenCVCamera
from hybrid_handeye.drivers.ur import URRobot

INTR = {"size": [640, 480], "K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}


@pytest.mark.parametrize("key, value", [
    ("control", "false"),  # bool("false") is True: a read-only request must not turn into control
    ("control", "no"),
    ("frequency", "fast"),
    ("stale_timeout_s", "abc"),
    ("stale_timeout_s", -1),
    ("connect_timeout_s", 0),
    ("moving_threshold", [1]),
    ("unlock_wait_s", float("nan")),
    ("dashboard_port", "x"),
    ("dashboard_port", 70000),
    ("tcp_offset", [0, 0, 0]),
    ("upper_range_registers", "true"),  # a quoted flag is refused, never taken as on
    ("stall_timeout_s", 0),
    ("mode_wait_s", -1),
])
def test_ur_settings(key, value):
    with pytest.raises(DriverError, match=f"robot.{key}"):
        URRobot({"driver": "ur", "host": "192.168.1.10", key: value})


def test_ur_settings_accept_the_documented_values():
    r = URRobot({"host": "h", "control": False, "frequency": 500, "stale_timeout_s": 1, "dashboard_port": None,
                 "tcp_offset": [0, 0, 0.1, 0, 0, 0]})
    assert r.control is False and r.settings.frequency == 500.0 and r.settings.dashboard_port is None
    assert r.settings.tcp_offset == (0.0, 0.0, 0.1, 0.0, 0.0, 0.0) and r.settings.stale_timeout_s == 1.0
    assert URRobot({"host": "h"}).control is True
    r = URRobot({"host": "h", "upper_range_registers": True, "stall_timeout_s": 4, "mode_wait_s": 30})
    assert r.settings.upper_range_registers is True and r.settings.stall_timeout_s == 4.0
    assert URRobot({"host": "h"}).settings.upper_range_registers is False


@pytest.mark.parametrize("key, value", [
    ("fps", "ten"), ("fps", 0), ("lens_position", "near"), ("lens_position", 300), ("exposure_us", 1.5e7),
    ("iso", "high"), ("auto_exposure_lock", "no"), ("white_balance_k", "warm"), ("timeout_s", -2),
    ("queue_size", 0), ("queue_size", 2.5),
])
def test_oak_settings(key, value):
    with pytest.raises(DriverError, match=f"cameras.wrist.{key}"):
        OakCamera("wrist", {"mount": "wrist", "driver": "oak", key: value})


@pytest.mark.parametrize("key, value", [
    ("autofocus", "false"), ("auto_exposure", "off"), ("timeout_s", "long"), ("fps", "x"), ("focus", "near"),
    ("exposure", [1]), ("backend", "vfw"), ("fourcc", "MJPEG"), ("resolution", [1920]), ("resolution", [0, 480]),
    ("device", True), ("device", ""),
])
def test_opencv_settings(key, value):
    with pytest.raises(DriverError, match=f"cameras.fixed.{key}"):
        OpenCVCamera("fixed", {"mount": "fixed", "driver": "opencv", "intrinsics": INTR, key: value})


def test_opencv_settings_take_the_documented_forms():
    cam = OpenCVCamera("fixed", {"intrinsics": INTR, "device": "2", "backend": "V4L2", "fourcc": "MJPG",
                                 "resolution": [640, 480]})
    assert (cam.device, cam.backend, cam.fourcc, cam.resolution) == (2, "v4l2", "MJPG", (640, 480))
    assert OpenCVCamera("fixed", {"intrinsics": INTR, "device": "rtsp://cam/1"}).device == "rtsp://cam/1"
    assert OpenCVCamera("fixed", {"intrinsics": INTR}).resolution == (640, 480)  # intrinsics.size


def test_unknown_oak_socket_names_the_field_and_the_choices():
    with pytest.raises(DriverError, match=r"cameras.wrist.socket: unknown OAK camera socket 'CAM_Z'.*CAM_A.*left"):
        OakCamera("wrist", {"mount": "wrist", "driver": "oak", "socket": "CAM_Z"})


@pytest.mark.parametrize("host", ["192.168.1.10:30004", " 192.168.1.10"])
def test_ur_host_with_a_port_or_blanks_is_refused(host):
    with pytest.raises(DriverError, match="robot.host"):
        URRobot({"driver": "ur", "host": host})

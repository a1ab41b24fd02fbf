"""OakCamera against a fake depthai at the library boundary (tests/fakes/fake_depthai.py)."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.oak import (
    INTRINSICS_TOLERANCE_PX,
    FrameIntrinsicsMismatch,
    OakCamera,
    describe_device,
    find_device,
    socket_name,
)

from tests.fakes.fake_depthai import FakeDevice, FakeSensor, make_fake_depthai


@pytest.fixture
def dai(monkeypatch):
    mod = make_fake_depthai([FakeDevice()])
    monkeypatch.setitem(sys.modules, "depthai", mod)
    return mod


def _cam(**cfg):
    base = {"driver": "oak", "device_id": "14442C10D13EABCE00", "socket": "CAM_A",
            "resolution": [1920, 1080], "fps": 10}
    base.update(cfg)
    return OakCamera("wrist", base)


def test_factory_intrinsics_at_the_chosen_resolution_and_14_coefficients(dai):
    with _cam() as cam:
        intr = cam.intrinsics()
        assert (intr.width, intr.height) == (1920, 1080)
        # IMX378 4056x3040 calibrated at fx 3000: scale to cover 1920x1080 (1920/4056), crop height
        s = 1920 / 4056
        assert intr.K[0, 0] == pytest.approx(3000 * s) and intr.K[1, 1] == pytest.approx(3001 * s)
        assert intr.K[0, 2] == pytest.approx(2030 * s)
        assert intr.K[1, 2] == pytest.approx(1518 * s - (3040 * s - 1080) / 2)
        assert intr.dist.shape == (14,) and intr.dist[0] == pytest.approx(0.1)
        assert ("getCameraIntrinsics", "CAM_A", 1920, 1080) in dai.fake_log.calls
        assert ("requestOutput", (1920, 1080), "BGR888i", "CROP", 10.0, False) in dai.fake_log.calls
        assert cam.device_id() == "14442C10D13EABCE00"
    assert dai.fake_log.closed == ["14442C10D13EABCE00"]
    assert ("stop",) in dai.fake_log.calls


def test_focus_locked_at_the_calibration_lens_position_from_the_first_frame(dai):
    with _cam() as cam:
        init = dai.fake_log.initial_controls[-1].ops
        assert ("setManualFocus", 131) in init
        assert init[0] == ("setAutoFocusMode", dai.CameraControl.AutoFocusMode.OFF)
        assert cam.grab().lens_position == 131
        locked = cam.lock_focus_and_exposure()
        assert locked == {"lens_position": 131, "auto_exposure_lock": True, "auto_white_balance_lock": True}
        sent = dai.fake_log.sent_controls[-1].ops
        assert ("setManualFocus", 131) in sent and ("setAutoExposureLock", True) in sent


def test_lens_position_and_manual_exposure_from_the_rig_file(dai):
    with _cam(lens_position=90, exposure_us=5000, iso=200, white_balance_k=4500) as cam:
        ops = dai.fake_log.initial_controls[-1].ops
        assert ("setManualFocus", 90) in ops
        assert ("setManualExposure", 5000, 200) in ops and ("setManualWhiteBalance", 4500) in ops
        assert cam.lock_focus_and_exposure() == {"lens_position": 90, "exposure_us": 5000, "iso": 200,
                                                 "white_balance_k": 4500}


def test_fixed_focus_mono_socket_gets_no_focus_command(dai):
    with _cam(socket="left", resolution=[1280, 800]) as cam:
        assert cam.socket_name == "CAM_B"
        assert not [op for op in dai.fake_log.initial_controls[-1].ops if op[0] == "setManualFocus"]
        assert cam.intrinsics().K[0, 0] == pytest.approx(800.0)


def test_frames_carry_host_synced_epoch_timestamps_and_skip_stale_queued_frames(monkeypatch):
    dai = make_fake_depthai([FakeDevice(stale_frames=3)])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with _cam() as cam:
        before = time.time_ns()
        f = cam.grab(timeout_s=1.0)
        after = time.time_ns()
        assert f.image.shape == (1080, 1920, 3) and f.image.dtype == np.uint8
        assert f.image[0, 0, 0] == 4  # frames 1..3 were queued before the call and skipped
        # the fake's exposure starts 1 ms after the call and lasts 8 ms: mid-exposure = +5 ms
        assert before + 4e6 <= f.host_time_ns <= after + 6e6
        assert f.exposure_us == pytest.approx(8000.0)
        assert f.device_time_ns is not None and f.device_time_ns < f.host_time_ns


def test_grab_timeout_is_a_driver_error(monkeypatch):
    dai = make_fake_depthai([FakeDevice()])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with _cam() as cam:
        dai.fake_devices[0].frames = False  # the device stops delivering mid-session
        with pytest.raises(DriverError, match="no frame from the OAK camera cameras.wrist"):
            cam.grab(timeout_s=0.2)


def test_connect_waits_for_the_first_frame_and_its_absence_is_a_driver_error(monkeypatch):
    import hybrid_handeye.drivers.oak as oak

    dai = make_fake_depthai([FakeDevice(frames=False)])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    monkeypatch.setattr(oak, "FIRST_FRAME_TIMEOUT_S", 0.2)
    with pytest.raises(DriverError, match="no frame from the OAK camera cameras.wrist"):
        _cam(timeout_s=0.1).connect()
    assert dai.fake_log.closed == ["14442C10D13EABCE00"]  # nothing left open


def test_device_not_found_lists_what_was_found_and_never_opens_anything(dai):
    with pytest.raises(DriverError) as e:
        _cam(device_id="18443010C1E4F51200").connect()
    assert "18443010C1E4F51200" in str(e.value) and "14442C10D13EABCE00" in str(e.value)
    assert dai.fake_log.opened == []


def test_no_device_fails_fast(monkeypatch):
    dai = make_fake_depthai([])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with pytest.raises(DriverError, match="no OAK device found"):
        OakCamera("fixed", {"socket": "CAM_A"}).connect()
    assert dai.fake_log.calls == [("getAllAvailableDevices",)]


def test_device_chosen_by_name_or_alone_and_ambiguity_is_an_error(monkeypatch):
    two = [FakeDevice(), FakeDevice(device_id="19443010A1B2C3D400", name="1.1.4")]
    dai = make_fake_depthai(two)
    monkeypatch.setitem(sys.modules, "depthai", dai)
    assert find_device("1.1.4").getDeviceId() == "19443010A1B2C3D400"
    with pytest.raises(DriverError, match="several OAK devices.*device_id"):
        find_device(None)
    one = make_fake_depthai([FakeDevice()])
    monkeypatch.setitem(sys.modules, "depthai", one)
    assert find_device(None).getDeviceId() == "14442C10D13EABCE00"


def test_unknown_socket_names_the_valid_ones():
    with pytest.raises(DriverError, match="unknown OAK camera socket 'CAM_Z'.*CAM_A.*rgb.*left"):
        socket_name("CAM_Z")
    assert socket_name("RGB") == "CAM_A" and socket_name("right") == "CAM_C" and socket_name("cam_d") == "CAM_D"
    with pytest.raises(DriverError, match="socket"):
        OakCamera("wrist", {"socket": "top"})


def test_socket_without_a_camera_on_this_device(dai):
    with pytest.raises(DriverError, match="no camera on CAM_D.*CAM_A, CAM_B, CAM_C"):
        _cam(socket="CAM_D").connect()
    assert dai.fake_log.closed == dai.fake_log.opened  # the device was released again


def test_open_and_start_failures_are_driver_errors(monkeypatch):
    dai = make_fake_depthai([FakeDevice(open_error="X_LINK_DEVICE_ALREADY_IN_USE")])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with pytest.raises(DriverError, match="could not be opened.*ALREADY_IN_USE"):
        _cam().connect()
    dai = make_fake_depthai([FakeDevice(start_error="sensor config not supported")])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with pytest.raises(DriverError, match="did not start.*resolution/fps"):
        _cam(fps=120).connect()
    assert dai.fake_log.closed == ["14442C10D13EABCE00"]


def test_missing_or_fisheye_calibration_and_rig_file_override(monkeypatch):
    sensors = [FakeSensor(calibrated=False), FakeSensor("CAM_B", model="Fisheye", autofocus=False)]
    dai = make_fake_depthai([FakeDevice(sensors=sensors)])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with pytest.raises(DriverError, match="no factory calibration for CAM_A"):
        _cam().connect()
    with pytest.raises(DriverError, match="Fisheye"):
        _cam(socket="CAM_B").connect()
    K = [[1400.0, 0, 960], [0, 1400.0, 540], [0, 0, 1]]
    override = {"size": [1920, 1080], "K": K, "dist": [0.1, 0, 0, 0, 0]}
    with pytest.raises(DriverError, match="lens_position is needed"):
        _cam(intrinsics=override).connect()
    with _cam(intrinsics=override, lens_position=120) as cam:
        np.testing.assert_allclose(cam.intrinsics().K, K)
        assert cam.grab().lens_position == 120
    with pytest.raises(DriverError, match="differs from cameras.wrist.resolution"):
        _cam(intrinsics={"size": [640, 480], "K": K, "dist": []})


def test_bad_settings_fail_at_construction():
    with pytest.raises(DriverError, match="resolution"):
        OakCamera("w", {"resolution": [1920]})
    with pytest.raises(DriverError, match="fps"):
        OakCamera("w", {"fps": 0})
    with pytest.raises(DriverError, match="lens_position"):
        OakCamera("w", {"lens_position": 300})


def test_describe_device_reports_sockets_and_intrinsics(dai):
    rec = describe_device(dai.Device.getAllAvailableDevices()[0], (1920, 1080))
    assert rec["id"] == "14442C10D13EABCE00" and rec["product"] == "OAK-D-PRO-AF"
    socks = {c["socket"]: c for c in rec["cameras"]}
    assert set(socks) == {"CAM_A", "CAM_B", "CAM_C"}
    assert socks["CAM_A"]["intrinsics"]["size"] == [1920, 1080] and socks["CAM_A"]["lens_position"] == 131
    assert socks["CAM_B"]["intrinsics"]["size"] == [1280, 800]  # mono sensor smaller than asked
    assert dai.fake_log.closed == ["14442C10D13EABCE00"]


def test_the_fake_mirrors_the_real_depthai_api():
    """Every depthai name drivers.oak uses exists in the installed depthai (no device needed)."""
    import importlib

    real = importlib.import_module("depthai")
    for owner, names in {
        real.Device: ["getAllAvailableDevices", "getConnectedCameras", "getConnectedCameraFeatures",
                      "readCalibration", "getProductName", "close"],
        real.CalibrationHandler: ["hasCameraCalibration", "getDistortionModel", "getCameraIntrinsics",
                                  "getDistortionCoefficients", "getLensPosition"],
        real.CameraFeatures: ["socket", "sensorName", "width", "height", "hasAutofocus"],
        real.DeviceInfo: ["getDeviceId", "name", "state", "protocol", "platform"],
        real.node.Camera: ["build", "requestOutput", "initialControl", "inputControl"],
        real.Node.Output: ["createOutputQueue"],
        real.Node.Input: ["createInputQueue"],
        real.MessageQueue: ["get"],
        real.InputQueue: ["send"],
        real.Pipeline: ["create", "start", "stop"],
        real.CameraControl: ["setAutoFocusMode", "setManualFocus", "setManualExposure", "setAutoExposureLock",
                             "setAutoWhiteBalanceLock", "setManualWhiteBalance"],
        real.ImgFrame: ["getCvFrame", "getTimestamp", "getTimestampDevice", "getExposureTime", "getLensPosition",
                        "getTransformation"],
        real.ImgTransformation: ["isValid", "getSize", "getSourceSize", "getIntrinsicMatrix",
                                 "getDistortionCoefficients", "getDistortionModel"],
        real.Clock: ["now"],
    }.items():
        missing = [n for n in names if not hasattr(owner, n)]
        assert not missing, f"{owner.__name__} lacks {missing}"
    for s in SOCKETS_USED:
        assert hasattr(real.CameraBoardSocket, s)
    assert real.CameraExposureOffset.START and real.CameraExposureOffset.MIDDLE
    assert real.ImgResizeMode.CROP is not None and real.ImgFrame.Type.BGR888i is not None
    assert real.CameraControl.AutoFocusMode.OFF is not None and real.CameraModel.Perspective is not None
    assert "enableUndistortion" in real.node.Camera.requestOutput.__doc__
    # exception types and return values, not only names (all without a device)
    assert issubclass(real.MessageQueue.QueueException, Exception)
    assert not issubclass(real.MessageQueue.QueueException, RuntimeError)  # grab() must catch it by name
    fake = make_fake_depthai()
    assert fake.MessageQueue.QueueException.__mro__[1:] == (Exception, BaseException, object)
    with pytest.raises(RuntimeError):  # no camera data: a RuntimeError, as the fake's uncalibrated sensor
        real.CalibrationHandler().getLensPosition(real.CameraBoardSocket.CAM_A)
    assert "-> int" in real.CalibrationHandler.getLensPosition.__doc__  # 0 when there is no lens position
    assert "offset: depthai.CameraExposureOffset" in real.ImgFrame.getTimestampDevice.__doc__
    assert isinstance(real.CameraExposureOffset.MIDDLE, real.CameraExposureOffset)
    # a frame's own transformation: the same types and values from the real class and the fake
    for mod in (real, fake):
        t = mod.ImgFrame.getTransformation(real.ImgFrame()) if mod is real else mod.ImgFrame(
            np.zeros((2, 2, 3), np.uint8), real.Clock.now(), 1.0, 0, 0.0).getTransformation()
        assert t.isValid() is False and t.getSize() == (0, 0) and t.getSourceSize() == (0, 0)  # nothing set
        assert t.getIntrinsicMatrix() == [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    K = [[3000.1, 0.0, 2030.3], [0.0, 3001.7, 1518.9], [0.0, 0.0, 1.0]]
    ours, theirs = fake.ImgTransformation(4056, 3040, K), real.ImgTransformation(4056, 3040, K)
    assert ours.getIntrinsicMatrix() == theirs.getIntrinsicMatrix()  # float32, as lists of float lists
    assert ours.getSize() == theirs.getSize() and ours.getSourceSize() == theirs.getSourceSize()
    assert type(theirs.getSize()) is tuple and ours.isValid() and theirs.isValid()


SOCKETS_USED = [f"CAM_{c}" for c in "ABCDEFGH"]


def test_a_closed_queue_is_a_named_driver_error(dai):
    with _cam() as cam:
        cam._pipeline.stop()  # the device went away: depthai closes the queue
        with pytest.raises(DriverError, match="queue was closed"):
            cam.grab(timeout_s=0.5)


def test_a_calibration_without_a_lens_position_needs_one_in_the_rig_file(monkeypatch):
    dai = make_fake_depthai([FakeDevice(sensors=[FakeSensor(lens_position=0)])])  # depthai answers 0
    monkeypatch.setitem(sys.modules, "depthai", dai)
    with pytest.raises(DriverError, match="lens_position is needed"):
        _cam().connect()
    with _cam(lens_position=100) as cam:
        assert cam.grab().lens_position == 100


def test_device_and_host_timestamps_are_both_mid_exposure(dai):
    import datetime

    from tests.fakes.fake_depthai import ImgFrame

    with _cam() as cam:
        start = dai.Clock.now() + datetime.timedelta(milliseconds=200)  # after the grab call
        frame = ImgFrame(np.zeros((1080, 1920, 3), np.uint8), start, exposure_us=8000.0, lens=131,
                         device_offset_s=1000.0)
        cam._queue.get = lambda timeout=None: frame
        before = time.time_ns()
        f = cam.grab(timeout_s=1.0)
        after = time.time_ns()
        t0 = time.time_ns() - (dai.Clock.now() - start) / datetime.timedelta(microseconds=1) * 1000
    mid = start + datetime.timedelta(milliseconds=4)  # depthai's default device timestamp is the end
    expected_device = (mid - datetime.timedelta(seconds=1000)) / datetime.timedelta(microseconds=1) * 1000
    assert f.device_time_ns == pytest.approx(expected_device, abs=1e3)
    assert f.host_time_ns == pytest.approx(t0 + 4e6, abs=(after - before) + 2e6)  # mid-exposure, epoch


# -- the frames' own intrinsics (ImgFrame.getTransformation) -------------------------------------

def _cropping(monkeypatch, mode_size, **cfg):
    dai = make_fake_depthai([FakeDevice(sensors=[FakeSensor(mode_size=mode_size)])])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    return _cam(**cfg)


def test_the_fakes_sensor_mode_crops_as_depthais_own_transformations_compose():
    """The fake camera node's frame intrinsics for a cropping sensor mode equal the real
    ImgTransformation's crop, scale and crop of the same calibration."""
    import importlib

    real = importlib.import_module("depthai")
    sensor = FakeSensor(mode_size=(3840, 2160))
    dai = make_fake_depthai([FakeDevice(sensors=[sensor])])
    device = dai.Device(dai.Device.getAllAvailableDevices()[0])
    node = dai.Pipeline(device).create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
    node.requestOutput((1920, 1080), dai.ImgFrame.Type.BGR888i)
    ours = node.transformation()
    t = real.ImgTransformation(4056, 3040, [list(r) for r in sensor.K])
    t.addCrop((4056 - 3840) // 2, (3040 - 2160) // 2, 3840, 2160).addScale(0.5, 0.5)
    np.testing.assert_allclose(ours.getIntrinsicMatrix(), t.getIntrinsicMatrix(), atol=1e-3)
    assert ours.getSize() == t.getSize() == (1920, 1080) and ours.getSourceSize() == t.getSourceSize()


def test_a_cropping_sensor_mode_reports_the_frames_own_intrinsics(monkeypatch):
    # an OAK-D's IMX378 at 1920x1080 reads a 2x binned 3840x2160 window: the factory calibration
    # scaled to 1920x1080 (fx 3000 * 1920 / 4056 = 1420) is 5.6 % off the frames' real fx 1500
    with _cropping(monkeypatch, (3840, 2160)) as cam:
        K = cam.intrinsics().K
        np.testing.assert_allclose(K[:2], [[1500.0, 0, 961.0], [0, 1500.5, 539.0]], atol=1e-3)
        assert cam.intrinsics().dist[0] == pytest.approx(0.1)  # the factory distortion
        assert "sensor window" in cam.intrinsics_source and "4056x3040" in cam.intrinsics_source
        before = cam.intrinsics()
        assert cam.grab().image.shape == (1080, 1920, 3)
        assert cam.intrinsics() is before  # fixed for the session


def test_the_cropped_intrinsics_project_like_the_sensor_window(monkeypatch):
    """A point seen through the factory calibration at full resolution lands, after the window's
    crop and scale, where the reported intrinsics put it."""
    import cv2

    sensor = FakeSensor(mode_size=(3840, 2160))
    full = np.array(sensor.K, dtype=float)
    monkeypatch.setitem(sys.modules, "depthai", make_fake_depthai([FakeDevice(sensors=[sensor])]))
    with _cam() as cam:
        intr = cam.intrinsics()
    pts = np.array([[0.3, -0.2, 1.0], [-0.5, 0.4, 2.0], [0.0, 0.0, 1.0]])
    dist = np.array(sensor.dist, dtype=float)
    on_sensor = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), full, dist)[0].reshape(-1, 2)
    in_frame = (on_sensor - [(4056 - 3840) / 2, (3040 - 2160) / 2]) * 0.5  # crop, then 2x binning
    ours = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), intr.K, intr.dist)[0].reshape(-1, 2)
    np.testing.assert_allclose(ours, in_frame, atol=1e-3)


@pytest.mark.parametrize("width, agrees", [(4055, True), (4053, False)])
def test_frame_intrinsics_agree_within_a_fraction_of_a_pixel(monkeypatch, width, agrees):
    # a mode 1 (3) px narrower than the sensor: the focal length differs by 0.35 (1.05) px
    with _cropping(monkeypatch, (width, 3040)) as cam:
        t = cam._queue.node.transformation()
        scaled = 3000 * 1920 / 4056  # the factory calibration scaled to the output
        off = abs(t.getIntrinsicMatrix()[0][0] - scaled)
        assert bool(off <= INTRINSICS_TOLERANCE_PX) == agrees and 0.3 < off < 1.1
        expected = scaled if agrees else t.getIntrinsicMatrix()[0][0]
        assert cam.intrinsics().K[0, 0] == pytest.approx(expected, abs=1e-3)
        assert ("calibration" in cam.intrinsics_source) and (("sensor window" in cam.intrinsics_source) != agrees)
        cam.grab()


def test_a_sensor_window_that_changes_mid_session_is_a_named_error(monkeypatch):
    with _cropping(monkeypatch, None) as cam:
        cam.grab()
        cam._queue.node.pipeline.device._spec.sensors[0].mode_size = (3840, 2160)  # reconfigured behind our back
        with pytest.raises(FrameIntrinsicsMismatch) as exc:
            cam.grab()
    msg = str(exc.value)
    assert "fx 1500.00, fy 1500.50, cx 961.00, cy 539.00" in msg and "reported at connect" in msg
    assert "--resume" in msg and isinstance(exc.value, DriverError)  # the CLI's exit 2, no traceback


def _two_socket_cameras(**extra):
    wrist = OakCamera("wrist", {"device_id": "14442C10D13EABCE00", "socket": "CAM_A", **extra})
    mono = OakCamera("mono", {"device_id": "14442C10D13EABCE00", "socket": "left", "resolution": [1280, 800]})
    OakCamera.share_hardware([wrist, mono])
    return wrist, mono


def test_the_fake_refuses_a_second_connection_to_an_open_device_as_depthai_does(dai):
    info = dai.Device.getAllAvailableDevices()[0]
    first = dai.Device(info)
    with pytest.raises(RuntimeError, match="X_LINK_DEVICE_ALREADY_IN_USE"):
        dai.Device(info)
    first.close()
    dai.Device(info).close()


def test_two_sockets_of_one_device_share_one_connection_and_one_pipeline(dai):
    wrist, mono = _two_socket_cameras()
    with wrist, mono:
        assert dai.fake_log.opened == ["14442C10D13EABCE00"]
        assert [c for c in dai.fake_log.calls if c[0] in ("build", "start")] == [
            ("build", "CAM_A"), ("build", "CAM_B"), ("start",)]
        assert wrist.grab().image.shape == (1080, 1920, 3) and mono.grab().image.shape == (800, 1280, 3)
        assert mono.intrinsics().K[0, 0] == pytest.approx(800.0)
        wrist.close()  # the other camera still streams
        assert dai.fake_log.closed == [] and mono.grab().image.shape == (800, 1280, 3)
        wrist.connect()  # attaches again to the open device
        assert dai.fake_log.opened == ["14442C10D13EABCE00"] and wrist.grab() is not None
    assert dai.fake_log.closed == ["14442C10D13EABCE00"]


def test_alone_each_socket_would_open_the_device_twice_and_fail(dai):
    wrist = OakCamera("wrist", {"device_id": "14442C10D13EABCE00", "socket": "CAM_A"})
    mono = OakCamera("mono", {"device_id": "14442C10D13EABCE00", "socket": "left", "resolution": [1280, 800]})
    with wrist:
        with pytest.raises(DriverError, match="could not be opened.*X_LINK_DEVICE_ALREADY_IN_USE"):
            mono.connect()


def test_a_shared_device_that_fails_to_start_names_every_camera_and_closes(monkeypatch):
    dai = make_fake_depthai([FakeDevice(start_error="X_LINK_ERROR")])
    monkeypatch.setitem(sys.modules, "depthai", dai)
    wrist, mono = _two_socket_cameras()
    with pytest.raises(DriverError, match="cameras.wrist: 1920x1080.*cameras.mono: 1280x800"):
        mono.connect()
    assert dai.fake_log.closed == ["14442C10D13EABCE00"]


def test_two_cameras_on_one_socket_or_an_ambiguous_device_are_refused():
    a = OakCamera("wrist", {"device_id": "14442C10D13EABCE00", "socket": "CAM_A"})
    b = OakCamera("fixed", {"device_id": "14442C10D13EABCE00", "socket": "rgb"})
    with pytest.raises(DriverError, match="cameras.wrist and cameras.fixed both name socket CAM_A"):
        OakCamera.share_hardware([a, b])
    c = OakCamera("other", {"socket": "CAM_B"})
    with pytest.raises(DriverError, match="cameras.other name no device_id"):
        OakCamera.share_hardware([OakCamera("w", {"device_id": "1844"}), c])


def test_device_ids_as_yaml_reads_them():
    assert OakCamera("w", {"device_id": 184430101234567800}).requested_id == "184430101234567800"  # all digits
    assert OakCamera("w", {"mxid": "14442C10D13EABCE00"}).requested_id == "14442C10D13EABCE00"
    with pytest.raises(DriverError, match=r"cameras.w.device_id: 1.1 is not a device id; write it in quotes"):
        OakCamera("w", {"device_id": 1.10})  # a USB port name YAML read as a number
    with pytest.raises(DriverError, match="device_id .* and cameras.w.mxid .* name two devices"):
        OakCamera("w", {"device_id": "a", "mxid": "b"})


def test_rig_file_intrinsics_are_not_compared_with_the_frames(monkeypatch):
    own = {"size": [1920, 1080], "K": [[1400, 0, 960], [0, 1400, 540], [0, 0, 1]], "dist": [0.0] * 5}
    with _cropping(monkeypatch, (3840, 2160), intrinsics=own) as cam:
        assert cam.grab().image.shape == (1080, 1920, 3)
        np.testing.assert_allclose(cam.intrinsics().K, own["K"])

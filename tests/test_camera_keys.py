"""A top-level section or a ``cameras.<name>`` key that no layer reads is refused where a session
(or the emulator) parses the rig, naming the key, a close match, the driver that takes it and the
keys this driver takes; the rig an earlier recording keeps is still read as it is."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire import cli
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.factory import build_rig_drivers, check_camera_keys, emulator_robot
from hybrid_handeye.drivers.oak import OakCamera
from hybrid_handeye.drivers.opencv_camera import OpenCVCamera
from hybrid_handeye.drivers.sim.camera import SimCamera
from hybrid_handeye.drivers.sim.example import example_rig

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "recordings" / "samples" / "sim_2x10.mcap"
INTR = {"size": [640, 480], "K": [[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}


def _sim_rig(**wrist_extra) -> dict:
    raw = example_rig(320, 240)
    raw["cameras"]["wrist"].update(wrist_extra)
    return raw


def _hardware_rig(driver: str, **extra) -> dict:
    cam = {"mount": "fixed", "driver": driver, "intrinsics": INTR, **extra}
    return {"board": example_rig()["board"], "robot": {"driver": "ur", "host": "192.0.2.1"}, "cameras": {"cam": cam}}


def _refusal(raw) -> str:
    with pytest.raises(DriverError) as info:
        check_camera_keys(raw)
    return str(info.value)


def test_each_driver_lists_the_keys_the_layers_read():
    common = {"mount", "driver", "intrinsics"}
    assert set(SimCamera.KEYS) == common | {"true_pose", "device_id", "sim"}
    assert set(OakCamera.KEYS) == common | {"device_id", "mxid", "socket", "resolution", "fps", "lens_position",
                                            "exposure_us", "iso", "auto_exposure_lock", "white_balance_k",
                                            "timeout_s", "queue_size"}
    assert set(OpenCVCamera.KEYS) == common | {"device", "backend", "resolution", "fourcc", "fps", "autofocus",
                                               "focus", "auto_exposure", "exposure", "timeout_s"}


def test_a_sim_cameras_typo_is_refused_with_the_suggestion_before_anything_is_built():
    raw = _sim_rig(true_pos=np.eye(4).tolist())
    msg = _refusal(raw)
    assert "unknown key cameras.wrist.true_pos " in msg and "did you mean true_pose?" in msg
    assert "driver: sim takes mount, driver, intrinsics, true_pose, device_id, sim." in msg
    with pytest.raises(DriverError, match=r"cameras\.wrist\.true_pos "):
        build_rig_drivers(raw)


def test_an_oak_cameras_typo_is_refused_with_the_suggestion():
    msg = _refusal(_hardware_rig("oak", exposur_us=5000))
    assert "unknown key cameras.cam.exposur_us (did you mean exposure_us?)" in msg
    assert "driver: oak takes" in msg and "lens_position" in msg and "white_balance_k" in msg


def test_an_opencv_cameras_typo_is_refused_with_the_suggestion():
    msg = _refusal(_hardware_rig("opencv", device=0, fourc="MJPG"))
    assert "unknown key cameras.cam.fourc (did you mean fourcc?)" in msg
    assert "driver: opencv takes" in msg and "backend" in msg and "auto_exposure" in msg


def test_a_key_of_another_driver_names_that_driver():
    msg = _refusal(_sim_rig(exposure_us=5000))  # an OAK setting on a simulated camera: it would not happen
    assert "cameras.wrist.exposure_us is a key of the oak driver" in msg
    assert "camera 'wrist' has driver: sim" in msg and "set cameras.wrist.driver to oak" in msg
    raw = _sim_rig(fps=10)
    del raw["cameras"]["wrist"]["driver"]
    msg = _refusal(raw)
    assert "is a key of the oak and opencv drivers" in msg and "driver: sim (the default)" in msg
    assert "is a key of the sim driver" in _refusal(_hardware_rig("oak", true_pose=np.eye(4).tolist()))
    assert "is a key of the oak driver" in _refusal(_hardware_rig("opencv", device=0, iso=400))
    msg = _refusal(_sim_rig(device="sim-1"))  # opencv's key, or a slip for device_id
    assert "is a key of the opencv driver" in msg and "Remove cameras.wrist.device (did you mean device_id?)" in msg


def test_a_typo_of_another_drivers_key_says_whose_it_is():
    msg = _refusal(_sim_rig(exposur_us=5000))
    assert "unknown key cameras.wrist.exposur_us (did you mean exposure_us? that is a key of the oak driver" in msg
    msg = _refusal(_sim_rig(zzz=1))
    assert "unknown key cameras.wrist.zzz;" in msg and "did you mean" not in msg


def test_every_shipped_rig_passes():
    from hybrid_handeye.acquire.demo import demo_rig

    from tests.support.samples import sample_rig

    for path in sorted((ROOT / "examples").glob("*.yaml")):
        check_camera_keys(yaml.safe_load(path.read_text()))
    for raw in (example_rig(), demo_rig(), sample_rig(), yaml.safe_load(
            (ROOT / "recordings/samples/ur5_wrist_chessboard/rig.yaml").read_text())):
        check_camera_keys(raw)


def _line_of(path, key: str) -> int:
    """The 1-based line of the rig file ``path`` that opens with ``key`` (after the indentation)."""
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if line.strip().startswith(key))


def test_acquire_refuses_the_typo_with_exit_2_and_no_traceback(tmp_path, capsys, monkeypatch):
    from hybrid_handeye.drivers import factory

    # refused where the session parses the rig: no driver is built, nothing connects
    monkeypatch.setattr(factory, "build_rig_drivers", lambda raw: pytest.fail("the drivers were built"))
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(_sim_rig(exposur_us=5000)))
    out = tmp_path / "X.mcap"
    assert cli.main(["acquire", "--rig", str(rig), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    line = _line_of(rig, "exposur_us:")  # the message names the file and the key's line
    assert f"rig file {rig}: line {line}: unknown key cameras.wrist.exposur_us" in err
    assert "did you mean exposure_us?" in err
    assert "Traceback" not in err and not out.exists()
    assert cli.main(["acquire", "--rig", str(rig), "--dry-run"]) == 2


def test_an_unknown_section_is_refused_before_anything_is_built(tmp_path, capsys, monkeypatch):
    from hybrid_handeye.acquire.settings import RIG_SECTIONS, acquire_settings
    from hybrid_handeye.drivers import factory
    from hybrid_handeye.recordings.rig import parse_rig

    for path in sorted((ROOT / "examples").glob("*.yaml")):  # every shipped rig has known sections only
        acquire_settings(parse_rig(path.read_text(), path))
    monkeypatch.setattr(factory, "build_rig_drivers", lambda raw: pytest.fail("the drivers were built"))
    raw = _sim_rig()
    raw["plann"] = raw.pop("plan", {"groups": 2})  # the plan's settings would silently not happen
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(raw))
    out = tmp_path / "X.mcap"
    assert cli.main(["acquire", "--rig", str(rig), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"rig file {rig}: line {_line_of(rig, 'plann:')}: unknown section 'plann' (did you mean plan?)" in err
    assert all(k in err for k in RIG_SECTIONS) and "Traceback" not in err and not out.exists()
    raw["operator"] = raw.pop("plann")
    rig.write_text(yaml.safe_dump(raw))
    assert cli.main(["acquire", "--rig", str(rig), "--dry-run"]) == 2
    assert "unknown section 'operator';" in capsys.readouterr().err


def test_the_emulator_refuses_a_typo_in_any_camera_before_it_listens(tmp_path, capsys):
    raw = yaml.safe_load((ROOT / "examples" / "emulated_ur_rig.yaml").read_text())
    raw["cameras"]["fixed"]["intrinsic"] = raw["cameras"]["fixed"].pop("intrinsics")
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(raw))
    assert cli.main(["sim-robot", "--rig", str(rig)]) == 2
    err = capsys.readouterr().err
    assert "cameras.fixed.intrinsic (did you mean intrinsics?)" in err and "Traceback" not in err
    raw["cameras"]["fixed"]["intrinsics"] = raw["cameras"]["fixed"].pop("intrinsic")
    raw["cameras"]["extra"] = {"mount": "fixed", "driver": "oak", "socket": "CAM_A", "lense_position": 120}
    with pytest.raises(DriverError, match=r"cameras\.extra\.lense_position \(did you mean lens_position\?\)"):
        emulator_robot(raw)  # an OAK camera the emulator would drop is checked too


def _old_recording(path: Path, cameras: dict) -> None:
    """A copy of the sample recording whose stored rig has ``cameras`` keys merged in: what an
    earlier version, which did not check them, recorded."""
    from hybrid_handeye.recordings.reader import open_recording
    from hybrid_handeye.recordings.writer import RecordingWriter, _copy_items

    rec = open_recording(SAMPLE)
    rig = yaml.safe_load(rec.meta.rig_yaml)
    for name, extra in cameras.items():
        rig["cameras"][name].update(extra)
    w = RecordingWriter(path, dataclasses.replace(rec.meta, rig_yaml=yaml.safe_dump(rig, sort_keys=False)))
    _copy_items(rec, w, skip_static=set())
    w.close()


def test_an_old_recording_with_an_unknown_camera_key_still_reads_and_calibrates(tmp_path, capsys):
    from hybrid_handeye.recordings.reader import open_recording

    old = tmp_path / "old.mcap"
    _old_recording(old, {"wrist": {"exposur_us": 5000}, "fixed": {"fourcc": "MJPG"}})
    meta = open_recording(old).meta
    assert "exposur_us: 5000" in meta.rig_yaml
    assert cli.main(["inspect", str(old)]) == 0
    out = tmp_path / "cal"
    assert cli.main(["calibrate", str(old), "--out", str(out), "--method", "closed-form", "--no-report"]) == 0
    result = yaml.safe_load((out / "calibration.yaml").read_text())
    truth = meta.extra["sim_truth"]
    for name, cam in result["cameras"].items():
        r, t = tf.pose_error(np.asarray(cam["matrix"]), np.asarray(truth[name]["matrix"]))
        assert np.degrees(r) < 0.1 and t * 1e3 < 1.5, (name, np.degrees(r), t * 1e3)
    # the same rig, given to a new session, is refused: only the acquisition edge checks
    rig = tmp_path / "rig.yaml"
    rig.write_text(meta.rig_yaml)
    capsys.readouterr()
    assert cli.main(["acquire", "--rig", str(rig), "--out", str(tmp_path / "new.mcap")]) == 2
    assert "unknown key cameras.wrist.exposur_us" in capsys.readouterr().err

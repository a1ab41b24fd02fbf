"""The MCAP recording format: round trip of every field, Foxglove schemas, errors, CLI, resume."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.recordings import foxglove, schemas
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.recordings.model import CameraView, Detection, Event, Sample
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.writer import RecordingWriter, copy_recording

from tests.support.synthetic_recordings import synthetic_meta, synthetic_sample, synthetic_session, write_items


def assert_view_equal(a: CameraView, b: CameraView, image=True):
    assert a.camera == b.camera
    assert a.host_time_ns == b.host_time_ns
    assert a.image_format == b.image_format
    if image:
        assert a.image == b.image
    assert (a.detection is None) == (b.detection is None)
    if a.detection is not None:
        np.testing.assert_array_equal(a.detection.corner_ids, b.detection.corner_ids)
        np.testing.assert_array_equal(a.detection.corners_px, b.detection.corners_px)
        np.testing.assert_array_equal(a.detection.marker_ids, b.detection.marker_ids)
    assert (a.T_cam_board is None) == (b.T_cam_board is None)
    if a.T_cam_board is not None:
        np.testing.assert_allclose(a.T_cam_board, b.T_cam_board, rtol=0, atol=1e-12)
    assert a.reprojection_rms_px == b.reprojection_rms_px
    assert a.accepted == b.accepted
    assert a.reject_reason == b.reject_reason


def assert_sample_equal(a: Sample, b: Sample, image=True):
    assert (a.group, a.index, a.host_time_ns) == (b.group, b.index, b.host_time_ns)
    assert a.controller_time_s == b.controller_time_s
    np.testing.assert_allclose(a.T_base_tcp, b.T_base_tcp, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.joints, b.joints)
    assert list(a.views) == list(b.views)
    for c in a.views:
        assert_view_equal(a.views[c], b.views[c], image=image)


def _write(path, groups=2, per_group=3, image_format="png", **kw):
    meta, items = synthetic_session(groups, per_group, image_format=image_format, **kw)
    with RecordingWriter(path, meta) as w:
        write_items(w, items)
    return meta, items


@pytest.mark.parametrize("image_format", ["png", "jpeg"])
def test_round_trip_every_field(tmp_path, image_format):
    path = tmp_path / "rec.mcap"
    meta, items = _write(path, image_format=image_format)
    rec = open_recording(path)
    assert rec.format_version == schemas.FORMAT_VERSION
    assert rec.complete and rec.warnings == []
    for f in ("software_version", "rig_yaml", "board", "cameras", "robot", "start_time_ns", "extra"):
        assert getattr(rec.meta, f) == json.loads(json.dumps(getattr(meta, f))), f
    assert rec.cameras == ["wrist", "fixed"]
    written = [i for i in items if isinstance(i, Sample)]
    got = rec.samples()
    assert len(got) == len(written) == 6
    for a, b in zip(got, written):
        assert_sample_equal(a, b)
    assert got[-1].views.keys() == {"wrist"}  # the synthetic session leaves one view out
    events = [i for i in items if isinstance(i, Event)]
    assert [(e.kind, e.host_time_ns, e.group, e.message, e.data) for e in rec.events] == \
        [(e.kind, e.host_time_ns, e.group, e.message, e.data) for e in events]
    assert rec.groups() == {0: [0, 1, 2], 1: [3, 4, 5]}
    # streaming without images keeps everything else
    for a, b in zip(rec.iter_samples(load_images=False), written):
        assert_sample_equal(a, b, image=False)
        assert all(v.image is None for v in a.views.values())
    decoded = got[0].views["wrist"].decode_image()
    assert decoded.shape == (48, 64) and decoded.dtype == np.uint8


def test_arrays_are_encoded_with_the_chosen_format(tmp_path):
    meta = synthetic_meta(("cam",))
    rng = np.random.default_rng(3)
    s_png = synthetic_sample(0, 0, meta, rng, encoded=False)
    s_jpg = synthetic_sample(1, 0, meta, rng, encoded=False)
    img_png, img_jpg = s_png.views["cam"].image.copy(), s_jpg.views["cam"].image.copy()
    with RecordingWriter(tmp_path / "a.mcap", meta) as w:
        w.write_sample(s_png)
    with RecordingWriter(tmp_path / "b.mcap", meta, image_format="jpeg", jpeg_quality=90) as w:
        w.write_sample(s_jpg)
    (a,) = open_recording(tmp_path / "a.mcap").samples()
    (b,) = open_recording(tmp_path / "b.mcap").samples()
    assert a.views["cam"].image_format == "png" and a.views["cam"].image.startswith(b"\x89PNG")
    np.testing.assert_array_equal(a.views["cam"].decode_image(), img_png)  # lossless
    assert b.views["cam"].image_format == "jpeg" and b.views["cam"].image.startswith(b"\xff\xd8")
    diff = np.abs(b.views["cam"].decode_image().astype(int) - img_jpg.astype(int))
    assert 0 < diff.mean() < 60  # lossy but the same picture of noise


def test_foxglove_and_own_messages_validate_against_their_schemas(tmp_path):
    import jsonschema
    from mcap.reader import make_reader

    path = tmp_path / "rec.mcap"
    meta, items = _write(path, groups=1, per_group=2)
    with RecordingWriter.resume(path) as w:
        w.write_static_transforms({"wrist": ("tcp", np.eye(4)), "fixed": ("base", np.eye(4))})
    seen = set()
    with open(path, "rb") as f:
        reader = make_reader(f)  # a finished file: the seeking reader and its summary work
        header = reader.get_header()
        assert header.profile == "handeye" and "recording format 1" in header.library
        summary = reader.get_summary()
        assert summary.statistics.message_count > 0
        validators = {}
        tf_msgs = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            if schema.id not in validators:
                s = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(s)
                assert s == schemas.SCHEMAS[schema.name]
                validators[schema.id] = jsonschema.Draft202012Validator(s)
            msg = json.loads(message.data)
            errors = list(validators[schema.id].iter_errors(msg))
            assert not errors, (channel.topic, errors[0].message)
            seen.add((schema.name, channel.topic))
            if schema.name == "foxglove.CompressedImage":
                assert foxglove.image_bytes(msg).startswith(b"\x89PNG")
                assert msg["frame_id"] == channel.topic.split("/")[1]
            if schema.name == "foxglove.CameraCalibration":
                assert msg["distortion_model"] == "plumb_bob" and len(msg["D"]) == 5
                assert msg["K"] == [v for row in meta.cameras["wrist"]["intrinsics"]["K"] for v in row]
            assert message.log_time == message.publish_time
            if channel.topic == "/tf":
                tf_msgs.append(msg)
        md = list(reader.iter_metadata())
    kinds = {"foxglove.CompressedImage": "image", "foxglove.CameraCalibration": "calibration",
             "foxglove.ImageAnnotations": "corners", "handeye.CameraView": "view"}
    for name, kind in kinds.items():
        for cam in ("wrist", "fixed"):
            assert (name, f"/{cam}/{kind}") in seen
    assert ("foxglove.FrameTransform", "/tf") in seen and ("foxglove.FrameTransform", "/tf_static") in seen
    assert ("handeye.Sample", "/handeye/sample") in seen and ("handeye.Event", "/handeye/event") in seen
    written = [i for i in items if isinstance(i, Sample)]
    tcp = [m for m in tf_msgs if m["child_frame_id"] == "tcp"]
    assert len(tcp) == len(written) and all(m["parent_frame_id"] == "base" for m in tcp)
    for m, s in zip(tcp, written):
        np.testing.assert_allclose(foxglove.transform_matrix(m), s.T_base_tcp, atol=1e-12)
    boards = [m for m in tf_msgs if m["child_frame_id"] == "wrist_board"]
    assert len(boards) == len(written) and boards[0]["parent_frame_id"] == "wrist"
    np.testing.assert_allclose(foxglove.transform_matrix(boards[1]), written[1].views["wrist"].T_cam_board, atol=1e-12)
    (session,) = [m for m in md if m.name == "handeye.session"]
    jsonschema.validate(json.loads(session.metadata["session"]), schemas.SESSION_SCHEMA)


def test_foxglove_messages_hold_the_right_values():
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [0.1, -0.2, 0.3]
    m = foxglove.frame_transform("base", "tcp", T, 1_500_000_000_123)
    assert m["timestamp"] == {"sec": 1500, "nsec": 123}
    assert m["rotation"]["z"] == pytest.approx(np.sqrt(0.5)) and m["rotation"]["w"] == pytest.approx(np.sqrt(0.5))
    np.testing.assert_allclose(foxglove.transform_matrix(m), T, atol=1e-12)
    model, D = foxglove.distortion_model(list(range(1, 15)))
    assert model == "rational_polynomial" and D == [1, 2, 3, 4, 5, 6, 7, 8]
    assert foxglove.distortion_model([1, 2, 3, 4]) == ("plumb_bob", [1, 2, 3, 4, 0])
    ann = foxglove.corner_annotations(0, [[0.0, 0.0], [10.0, 5.0]], False, "x")
    assert ann["points"][0]["points"][1] == {"x": 10.5, "y": 5.5}
    assert ann["points"][0]["outline_color"] == foxglove.RED


def test_pose_encoding_round_trip_and_quaternion_agrees():
    rng = np.random.default_rng(1)
    from scipy.spatial.transform import Rotation

    for angle in (0.0, 1e-9, 1.0, np.pi - 1e-6):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(angle * axis).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        d = schemas.pose_to_dict(T)
        np.testing.assert_allclose(schemas.pose_from_dict(d), T, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(d["rotation_vector"]), angle, atol=1e-9)
        np.testing.assert_allclose(Rotation.from_quat(d["quaternion_xyzw"]).as_matrix(), T[:3, :3], atol=1e-12)


def test_static_transforms_added_when_copying(tmp_path):
    src, dst = tmp_path / "rec.mcap", tmp_path / "calibrated.mcap"
    _write(src, groups=1, per_group=2)
    X = np.eye(4)
    X[:3, 3] = [0.01, 0.02, 0.03]
    report = copy_recording(src, dst, static_transforms={"wrist": ("tcp", X), "fixed": ("base", np.eye(4))})
    assert report.samples == 2 and report.source_complete
    rec = open_recording(dst)
    st = rec.static_transforms
    assert set(st) == {"wrist", "fixed"} and st["wrist"].parent == "tcp" and st["fixed"].parent == "base"
    np.testing.assert_allclose(st["wrist"].T_parent_child, X, atol=1e-15)
    assert st["wrist"].host_time_ns == rec.meta.start_time_ns
    for a, b in zip(rec.samples(), open_recording(src).samples()):
        assert_sample_equal(a, b)
    # a second calibration replaces the first, it does not pile up
    X2 = X.copy()
    X2[0, 3] = 0.05
    copy_recording(dst, tmp_path / "again.mcap", static_transforms={"wrist": ("tcp", X2)})
    again = open_recording(tmp_path / "again.mcap").static_transforms
    np.testing.assert_allclose(again["wrist"].T_parent_child, X2, atol=1e-15)
    assert "fixed" in again


def test_never_overwrites_unless_asked(tmp_path):
    path = tmp_path / "rec.mcap"
    meta, _ = _write(path, groups=1, per_group=1)
    before = path.read_bytes()
    with pytest.raises(RecordingError, match="already exists"):
        RecordingWriter(path, meta)
    assert path.read_bytes() == before
    with RecordingWriter(path, meta, overwrite=True):
        pass
    assert open_recording(path).samples() == []


def test_writer_rejects_bad_samples_without_writing_half(tmp_path):
    meta = synthetic_meta(("wrist",))
    rng = np.random.default_rng(0)
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path, meta) as w:
        w.write_sample(synthetic_sample(0, 0, meta, rng))
        with pytest.raises(ValueError, match="increase"):
            w.write_sample(synthetic_sample(0, 0, meta, rng))
        bad = synthetic_sample(1, 0, meta, rng)
        bad.views["wrist"].detection = Detection(np.arange(3), np.zeros((2, 2)))
        with pytest.raises(ValueError, match="corner ids"):
            w.write_sample(bad)
        other = synthetic_sample(2, 0, meta, rng)
        other.views = {"elbow": CameraView("elbow", 0)}
        with pytest.raises(ValueError, match="not one of the session's cameras"):
            w.write_sample(other)
        w.write_sample(synthetic_sample(3, 0, meta, rng))
    rec = open_recording(path)
    assert [s.index for s in rec.samples()] == [0, 3] and rec.warnings == []


def test_exception_inside_the_context_finishes_the_file_with_a_fault_event(tmp_path):
    meta = synthetic_meta(("wrist",))
    path = tmp_path / "rec.mcap"
    with pytest.raises(RuntimeError):
        with RecordingWriter(path, meta) as w:
            w.write_sample(synthetic_sample(0, 0, meta, np.random.default_rng(0)))
            raise RuntimeError("robot went away")
    rec = open_recording(path)
    assert rec.complete and len(rec.samples()) == 1
    assert rec.events[-1].kind == "fault" and "robot went away" in rec.events[-1].message


def _snapshot_mid_session(tmp_path, n_before=3):
    """An unfinished file, byte for byte what a kill -9 after n_before samples leaves."""
    meta, items = synthetic_session(2, 3, seed=5)
    live, snap = tmp_path / "live.mcap", tmp_path / "crashed.mcap"
    w = RecordingWriter(live, meta)
    written = 0
    for item in items:
        if isinstance(item, Sample):
            if written == n_before:
                break
            written += 1
        write_items(w, [item])
    shutil.copyfile(live, snap)
    w.close()
    return meta, items, snap


def test_resume_continues_an_unfinished_recording(tmp_path):
    meta, items, snap = _snapshot_mid_session(tmp_path)
    written = [i for i in items if isinstance(i, Sample)]
    assert not open_recording(snap).complete
    with RecordingWriter.resume(snap) as w:
        assert w.next_sample_index == 3 and w.last_group == 1 and w.samples_written == 3
        for s in written[3:]:
            w.write_sample(s)
        w.end_group()
    assert not list(tmp_path.glob("*.resume-tmp"))
    rec = open_recording(snap)
    assert rec.complete and rec.warnings == []
    got = rec.samples()
    assert len(got) == 6
    for a, b in zip(got, written):
        assert_sample_equal(a, b)
    kinds = [e.kind for e in rec.events]
    assert "resume" in kinds and kinds.index("resume") > kinds.index("retry")
    assert rec.groups() == {0: [0, 1, 2], 1: [3, 4, 5]}


def test_newer_format_version_is_refused(tmp_path, monkeypatch):
    path = tmp_path / "future.mcap"
    monkeypatch.setattr(schemas, "FORMAT_VERSION", schemas.FORMAT_VERSION + 1)
    _write(path, groups=1, per_group=1)
    monkeypatch.undo()
    with pytest.raises(RecordingError, match=r"format version 2.*Upgrade hybrid-handeye"):
        open_recording(path)


def _foreign_mcap(path, library="some-other-tool 3.0"):
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library=library)
        sid = w.register_schema("x.Y", "jsonschema", b"{}")
        ch = w.register_channel("/x", "json", sid)
        w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        w.finish()


def test_foreign_and_broken_files_are_user_errors(tmp_path):
    _foreign_mcap(tmp_path / "foreign.mcap")
    with pytest.raises(RecordingError, match="not a hybrid-handeye recording.*some-other-tool 3.0"):
        open_recording(tmp_path / "foreign.mcap")
    (tmp_path / "text.mcap").write_text("hello, this is not MCAP\n")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(tmp_path / "text.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="empty or cut off"):
        open_recording(tmp_path / "empty.mcap")
    with pytest.raises(RecordingError, match="does not exist"):
        open_recording(tmp_path / "nope.mcap")
    with pytest.raises(RecordingError, match="is a directory"):
        open_recording(tmp_path)


@pytest.mark.parametrize("name", ["foreign.mcap", "text.mcap", "nope.mcap", "future.mcap"])
def test_cli_exits_2_with_a_message(tmp_path, capsys, monkeypatch, name):
    _foreign_mcap(tmp_path / "foreign.mcap")
    (tmp_path / "text.mcap").write_bytes(b"\x00" * 100)
    monkeypatch.setattr(schemas, "FORMAT_VERSION", 7)
    _write(tmp_path / "future.mcap", groups=1, per_group=1)
    monkeypatch.undo()
    for cmd in (["inspect"], ["recover"]):
        argv = cmd + [str(tmp_path / name)] + ([str(tmp_path / "out.mcap")] if cmd == ["recover"] else [])
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"handeye {cmd[0]}: error: recording {tmp_path / name}")
        assert "Traceback" not in err
    assert not (tmp_path / "out.mcap").exists()


def test_cli_inspect_and_recover(tmp_path, capsys):
    meta, items, snap = _snapshot_mid_session(tmp_path, n_before=4)
    assert main(["inspect", str(snap)]) == 0
    out = capsys.readouterr().out
    assert "NOT finished" in out and "handeye recover" in out
    assert "samples      4 in 2 groups" in out
    assert "version 1" in out and "UR5, controller 5.11.1" in out
    assert "retry" in out and "warnings (1)" in out
    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(snap), str(fixed)]) == 0
    out = capsys.readouterr().out
    assert "was unfinished; saved 4 samples in 2 groups" in out
    rec = open_recording(fixed)
    assert rec.complete and rec.warnings == []
    for a, b in zip(rec.samples(), [i for i in items if isinstance(i, Sample)][:4], strict=False):
        assert_sample_equal(a, b)
    assert main(["recover", str(snap), str(fixed)]) == 2  # never overwrites
    assert "already exists" in capsys.readouterr().err
    assert main(["recover", str(snap), str(fixed), "--force"]) == 0
    capsys.readouterr()
    assert main(["inspect", str(fixed)]) == 0
    out = capsys.readouterr().out
    assert "status       finished" in out
    lines = out.splitlines()
    det = lines.index("detections per camera")
    wrist = lines[det + 2].split()
    assert wrist[:5] == ["wrist", "4", "4", "0", "0"] and wrist[5] == "24.0"
    rms = np.mean([i.views["wrist"].reprojection_rms_px for i in items if isinstance(i, Sample)][:4])
    assert float(wrist[6]) == pytest.approx(rms, abs=1e-3)


def test_inspect_lists_rejected_and_missing_views(tmp_path, capsys):
    meta = synthetic_meta(("wrist", "fixed"))
    rng = np.random.default_rng(2)
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path, meta) as w:
        w.write_sample(synthetic_sample(0, 0, meta, rng, unseen=("fixed",)))
        w.write_sample(synthetic_sample(1, 0, meta, rng, missing=("wrist",)))
        w.write_event(Event("skip", meta.start_time_ns + 9, group=0, message="unreachable pose"))
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "sample 0 (group 1) fixed: rejected (not_seen), 0 corners" in out
    assert "sample 1 (group 1) wrist: missing (no view recorded)" in out
    assert "unreachable pose" in out
    assert "  1      2        1/0/1                      1/1/0" in out


def test_events_is_a_list_and_callable_and_recording_is_a_context_manager(tmp_path):
    path = tmp_path / "rec.mcap"
    _write(path, groups=1, per_group=1)
    with open_recording(path) as rec:
        assert rec.events() == list(rec.events) and [e.kind for e in rec.events] == ["group_start", "retry",
                                                                                     "group_end"]


def test_the_schemas_reject_malformed_messages():
    import jsonschema

    good = foxglove.compressed_image("wrist", 5, b"\x89PNG....", "png")
    jsonschema.validate(good, schemas.COMPRESSED_IMAGE_SCHEMA)
    for broken in ({k: v for k, v in good.items() if k != "format"},
                   dict(good, timestamp={"sec": 0, "nsec": 1_000_000_000}),
                   dict(good, data=7)):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(broken, schemas.COMPRESSED_IMAGE_SCHEMA)
    cal = foxglove.camera_calibration("wrist", 0, {"size": [64, 48], "K": np.eye(3).tolist(), "dist": [0] * 5})
    jsonschema.validate(cal, schemas.CAMERA_CALIBRATION_SCHEMA)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(dict(cal, K=[1.0] * 8), schemas.CAMERA_CALIBRATION_SCHEMA)
    pose = schemas.pose_to_dict(np.eye(4))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(dict(pose, rotation_vector=[0, 0]), schemas.POSE)


def test_load_image_of_a_view_read_without_images(tmp_path):
    path = tmp_path / "rec.mcap"
    _, items = _write(path)
    written = [i for i in items if isinstance(i, Sample)]
    rec = open_recording(path)
    light = rec.samples(load_images=False)
    for s, w in zip(light, written):
        for cam, v in s.views.items():
            assert v.image is None
            assert rec.load_image(v) == w.views[cam].image
    ghost = CameraView("wrist", host_time_ns=light[0].views["wrist"].host_time_ns + 1)
    assert rec.load_image(ghost) is None
    _, items2, snap = _snapshot_mid_session(tmp_path, n_before=2)
    unfinished = open_recording(snap)
    assert not unfinished.complete
    v = unfinished.samples(load_images=False)[1].views["fixed"]
    assert unfinished.load_image(v) == [i for i in items2 if isinstance(i, Sample)][1].views["fixed"].image


def test_cli_recover_adds_calibrated_transforms(tmp_path, capsys):
    import yaml

    src = tmp_path / "rec.mcap"
    _write(src, groups=1, per_group=2)
    X = np.eye(4)
    X[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    X[:3, 3] = [0.002, -0.075, 0.035]
    Y = np.eye(4)
    Y[:3, 3] = [-0.45, 0.42, 0.62]
    cal = tmp_path / "calibration.yaml"
    cal.write_text(yaml.safe_dump({"cameras": {
        "wrist": {"mount": "wrist", "parent": "tcp", "matrix": X.tolist()},
        "fixed": {"mount": "fixed", "parent": "base", "matrix": Y.tolist()}},
        "method": "paper", "samples_used": 2}))
    out = tmp_path / "with_tf.mcap"
    assert main(["recover", str(src), str(out), "--calibration", str(cal)]) == 0
    out_text = capsys.readouterr().out
    assert "tcp -> wrist" in out_text and "base -> fixed" in out_text
    st = open_recording(out).static_transforms
    np.testing.assert_allclose(st["wrist"].T_parent_child, X, atol=1e-12)
    np.testing.assert_allclose(st["fixed"].T_parent_child, Y, atol=1e-12)
    assert (st["wrist"].parent, st["fixed"].parent) == ("tcp", "base")
    cal.write_text("cameras: {wrist: {parent: tcp, matrix: [[1, 0], [0, 1]]}}\n")
    assert main(["recover", str(src), str(tmp_path / "x.mcap"), "--calibration", str(cal)]) == 2
    assert "camera 'wrist' matrix must be a finite 4x4" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_non_finite_values_in_free_form_data_become_null(tmp_path):
    meta = synthetic_meta(("wrist",))
    meta.extra = {"score": float("nan"), "ok": 1.5}
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path, meta) as w:
        w.write_event(Event("note", 5, data={"sigma_mm": np.inf, "values": np.array([1.0, np.nan])}))
    rec = open_recording(path)
    assert rec.meta.extra == {"score": None, "ok": 1.5}
    assert rec.events[0].data == {"sigma_mm": None, "values": [1.0, None]}


def test_spoofed_library_name_is_not_called_a_hybrid_handeye_file(tmp_path):
    # a foreign file whose header claims our library: the message must not say "written by hybrid-handeye"
    _foreign_mcap(tmp_path / "spoof.mcap", library="hybrid-handeye 0.1.0; recording format 1")
    with pytest.raises(RecordingError) as info:
        open_recording(tmp_path / "spoof.mcap")
    msg = str(info.value)
    assert "written by hybrid-handeye" not in msg
    assert "profile is ''" in msg and "names the writing library 'hybrid-handeye 0.1.0" in msg


@pytest.mark.parametrize("exc,expected", [(KeyboardInterrupt, "session interrupted (Ctrl-C"),
                                          (RuntimeError("arm lost"), "session ended by RuntimeError: arm lost"),
                                          (RuntimeError(), "session ended by RuntimeError (no message)")])
def test_fault_event_of_an_ended_session_says_what_happened(tmp_path, exc, expected):
    from hybrid_handeye.recordings.writer import RecordingWriter

    from tests.support.synthetic_recordings import synthetic_meta

    path = tmp_path / "k.mcap"
    with pytest.raises(type(exc) if isinstance(exc, BaseException) else exc), RecordingWriter(path, synthetic_meta()):
        raise exc
    faults = [e for e in open_recording(path).events if e.kind == "fault"]
    assert len(faults) == 1 and faults[0].message.startswith(expected), faults
    assert not faults[0].message.rstrip().endswith(":")


def test_inspect_summarises_many_damaged_chunks(tmp_path, monkeypatch, capsys):
    """A finished file corrupted in many places: one summary line with the count and the first
    byte ranges, not one 400-character line per damaged chunk."""
    import hybrid_handeye.recordings.writer as writer_mod
    from mcap.reader import SeekingReader

    monkeypatch.setattr(writer_mod, "CHUNK_SIZE", 1024)
    meta = synthetic_meta(("wrist", "fixed"), size=(32, 24))
    rng = np.random.default_rng(3)
    path = tmp_path / "many.mcap"
    with RecordingWriter(path, meta) as w:
        for i in range(24):
            w.write_sample(synthetic_sample(i, i // 6, meta, rng))
    with open(path, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    hit = chunks[1:-1:2][:12]
    for ci in hit:  # one flipped byte inside each chosen chunk's compressed records
        data[ci.chunk_start_offset + ci.chunk_length - 8] ^= 0xFF
    path.write_bytes(bytes(data))
    rec = open_recording(path)
    assert rec.damaged and len([w for w in rec.warnings if "damaged in bytes" in w]) >= 6
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    block = out[out.index("warnings ("):].splitlines()
    n = len([w for w in rec.warnings if "damaged in bytes" in w])
    assert block[0].startswith(f"warnings ({len(rec.warnings)}, summarised")
    assert len(block) <= 4, block
    assert f"{n} damaged regions in the {len(data)}-byte file were skipped (bytes " in block[1]
    assert n > 5 and f"and {n - 5} more;" in block[1]
    assert "handeye recover" in block[1]
    assert main(["inspect", str(path), "--all"]) == 0
    assert capsys.readouterr().out.count("damaged in bytes") == n


def test_the_recordings_png_encoding_is_lossless_and_a_zlib_level_still_can_be_asked_for():
    import cv2
    from hybrid_handeye.recordings.writer import encode_image, png_params

    rng = np.random.default_rng(3)
    grey = np.clip(rng.normal(120, 25, (72, 128)), 0, 255).astype(np.uint8)  # sensor-like noise
    for img in (grey, np.dstack([grey, grey[::-1], 255 - grey]), (grey.astype(np.uint16) * 257)):
        data = encode_image(img)
        back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert back.dtype == img.dtype and np.array_equal(back, img)
    assert png_params(9) == [cv2.IMWRITE_PNG_COMPRESSION, 9]
    assert cv2.IMWRITE_PNG_STRATEGY_RLE in png_params(None)


def test_each_message_kind_decodes_what_its_encode_wrote():
    """recordings/messages.py pairs each encode with its decode: through the JSON on disk, a view
    (its detection, board pose, verdict), a sample, an event, an image and a static transform come
    back as they went in."""
    from hybrid_handeye.recordings import messages
    from hybrid_handeye.recordings.model import StaticTransform

    def on_disk(d: dict) -> dict:
        return json.loads(schemas.dumps(d))

    meta = synthetic_meta(("wrist", "fixed"), size=(32, 24))
    sample = synthetic_sample(3, 1, meta, np.random.default_rng(5), unseen=("fixed",))
    views = {}
    for cam, view in sample.views.items():
        enc = messages.encode_view(view, sample, view.image, view.image_format, "png")
        assert enc.view["has_image"] == (view.image is not None) and len(enc.corners["points"]) <= 1
        image = messages.decode_image(on_disk(messages.encode_image(cam, enc.time_ns, view.image, "png")))
        assert image == view.image
        index, back = messages.decode_view(on_disk(enc.view), image)
        assert index == sample.index
        assert_view_equal(back, view)
        views[cam] = back
    assert_sample_equal(messages.decode_sample(on_disk(messages.encode_sample(sample, list(views))), views), sample)
    with pytest.raises(ValueError, match="lists views of fixed"):
        messages.decode_sample(on_disk(messages.encode_sample(sample, list(views))), {"wrist": views["wrist"]})
    ev = Event("retry", 123_456_789_012, group=2, message="camera fixed: no frame", data={"attempt": 2})
    assert messages.decode_event(on_disk(messages.encode_event(ev))) == ev
    T = sample.T_base_tcp
    st = messages.decode_static_transform(on_disk(messages.encode_transform("tcp", "wrist", T, 42)))
    assert (st.parent, st.child, st.host_time_ns) == ("tcp", "wrist", 42) and isinstance(st, StaticTransform)
    np.testing.assert_allclose(st.T_parent_child, T, rtol=0, atol=1e-12)

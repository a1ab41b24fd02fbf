"""Loading observations from a capture folder and an MCAP recording (rendered images), and
every bad input raising CalibrationInputError naming the file and the fix."""

import shutil

import cv2
import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.capture_folder import load_capture_folder
from hybrid_handeye.calibrate.dataset import LoadOptions, dataset_from_session, load_dataset
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.recordings.model import CameraView, Detection, Sample, SessionMeta
from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics

from tests.support.synthetic import (
    board_texture,
    render_view,
    rig_dict,
    simulate,
    true_board_pose,
    write_capture_folder,
)

BOARD = BoardSpec(squares=(7, 5), square_length_m=0.04, marker_length_m=0.03)
INTR = CameraIntrinsics((640, 480), np.array([[600.0, 0, 318], [0, 601.0, 242], [0, 0, 1]]),
                        np.array([-0.1, 0.05, 0.001, -0.001, 0.0]))


@pytest.fixture(scope="module")
def scene():
    return simulate(board=BOARD, intrinsics=INTR, n_groups=2, per_group=4, noise_px=0.0, rng=3)


@pytest.fixture(scope="module")
def folder(scene, tmp_path_factory):
    ds, truth = scene
    root = tmp_path_factory.mktemp("capture")
    write_capture_folder(ds, truth, root, pad=4)
    # one camera's images unpadded and as BMP; one view missing; one image where the board is absent
    for f in sorted((root / "images" / "fixed").iterdir()):
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        f.unlink()
        cv2.imwrite(str(f.parent / f"{int(f.stem)}.bmp"), img)
    (root / "images" / "wrist" / "0003.png").unlink()
    cv2.imwrite(str(root / "images" / "wrist" / "0005.png"), np.full((480, 640), 200, np.uint8))
    (root / "images" / "wrist" / "notes.txt").write_text("ignored")
    return root


def test_capture_folder_views(scene, folder):
    ds_true, truth = scene
    ds = load_dataset(folder, LoadOptions(workers=2))
    assert set(ds.cameras) == {"wrist", "fixed"} and ds.board == BOARD
    assert sorted(ds.samples) == sorted(ds_true.samples)
    wrist = {v.sample for v in ds.views_of("wrist")}
    assert 3 not in wrist and 5 not in wrist and wrist == set(range(8)) - {3, 5}
    assert ds.not_seen["wrist"] == 2
    assert len(ds.views_of("fixed")) == 8
    for v in ds.views:
        g, A = ds_true.samples[v.sample]
        assert v.group == g
        np.testing.assert_allclose(v.T_base_tcp, A, atol=1e-9)
        # detections agree with the true projection of the detected ids
        from hybrid_handeye.calibrate.board import object_points
        from hybrid_handeye.calibrate.bundle import project_points

        _, P = object_points(BOARD)
        uv = project_points(true_board_pose(ds_true, truth, v.camera, v.sample), P[v.corner_ids], INTR.K, INTR.dist)
        assert np.median(np.linalg.norm(uv - v.corners_px, axis=1)) < 0.3
    assert ds.load_image(ds.views[0]).shape[:2] == (480, 640)


def _copy(folder, tmp_path):
    dst = tmp_path / "cap"
    shutil.copytree(folder, dst)
    return dst


@pytest.mark.parametrize("breakage, match", [
    (lambda d: (d / "rig.yaml").unlink(), r"has no rig\.yaml"),
    (lambda d: (d / "samples.csv").unlink(), r"samples\.csv does not exist"),
    (lambda d: (d / "samples.csv").write_text("sample,group,x,y,z,rx,ry\n0,0,1,2,3,4,5\n"), r"missing column\(s\) rz"),
    (lambda d: (d / "samples.csv").write_text("sample,group,x,y,z,rx,ry,rz\n0,0,1,2,abc,4,5,6\n"), r"line 2"),
    (lambda d: (d / "samples.csv").write_text("sample,group,x,y,z,rx,ry,rz\n0,0,1,2,3,0.4,0.5,0.6\n"
                                              "0,0,1,2,3,0.4,0.5,0.7\n"),
     r"line 3: sample 0 appears twice \(first on line 2\)"),
    (lambda d: (d / "images" / "left").mkdir(), r"images/left is not a camera"),
    (lambda d: cv2.imwrite(str(d / "images" / "wrist" / "0099.png"), np.zeros((480, 640), np.uint8)),
     r"sample 99, which samples\.csv does not list"),
    (lambda d: cv2.imwrite(str(d / "images" / "wrist" / "img_a.png"), np.zeros((480, 640), np.uint8)),
     r"not named after a sample number"),
    (lambda d: cv2.imwrite(str(d / "images" / "wrist" / "0000.png"), np.zeros((240, 320), np.uint8)),
     r"0000\.png is 320x240 pixels but camera 'wrist' has intrinsics for 640x480"),
    (lambda d: (d / "images" / "wrist" / "0001.png").write_bytes(b"not a png"), r"0001\.png cannot be read"),
    (lambda d: shutil.rmtree(d / "images"), r"has no images/ directory"),
])
def test_bad_capture_folders(folder, tmp_path, breakage, match):
    d = _copy(folder, tmp_path)
    breakage(d)
    with pytest.raises(CalibrationInputError, match=match):
        load_capture_folder(d, LoadOptions(workers=1))


def test_rig_without_intrinsics(folder, tmp_path):
    d = _copy(folder, tmp_path)
    rig = yaml.safe_load((d / "rig.yaml").read_text())
    rig["cameras"]["fixed"] = {"mount": "fixed", "driver": "opencv"}
    (d / "rig.yaml").write_text(yaml.safe_dump(rig))
    with pytest.raises(CalibrationInputError, match="camera 'fixed' has no intrinsics"):
        load_capture_folder(d)


def test_not_an_input(tmp_path):
    with pytest.raises(CalibrationInputError, match="does not exist"):
        load_dataset(tmp_path / "nothing.mcap")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(CalibrationInputError, match="neither an .mcap"):
        load_dataset(tmp_path / "x.txt")


def session(scene):
    ds, truth = scene
    rig = rig_dict(ds)
    meta = SessionMeta(format_version=1, software_version="test", rig_yaml=yaml.safe_dump(rig), board=BOARD.to_dict(),
                       cameras={n: {"mount": c["mount"], "intrinsics": c["intrinsics"]}
                                for n, c in rig["cameras"].items()},
                       robot={}, start_time_ns=1)
    tex = board_texture(BOARD)
    samples = []
    for s, (g, A) in sorted(ds.samples.items()):
        views = {}
        for v in ds.views:
            if v.sample != s:
                continue
            img = render_view(BOARD, true_board_pose(ds, truth, v.camera, s), INTR, texture=tex)
            # recorded detection: deliberately shifted by 2 px so the two paths are distinguishable
            det = Detection(corner_ids=v.corner_ids.copy(), corners_px=v.corners_px + 2.0)
            views[v.camera] = CameraView(camera=v.camera, host_time_ns=10 + s,
                                         image=cv2.imencode(".png", img)[1].tobytes(),
                                         detection=det)
        samples.append(Sample(group=g, index=s, T_base_tcp=A, joints=np.zeros(6), controller_time_s=float(s),
                              host_time_ns=10 + s, views=views))
    return meta, samples


@pytest.fixture(scope="module")
def rendered_session(scene):
    return session(scene)


def test_session_redetects_by_default_or_uses_recorded(scene, rendered_session):
    import dataclasses

    ds_true, _ = scene
    meta, samples = rendered_session
    fresh = dataset_from_session(meta, samples, "rec.mcap", LoadOptions(workers=2))
    recorded = dataset_from_session(meta, samples, "rec.mcap", LoadOptions(use_recorded_detections=True))
    assert len(fresh.views) == len(recorded.views) == len(ds_true.views)
    truth_views = {(v.camera, v.sample): v for v in ds_true.views}
    for a, b in zip(fresh.views, recorded.views):
        tv = truth_views[(a.camera, a.sample)]
        idx = np.searchsorted(tv.corner_ids, a.corner_ids)
        assert np.array_equal(tv.corner_ids[idx], a.corner_ids)
        assert np.median(np.linalg.norm(a.corners_px - tv.corners_px[idx], axis=1)) < 0.3  # re-detected
        np.testing.assert_allclose(b.corners_px, tv.corners_px + 2.0)  # as recorded
    samples2 = [dataclasses.replace(s, views={c: dataclasses.replace(v, image=None) for c, v in s.views.items()})
                for s in samples]
    fallback = dataset_from_session(meta, samples2, "rec.mcap")
    assert len(fallback.views) == len(ds_true.views)
    assert any("no stored image" in w for w in fallback.warnings)


def test_mcap_recording_round_trip(scene, rendered_session, tmp_path):
    from hybrid_handeye.recordings.writer import RecordingWriter

    meta, samples = rendered_session
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path, meta) as w:
        for s in samples:
            w.write_sample(s)
    ds = load_dataset(path, LoadOptions(workers=1))
    assert len(ds.views) == len(scene[0].views)
    assert ds.cameras["wrist"].intrinsics.size == (640, 480)
    for v in ds.views:
        np.testing.assert_allclose(v.T_base_tcp, scene[0].samples[v.sample][1], atol=1e-9)
    img = ds.load_image(ds.views[-1])
    assert img is not None and img.shape[:2] == (480, 640)
    rec = load_dataset(path, LoadOptions(use_recorded_detections=True))
    assert tf.is_rigid(rec.views[0].T_base_tcp)


def test_views_rejected_as_blurred_are_left_out(scene, rendered_session):
    import dataclasses

    meta, samples = rendered_session
    first = samples[0]
    cam = next(iter(first.views))
    blurred = dataclasses.replace(first.views[cam], accepted=False, reject_reason="blur")
    samples = [dataclasses.replace(first, views={**first.views, cam: blurred})] + samples[1:]
    ds = dataset_from_session(meta, samples, "rec.mcap", LoadOptions(use_recorded_detections=True))
    assert (cam, first.index) not in {(v.camera, v.sample) for v in ds.views}
    assert any("rejected" in w for w in ds.warnings)
    ds_all = dataset_from_session(meta, samples, "rec.mcap",
                                  LoadOptions(use_recorded_detections=True, use_rejected_views=True))
    assert len(ds_all.views) == len(ds.views) + 1


def test_mcap_image_loader_returns_the_stored_image_of_that_view():
    from pathlib import Path

    import numpy as np
    from hybrid_handeye.calibrate.dataset import load_dataset
    from hybrid_handeye.recordings.reader import open_recording

    path = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "sim_2x10.mcap"
    ds = load_dataset(path, LoadOptions(use_recorded_detections=True))
    load = ds.load_image
    with open_recording(path) as r:
        stored = {(s.index, c): v.decode_image() for s in r.iter_samples(load_images=True) for c, v in s.views.items()}
    for view in (ds.views[0], ds.views[len(ds.views) // 2], ds.views[-1]):
        assert np.array_equal(load(view), stored[(view.sample, view.camera)])


def test_spreadsheet_csv_and_incomplete_folders_warn(folder, tmp_path):
    """A byte-order mark and CRLF (spreadsheet exports) and hidden files read fine; a rig camera without a folder and
    rows without any image are named in warnings, not silently dropped."""
    d = _copy(folder, tmp_path)
    text = (d / "samples.csv").read_text()
    (d / "images" / "wrist" / "._0001.png").write_bytes(b"\x00\x05\x16\x07 resource fork")  # macOS copy residue
    (d / "images" / ".thumbnails").mkdir()
    (d / "samples.csv").write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode()
                                    + b"99,1,0.5,0,0.5,3.1,0,0\r\n")
    shutil.rmtree(d / "images" / "fixed")
    ds = load_capture_folder(d, LoadOptions(workers=1))
    assert 99 in ds.samples and len(ds.views_of("wrist")) == 6 and not ds.views_of("fixed")
    assert any("camera 'fixed'" in w and "images/fixed" in w for w in ds.warnings), ds.warnings
    assert any("have no image in any camera (sample 3, 99)" in w for w in ds.warnings), ds.warnings


@pytest.mark.parametrize("edit, says", [
    (lambda b: b.update(legacy_pattern=True), None),  # 7 x 5: the legacy pattern is the same board
    (lambda b: b.update(dictionary="DICT_6X6_250"), r"not found .* in any of the images.*markers of DICT_5X5_\d+"),
    (lambda b: b.update(squares=[5, 7]), r"squares across, down"),
])
def test_board_that_does_not_match_the_images(folder, tmp_path, edit, says):
    d = _copy(folder, tmp_path)
    rig = yaml.safe_load((d / "rig.yaml").read_text())
    edit(rig["board"])
    (d / "rig.yaml").write_text(yaml.safe_dump(rig))
    if says is None:
        assert len(load_capture_folder(d, LoadOptions(workers=1)).views) == 14
        return
    with pytest.raises(CalibrationInputError, match=says):
        load_capture_folder(d, LoadOptions(workers=1))


def test_recording_cut_off_mid_way_solves_its_prefix_and_warns(rendered_session, tmp_path):
    from hybrid_handeye.recordings.writer import RecordingWriter

    meta, samples = rendered_session
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path, meta) as w:
        for s in samples:
            w.write_sample(s)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * 0.7)])
    ds = load_dataset(cut, LoadOptions(workers=1))
    assert 0 < len(ds.samples) < len(samples)
    assert any("cut.mcap" in w for w in ds.warnings), ds.warnings


def test_rotation_vectors_in_degrees_are_refused(folder, tmp_path):
    d = _copy(folder, tmp_path)
    lines = (d / "samples.csv").read_text().splitlines()
    out = [lines[0]]
    for ln in lines[1:]:
        v = ln.split(",")
        out.append(",".join(v[:5] + [str(float(x) * 180 / np.pi) for x in v[5:]]))
    (d / "samples.csv").write_text("\n".join(out) + "\n")
    with pytest.raises(CalibrationInputError, match=r"samples\.csv: the rotation vectors .* look like degrees"):
        load_capture_folder(d, LoadOptions(workers=1))


def test_recorded_images_damaged_or_of_another_size(rendered_session):
    import dataclasses

    meta, samples = rendered_session
    first = samples[0]
    cam = next(iter(first.views))
    damaged = dataclasses.replace(first, views={**first.views, cam: dataclasses.replace(
        first.views[cam], image=first.views[cam].image[:200])})
    ds = dataset_from_session(meta, [damaged] + samples[1:], "rec.mcap", LoadOptions(workers=1))
    assert (cam, first.index) not in {(v.camera, v.sample) for v in ds.views}
    assert any("cannot be decoded" in w and f"{cam}/sample {first.index}" in w for w in ds.warnings), ds.warnings
    small = cv2.imencode(".png", np.zeros((240, 320), np.uint8))[1].tobytes()
    resized = dataclasses.replace(first, views={**first.views, cam: dataclasses.replace(first.views[cam], image=small)})
    with pytest.raises(CalibrationInputError, match=rf"camera .{cam}. are 320x240 pixels .* for 640x480"):
        dataset_from_session(meta, [resized] + samples[1:], "rec.mcap", LoadOptions(workers=2))


def _cut(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep)])


def test_every_damaged_image_is_named_a_truncated_jpeg_too(folder, tmp_path):
    d = _copy(folder, tmp_path)
    _cut(d / "images" / "wrist" / "0001.png")
    _cut(d / "images" / "wrist" / "0002.png", 0.9)
    jpg = d / "images" / "wrist" / "0004.jpg"
    (d / "images" / "wrist" / "0004.png").unlink()
    cv2.imwrite(str(jpg), cv2.imread(str(folder / "images" / "wrist" / "0004.png")))
    assert cv2.imread(str(jpg)) is not None
    _cut(jpg, 0.6)
    assert cv2.imread(str(jpg)) is not None  # OpenCV decodes the cut JPEG without an error: the check must not
    with pytest.raises(CalibrationInputError) as e:
        load_capture_folder(d, LoadOptions(workers=1))
    msg = str(e.value)
    assert "3 image(s)" in msg and "wrist/0001.png is cut off" in msg and "wrist/0002.png is cut off" in msg
    assert "wrist/0004.jpg is cut off" in msg and "no JPEG end marker" in msg and "delete them" in msg


def test_a_camera_missing_images_the_others_have_is_warned(folder):
    ds = load_capture_folder(folder, LoadOptions(workers=1))  # the fixture lacks wrist/0003.png
    assert any("images/wrist has no image for 1 sample(s) the other cameras have (sample 3)" in w
               for w in ds.warnings), ds.warnings
    assert not any("images/fixed has no image" in w for w in ds.warnings)


def test_an_empty_wrist_folder_is_named_not_met_with_advice_to_move_the_board(folder, tmp_path):
    from hybrid_handeye.calibrate.pipeline import calibrate_path

    d = _copy(folder, tmp_path)
    for f in (d / "images" / "wrist").iterdir():
        f.unlink()
    with pytest.raises(CalibrationInputError) as e:
        calibrate_path(d, tmp_path / "out")
    msg = str(e.value)
    assert "wrist camera(s) wrist" in msg and "Add the images of wrist" in msg and "Attach the board" not in msg

"""ROS 2 bags as calibrate input (docs/ROS2.md): bags written by ``rosbags`` (an independent
writer) from the sample recording's session, with the arm moving between the samples and still
at each, read by ``handeye calibrate`` and solved like the recording itself."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate.bag_options import BagOptions
from hybrid_handeye.calibrate.bundle import BundleOptions
from hybrid_handeye.calibrate.dataset import LoadOptions, load_dataset
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.pipeline import solve_image_level
from hybrid_handeye.recordings import rosbag
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.tf_tree import TfTree

from tests.support.rosbag_writer import BagPlan, mosaic, write_bag

REC = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "sim_2x10.mcap"
SOLVE = BundleOptions(empirical_sigma=False)


@pytest.fixture(scope="module")
def board_rig(tmp_path_factory):
    with open_recording(REC) as r:
        board = yaml.safe_load(r.meta.rig_yaml)["board"]
    p = tmp_path_factory.mktemp("rig") / "board.yaml"
    p.write_text(yaml.safe_dump({"board": board}))
    return p


@pytest.fixture(scope="module")
def recording():
    with open_recording(REC) as r:
        return {s.index: s for s in r.samples(load_images=False)}


@pytest.fixture(scope="module")
def tf_bag(tmp_path_factory):
    """Raw mono8 wrist images, PNG-compressed fixed ones, TF at 100 Hz, joint states."""
    return write_bag(tmp_path_factory.mktemp("bag") / "tf_bag", REC, BagPlan(encodings={"fixed": "png"}))


def _load(bag, rig, **bag_opts):
    return load_dataset(bag, LoadOptions(bag=BagOptions(rig=str(rig), **bag_opts)))


def test_bag_gives_the_recordings_samples_and_groups(tf_bag, board_rig, recording):
    ds = _load(tf_bag, board_rig)
    assert {c: s.mount for c, s in ds.cameras.items()} == {"wrist": "wrist", "fixed": "fixed"}  # from the TF tree
    assert len(ds.samples) == len(recording) == 20
    for s, (g, A) in ds.samples.items():  # one sample per still period, at the recording's pose and group
        ref = recording[s]
        assert g == ref.group
        rot, dist = tf.pose_error(A, ref.T_base_tcp)
        assert dist < 1e-6 and rot < 1e-6
        assert np.allclose(ds.joints[s], ref.joints, atol=1e-9)
    assert len(ds.views) == 40  # every kept image shows its own pose's view (the stale ones were dropped)


def test_bag_solves_as_the_recording_within_one_sigma(tf_bag, board_rig):
    ref = solve_image_level(load_dataset(REC), options=replace(SOLVE, kinematics="off"))
    got = solve_image_level(_load(tf_bag, board_rig), options=replace(SOLVE, kinematics="off"))
    for cam in ("wrist", "fixed"):
        a, b = got.cameras[cam], ref.cameras[cam]
        rot, dist = tf.pose_error(np.asarray(a.T), np.asarray(b.T))
        assert dist * 1e3 < b.sigma_translation_mm and np.degrees(rot) < b.sigma_rotation_deg, cam


def test_pose_topic_and_other_encodings_with_the_mounts_from_the_rig(tmp_path, board_rig, recording):
    plan = BagPlan(encodings={"wrist": "bayer_rggb8", "fixed": "jpeg"}, pose="pose_stamped", camera_frames=False,
                   joint_states=False, samples=6, distortion_model="rational_polynomial")
    bag = write_bag(tmp_path / "b", REC, plan)
    rig = tmp_path / "rig.yaml"
    board = yaml.safe_load(board_rig.read_text())["board"]
    rig.write_text(yaml.safe_dump({"board": board, "cameras": {
        "wrist": {"topic": "/wrist/image_raw", "mount": "wrist"},
        "fixed": {"topic": "/fixed/image_raw/compressed", "mount": "fixed"}}}))
    with pytest.raises(CalibrationInputError, match="frames found: base, base_link"):
        _load(bag, rig)  # no /tf here: the arm's frames are named among those the bag has
    ds = _load(bag, rig, pose_topic="/tcp_pose")
    assert len(ds.samples) == 6 and len(ds.views) == 12 and ds.cameras["wrist"].intrinsics.dist.shape == (8,)
    ref = load_dataset(REC)
    for v in ds.views:  # demosaiced and JPEG images find the same corners as the recording's PNGs
        r = next(x for x in ref.views if (x.camera, x.sample) == (v.camera, v.sample))
        common, ia, ib = np.intersect1d(v.corner_ids, r.corner_ids, return_indices=True)
        assert len(common) >= 0.9 * r.count
        assert np.max(np.abs(v.corners_px[ia] - r.corners_px[ib])) < 0.5
        assert tf.pose_error(v.T_base_tcp, recording[v.sample].T_base_tcp)[1] < 1e-6


@pytest.mark.parametrize("enc", ["mono8", "bgr8", "rgb8", "mono16"])
def test_raw_encodings_are_the_same_grey_image(enc):
    png = open_recording(REC).samples()[0].views["wrist"].image
    from rosbags.typesys import Stores, get_typestore

    from tests.support.rosbag_writer import _Messages

    msg = _Messages(get_typestore(Stores.ROS2_HUMBLE)).image("wrist", 0, png, enc)
    grey = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)
    got = rosbag.to_gray(msg, rosbag.IMAGE)
    if enc == "mono16":  # 12 of 16 bits used: stretched to the image's brightest value
        grey = np.round(grey * (255.0 / grey.max()))
    assert got.shape == grey.shape and got.dtype == np.uint8
    assert np.max(np.abs(got.astype(int) - grey.astype(int))) <= 1


def test_bayer_patterns_demosaic_to_the_colour_images_grey():
    y, x = np.mgrid[0:64, 0:80].astype(float)
    bgr = np.stack([100 + 60 * np.sin(x / 9), 120 + 50 * np.cos(y / 7), 90 + 70 * np.sin((x + y) / 11)], axis=2)
    bgr = bgr.astype(np.uint8)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(float)

    class Msg:
        height, width, step, is_bigendian = 64, 80, 80, 0

    errors = {}
    for true in ("rggb", "bggr", "gbrg", "grbg"):
        for told in ("rggb", "bggr", "gbrg", "grbg"):
            m = Msg()
            m.encoding, m.data = f"bayer_{told}8", mosaic(bgr, true).tobytes()
            errors[true, told] = np.mean(np.abs(rosbag.to_gray(m, rosbag.IMAGE)[4:-4, 4:-4] - grey[4:-4, 4:-4]))
    for true in ("rggb", "bggr", "gbrg", "grbg"):
        assert errors[true, true] < 2.0
        assert all(errors[true, told] > 3 * errors[true, true] for told in ("rggb", "bggr") if told != true)


def test_unsupported_encoding_names_the_ones_read():
    class Msg:
        height, width, step, is_bigendian, encoding, data = 2, 2, 4, 0, "32FC1", bytes(8)

    with pytest.raises(Exception, match="32FC1.*mono8"):
        rosbag.to_gray(Msg(), rosbag.IMAGE)


def test_a_bag_without_still_periods_is_refused(tmp_path, board_rig, capsys):
    bag = write_bag(tmp_path / "moving", REC, BagPlan(still_s=0.1, samples=4, image_times=(0.3, 0.6, 1.05)))
    rc = main(["calibrate", str(bag), "--rig", str(board_rig), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "never stood still for 0.5 s" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_unknown_frames_name_the_frames_found(tf_bag, board_rig, tmp_path, capsys):
    rc = main(["calibrate", str(tf_bag), "--rig", str(board_rig), "--out", str(tmp_path / "o"),
               "--tool-frame", "flange"])
    err = capsys.readouterr().err
    assert rc == 2 and "no frame 'flange'" in err
    assert "base, base_link, fixed_camera_optical_frame, tool0, wrist_camera_optical_frame" in err


def test_a_bag_needs_the_board(tf_bag, tmp_path, capsys):
    rc = main(["calibrate", str(tf_bag.parent), "--out", str(tmp_path / "o")])
    assert rc == 2 and "--rig RIG.yaml" in capsys.readouterr().err


def test_equidistant_camera_info_is_refused(tmp_path, board_rig):
    bag = write_bag(tmp_path / "fish", REC, BagPlan(samples=3, distortion_model="equidistant"))
    with pytest.raises(CalibrationInputError, match="equidistant.*fisheye"):
        _load(bag, board_rig)


def test_tf_tree_chains_and_interpolates():
    T_a_b = tf.make_T(tf.exp_so3(np.array([0.1, -0.2, 0.3])), np.array([0.5, 0.1, -0.2]))
    tree = TfTree()
    tree.add("world", "a", 0, *_tq(T_a_b), static=True)  # world -> a static; world -> tool moving
    W0 = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, 0.0])), np.array([0.0, 0.0, 0.0]))
    W1 = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, 0.4])), np.array([0.2, 0.0, 0.0]))
    tree.add("world", "tool", 1_000, *_tq(W0), static=False)
    tree.add("world", "tool", 3_000, *_tq(W1), static=False)
    T = tree.lookup("a", "tool", [2_000])[0]
    mid = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, 0.2])), np.array([0.1, 0.0, 0.0]))
    assert np.allclose(T, tf.inv_T(T_a_b) @ mid, atol=1e-12)
    assert np.all(np.isnan(tree.lookup("a", "tool", [10**9])))  # far past the last stamp: not known
    assert tree.dynamic_edges("a", "tool") == ["tool"] and tree.is_under("tool", "world")


def _tq(T):
    return T[:3, 3], tf.quat_from_matrix(T[:3, :3])


def test_inspect_summarises_a_bag(tf_bag, capsys):
    assert main(["inspect", str(tf_bag)]) == 0
    out = capsys.readouterr().out
    assert "TF frames    base, base_link, fixed_camera_optical_frame, tool0, wrist_camera_optical_frame" in out
    assert "kept 20 image(s) of /fixed/image_raw/compressed, 20 image(s) of /wrist/image_raw" in out
    assert "/wrist/image_raw: frame wrist_camera_optical_frame, 80 images, camera info /wrist/camera_info" in out


def _noisy(T, rng, mm, deg):
    return T @ tf.make_T(tf.exp_so3(np.radians(deg) * rng.normal(size=3)), rng.normal(size=3) * mm * 1e-3)


def test_wrist_motion_test_allows_a_real_arms_errors_and_finds_a_moved_board():
    """Between two samples: the arm's motion and the wrist camera's (from PnP) agree as AX = XB
    within a real arm's errors (the UR5 set's: 0.42 mm / 0.25 deg per axis; turns of 0 to 45
    degrees, pure translations among them, as the KUKA sets move) and stop agreeing, most of the
    time, when the board is turned 10 degrees or moved 100 mm between them."""
    from hybrid_handeye.calibrate.bag_dataset import wrist_motion_disagrees

    rng = np.random.default_rng(3)
    X = tf.make_T(tf.exp_so3(np.array([0.3, -1.2, 0.4])), np.array([0.34, -0.47, 0.04]))  # the UR5 set's lever
    board = tf.make_T(tf.exp_so3(np.array([3.0, 0.1, 0.0])), np.array([0.9, 0.1, 0.2]))
    bag = BagOptions()
    false, found, trials = 0, {"translated": 0, "turned": 0}, 200
    for k in range(trials):
        A0 = tf.make_T(tf.exp_so3(rng.normal(size=3) * 0.3), np.array([0.6, 0.1, 0.8]) + rng.normal(size=3) * 0.1)
        turn = 0.0 if k % 4 == 0 else np.radians(rng.uniform(2, 45))
        axis = rng.normal(size=3)
        A1 = A0 @ tf.make_T(tf.exp_so3(turn * axis / np.linalg.norm(axis)), rng.normal(size=3) * 0.15)

        def view(A, P):  # T_cam_board as PnP gives it (0.1 mm, 0.02 deg)
            return _noisy(tf.inv_T(A @ X) @ P, rng, 0.1, 0.02)

        A0n, A1n = _noisy(A0, rng, 0.42, 0.25), _noisy(A1, rng, 0.42, 0.25)  # the arm's reported poses
        Ar = tf.inv_T(A0n) @ A1n
        B0 = view(A0, board)
        false += bool(wrist_motion_disagrees(Ar, B0 @ tf.inv_T(view(A1, board)), bag))
        u = rng.normal(size=3)
        moved = {"translated": tf.make_T(np.eye(3), 0.1 * u / np.linalg.norm(u)) @ board,
                 "turned": board @ tf.make_T(tf.exp_so3(np.radians(10) * u / np.linalg.norm(u)), np.zeros(3))}
        for kind, P in moved.items():
            found[kind] += bool(wrist_motion_disagrees(Ar, B0 @ tf.inv_T(view(A1, P)), bag))
    assert false == 0
    # measured 188 and 89 of 200: a pairwise test cannot see every move (a slide across the turn's
    # axis keeps the invariants within a real arm's errors); docs/ROS2.md says to mark such moves
    assert found["turned"] >= 0.85 * trials and found["translated"] >= 0.35 * trials, found


UR5 = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "ur5_wrist_chessboard"


@pytest.mark.slow
def test_a_bag_of_the_real_ur5_set_gives_the_folders_samples_in_one_group(tmp_path):
    """The shipped real set as a UR cell would record it (rosbags; TF at 500 Hz, the arm moving
    between the recorded poses and still 1 s at each, the files' JPEG bytes): the bag gives the
    folder's 20 samples, one board pose (the real arm's errors split nothing), each at the
    recorded pose and with the folder's image (benchmarks/bench_bag_real.py solves both: the
    same result to 0.2 um)."""
    from tests.support.rosbag_writer import FolderBagPlan, folder_content, write_folder_bag

    rig, samples, files = folder_content(UR5)
    bag = write_folder_bag(UR5, tmp_path / "bag", {"wrist": np.eye(4)}, FolderBagPlan(images="compressed"))
    board = tmp_path / "board.yaml"
    board.write_text(yaml.safe_dump({"board": yaml.safe_load((UR5 / "rig.yaml").read_text())["board"]}))
    ds = _load(bag, board)
    assert sorted(ds.samples) == sorted(samples) and {g for g, _ in ds.samples.values()} == {0}
    assert ds.cameras["wrist"].mount == "wrist"
    assert np.allclose(ds.cameras["wrist"].intrinsics.K, rig.cameras["wrist"].intrinsics.K, rtol=0, atol=1e-12)
    for s, (_, A) in ds.samples.items():
        assert np.max(np.abs(A - samples[s][1])) < 1e-12
    assert len(ds.views) == len(samples) and all(len(v.corner_ids) == 99 for v in ds.views)
    for v in ds.views[::5]:
        assert np.array_equal(ds.image_loader(v), cv2.imread(str(files["wrist"][v.sample]), cv2.IMREAD_GRAYSCALE))

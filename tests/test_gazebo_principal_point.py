"""A principal point exactly where Gazebo's camera plugin reports it ((w+1)/2, (h+1)/2) is one
pixel off the rendered images' centre ((w-1)/2, (h-1)/2); the loaders say so with the fix, and
the solve shows why it matters (the camera turns by the angle of that pixel)."""

import dataclasses

import numpy as np
import pytest
import yaml
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust
from hybrid_handeye.calibrate.capture_folder import load_capture_folder
from hybrid_handeye.calibrate.dataset import LoadOptions, intrinsics_warnings
from hybrid_handeye.intrinsics import CameraIntrinsics
from hybrid_handeye.recordings.rig import BoardSpec

from tests.support.synthetic import simulate, write_capture_folder

W, H, F = 1280, 960, 1000.0


def _intr(cx: float, cy: float, size=(W, H)) -> CameraIntrinsics:
    return CameraIntrinsics(size=size, K=np.array([[F, 0, cx], [0, F, cy], [0, 0, 1]]), dist=np.zeros(5))


def _with_intrinsics(ds, intr: CameraIntrinsics):
    cams = {n: dataclasses.replace(c, intrinsics=intr) for n, c in ds.cameras.items()}
    return dataclasses.replace(ds, cameras=cams)


def _turn_deg(T: np.ndarray, T_true: np.ndarray) -> float:
    return float(np.degrees(tf.pose_error(T, T_true)[0]))


def test_gazebo_centre_only_for_the_plugins_point():
    assert _intr((W + 1) / 2, (H + 1) / 2).gazebo_centre() == ((W - 1) / 2, (H - 1) / 2)
    for cx, cy in (((W - 1) / 2, (H - 1) / 2), (W / 2, H / 2), ((W + 1) / 2, H / 2), (641.37, 482.9)):
        assert _intr(cx, cy).gazebo_centre() is None


@pytest.fixture(scope="module")
def scene():
    """Images made with the centre at ((w-1)/2, (h-1)/2), as Gazebo renders them."""
    return simulate(intrinsics=_intr((W - 1) / 2, (H - 1) / 2), n_groups=3, per_group=8, noise_px=0.1, rng=11)


def test_the_plugins_point_turns_the_cameras_and_the_warning_gives_the_fix(scene):
    ds, truth = scene
    gazebo = _with_intrinsics(ds, _intr((W + 1) / 2, (H + 1) / 2))
    (msg,) = intrinsics_warnings(gazebo.cameras, "rig file r.yaml")
    assert "'wrist', 'fixed'" in msg and "639.5, 479.5" in msg and "0.081 deg" in msg
    assert intrinsics_warnings(ds.cameras, "rig file r.yaml") == []
    opts = BundleOptions(empirical_sigma=False, check_intrinsics=False, robot_error=False)
    wrong = bundle_adjust(gazebo, opts)
    right = bundle_adjust(ds, opts)
    expected = np.degrees(np.hypot(1 / F, 1 / F))
    for n in ("wrist", "fixed"):
        sig = np.degrees(np.sqrt(np.trace(wrong.covariance[n][3:, 3:])))
        turned = _turn_deg(wrong.cameras[n], truth.cameras[n])
        assert turned > 4 * sig, (n, turned, sig)
        assert 0.6 * expected < turned < 1.4 * expected, (n, turned, expected)
        assert _turn_deg(right.cameras[n], truth.cameras[n]) < 3 * sig


def test_loading_a_capture_folder_warns(tmp_path):
    board = BoardSpec(squares=(7, 5), square_length_m=0.04, marker_length_m=0.03)
    intr = CameraIntrinsics(size=(640, 480), K=np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]),
                            dist=np.zeros(5))
    ds, truth = simulate(wrist=1, fixed=0, board=board, intrinsics=intr, n_groups=1, per_group=3, noise_px=0.0, rng=2)
    write_capture_folder(ds, truth, tmp_path)
    rig = yaml.safe_load((tmp_path / "rig.yaml").read_text())
    rig["cameras"]["wrist"]["intrinsics"]["K"][0][2] = 320.5
    rig["cameras"]["wrist"]["intrinsics"]["K"][1][2] = 240.5
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    loaded = load_capture_folder(tmp_path, LoadOptions(workers=1, detection_cache=False))
    assert any("Gazebo" in w and "319.5, 239.5" in w and "camera 'wrist'" in w for w in loaded.warnings)

"""The detection cache (recordings.detection_cache): a second load of the same capture folder
detects nothing and gives the same views bit for bit; a changed image, detector setting or
detector version misses; a damaged cache file is ignored with a warning; a read-only input caches
in the user's cache directory and says so."""

import cv2
import numpy as np
import pytest
from hybrid_handeye.calibrate import detect_run
from hybrid_handeye.calibrate.capture_folder import load_capture_folder
from hybrid_handeye.calibrate.dataset import LoadOptions
from hybrid_handeye.recordings import detection_cache
from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics

from tests.support.synthetic import simulate, write_capture_folder

BOARD = BoardSpec(squares=(7, 5), square_length_m=0.04, marker_length_m=0.03)
INTR = CameraIntrinsics((640, 480), np.array([[600.0, 0, 318], [0, 601.0, 242], [0, 0, 1]]),
                        np.array([-0.1, 0.05, 0.001, -0.001, 0.0]))


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "user-cache"))
    ds, truth = simulate(board=BOARD, intrinsics=INTR, n_groups=2, per_group=3, noise_px=0.0, rng=5)
    root = tmp_path / "capture"
    write_capture_folder(ds, truth, root, pad=4)
    return root


@pytest.fixture
def counted(monkeypatch):
    """How many images the detector ran on."""
    calls = [0]
    real = detect_run.BoardDetector.detect

    def detect(self, image):
        calls[0] += 1
        return real(self, image)

    monkeypatch.setattr(detect_run.BoardDetector, "detect", detect)
    return calls


def _views(ds):
    return [(v.camera, v.sample, v.corner_ids.tolist(), v.corners_px.tobytes(), v.detector) for v in ds.views]


def test_second_load_uses_the_cache_and_gives_identical_views(folder, counted):
    first = load_capture_folder(folder, LoadOptions(workers=1))
    n_images = sum(1 for _ in (folder / "images").rglob("*.png"))
    assert counted[0] == n_images and len(first.views) >= 8
    assert (folder / ".handeye-cache" / "detections.txt").is_file()
    second = load_capture_folder(folder, LoadOptions(workers=1))
    assert counted[0] == n_images  # nothing detected again
    assert _views(second) == _views(first)
    uncached = load_capture_folder(folder, LoadOptions(workers=2, detection_cache=False))  # worker processes
    assert _views(uncached) == _views(first)
    unique = len({detection_cache.image_key(f.read_bytes()) for f in (folder / "images").rglob("*.png")})
    assert detection_cache.describe(folder).startswith(f"{folder.resolve() / '.handeye-cache' / 'detections.txt'}: "
                                                       f"{unique} image(s)")


def test_changed_image_setting_or_version_misses(folder, counted, monkeypatch):
    load_capture_folder(folder, LoadOptions(workers=1))
    base = counted[0]
    img = next(iter(sorted((folder / "images" / "wrist").glob("*.png"))))
    g = cv2.imread(str(img), cv2.IMREAD_GRAYSCALE)
    g[0, 0] ^= 1
    cv2.imwrite(str(img), g)
    load_capture_folder(folder, LoadOptions(workers=1))
    assert counted[0] == base + 1  # only the changed image
    load_capture_folder(folder, LoadOptions(workers=1, detector_params={"refine_window": 3}))
    assert counted[0] == 2 * base + 1  # a new setting: every image
    monkeypatch.setattr(detect_run, "DETECTOR_VERSION", detect_run.DETECTOR_VERSION + 1)
    load_capture_folder(folder, LoadOptions(workers=1))
    assert counted[0] == 3 * base + 1  # a new detector version: every image


@pytest.mark.parametrize("damage", ["truncate", "flip a digit", "garbage", "forged entry"])
def test_damaged_cache_is_ignored_with_a_warning(folder, counted, damage):
    first = load_capture_folder(folder, LoadOptions(workers=1))
    path = folder / ".handeye-cache" / "detections.txt"
    raw = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(raw[: len(raw) // 2])
    elif damage == "flip a digit":
        k = raw.index(b'"px":[[') + 8
        path.write_bytes(raw[:k] + bytes([ord("0") + (raw[k] - ord("0") + 1) % 10]) + raw[k + 1:])
    elif damage == "garbage":
        path.write_bytes(b"\x00\xff" * 50)
    else:  # a well-formed file whose entries are not detections
        import hashlib
        import json

        body = json.dumps({"setups": {}, "views": {"x": {"y": {"ids": [1, 2], "px": [[1.0]]}}}}).encode()
        path.write_bytes(f"{detection_cache.MAGIC} {detection_cache.FORMAT} sha256="
                         f"{hashlib.sha256(body).hexdigest()}\n".encode() + body)
    before = counted[0]
    again = load_capture_folder(folder, LoadOptions(workers=1))
    assert counted[0] == 2 * before  # detected again
    assert _views(again) == _views(first)
    assert any("detection cache" in w and "ignored" in w for w in again.warnings)
    third = load_capture_folder(folder, LoadOptions(workers=1))  # rewritten: a hit, no warning
    assert counted[0] == 2 * before and not any("ignored" in w for w in third.warnings)


def test_unwritable_input_caches_in_the_user_cache_dir(folder, counted):
    """The cache's place beside the input cannot be made (a file is in the way, which stops root
    too; a read-only folder is the same error): the user's cache directory is used, and said so."""
    (folder / ".handeye-cache").write_text("in the way")
    first = load_capture_folder(folder, LoadOptions(workers=1))
    assert any("cannot be written" in w and "user-cache" in w for w in first.warnings)
    n = counted[0]
    second = load_capture_folder(folder, LoadOptions(workers=1))
    assert counted[0] == n and _views(second) == _views(first)
    assert "user-cache" in detection_cache.describe(folder)


def test_inspect_says_what_is_cached(tmp_path, monkeypatch, counted):
    """``handeye inspect`` names the recording's cache and what it holds; a second load of the
    recording detects nothing and gives the same views."""
    import shutil
    from pathlib import Path

    from hybrid_handeye.calibrate.dataset import load_recording
    from hybrid_handeye.recordings.inspect import summary
    from hybrid_handeye.recordings.reader import open_recording

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "user-cache"))
    rec = tmp_path / "sim.mcap"
    shutil.copy(Path(__file__).resolve().parents[1] / "recordings" / "samples" / "sim_2x10.mcap", rec)
    with open_recording(rec) as r:
        assert "detections   cached: none" in summary(r)
    first = load_recording(rec, LoadOptions(workers=1))
    n = counted[0]
    assert n > 0 and (tmp_path / ".handeye-cache" / "sim.mcap.detections.txt").is_file()
    with open_recording(rec) as r:
        line = next(x for x in summary(r).splitlines() if x.startswith("detections"))
    assert "sim.mcap.detections.txt" in line and "image(s)" in line and "detector setup(s)" in line
    second = load_recording(rec, LoadOptions(workers=2))  # processes: none is started
    assert counted[0] == n and _views(second) == _views(first)

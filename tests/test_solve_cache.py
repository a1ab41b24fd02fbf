"""The solve cache (calibrate.solve_cache): a second ``calibrate`` of the same input with the
same options and software reuses the solve and writes the identical result; a changed input byte,
option, method, initial guess, version or solver source misses; a damaged entry is a miss."""

import numpy as np
import pytest
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate import pipeline, solve_cache
from hybrid_handeye.calibrate.dataset import LoadOptions
from hybrid_handeye.calibrate.result import read_calibration_yaml
from hybrid_handeye.calibrate.solve_options import SolveOptions
from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics

from tests.support.synthetic import simulate, write_capture_folder

BOARD = BoardSpec(squares=(7, 5), square_length_m=0.04, marker_length_m=0.03)
INTR = CameraIntrinsics((640, 480), np.array([[600.0, 0, 318], [0, 601.0, 242], [0, 0, 1]]),
                        np.array([-0.1, 0.05, 0.001, -0.001, 0.0]))


@pytest.fixture()
def folder(tmp_path):
    ds, truth = simulate(board=BOARD, intrinsics=INTR, n_groups=3, per_group=4, noise_px=0.3, rng=3)
    root = tmp_path / "cap"
    write_capture_folder(ds, truth, root, pad=0, noise_grey=1.0, rng=2)
    return root


@pytest.fixture()
def solves(monkeypatch):
    calls = []
    real = pipeline._solve

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(pipeline, "_solve", counted)
    return calls


def _files(out):
    return {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and not p.name.startswith("report")}


def test_a_second_calibrate_reuses_the_solve_and_writes_the_identical_result(folder, tmp_path, solves, capsys):
    args = ["calibrate", str(folder), "--workers", "1", "--out"]
    assert main(args + [str(tmp_path / "first")]) == 0 and len(solves) == 1
    assert main(args + [str(tmp_path / "second")]) == 0 and len(solves) == 1  # no solve: the cached result
    assert "its result is reused" in capsys.readouterr().err
    first, second = _files(tmp_path / "first"), _files(tmp_path / "second")
    assert set(first) >= {"calibration.yaml", "calibration.json"} and first == second
    # solved again from scratch (--no-cache): the same numbers, bit for bit
    assert main(args + [str(tmp_path / "third"), "--no-cache"]) == 0 and len(solves) == 2
    a, c = read_calibration_yaml(tmp_path / "first"), read_calibration_yaml(tmp_path / "third")
    assert set(a.cameras) == set(c.cameras) == {"wrist", "fixed"}
    for n in a.cameras:
        np.testing.assert_array_equal(a.T(n), c.T(n))
        assert a.cameras[n].sigma_translation_mm == c.cameras[n].sigma_translation_mm
        assert a.cameras[n].sigma_rotation_deg == c.cameras[n].sigma_rotation_deg
    # another option misses: solved again
    assert main(args + [str(tmp_path / "fourth"), "--outlier-factor", "4"]) == 0 and len(solves) == 3


def test_the_key_changes_with_every_input_byte_option_and_version(folder, monkeypatch):
    import cv2
    import hybrid_handeye

    def key(method="auto", guess=None, **opts):
        return solve_cache.solve_key(folder, method, guess, SolveOptions(**opts))

    base = key()
    assert key() == base
    image = sorted((folder / "images").rglob("*.png"))[3]
    original = image.read_bytes()
    image.write_bytes(original[:-1] + bytes([original[-1] ^ 1]))
    assert key() != base
    image.write_bytes(original)
    assert key() == base
    for name in ("samples.csv", "rig.yaml"):
        f = folder / name
        text = f.read_bytes()
        f.write_bytes(text + b"\n")
        assert key() != base, name
        f.write_bytes(text)
    (folder / "notes.txt").write_text("a new file in the input")
    assert key() != base
    (folder / "notes.txt").unlink()
    changed = [key(method="closed-form"), key(guess=(np.eye(4), np.eye(4))), key(validate=3),
               key(arm_model="exact"), key(load=LoadOptions(detector_params={"minMarkers": 2})),
               key(load=LoadOptions(min_corners=6)), key(handeye_method="tsai")]
    from hybrid_handeye.calibrate.bundle import BundleOptions

    changed += [key(bundle=BundleOptions(loss="linear")), key(bundle=BundleOptions(outlier_factor=4.0))]
    assert base not in changed and len(set(changed)) == len(changed)
    # what does not change the result: the detection workers, the report, the detection cache's folder
    assert key(load=LoadOptions(workers=1), report=False) == base
    (folder / ".handeye-cache").mkdir(exist_ok=True)
    (folder / ".handeye-cache" / "detections.txt").write_text("written by a first run")
    assert key() == base
    monkeypatch.setattr(hybrid_handeye, "__version__", "0.0.0-other")
    assert key() != base
    monkeypatch.undo()
    monkeypatch.setattr(cv2, "__version__", "0.0.0")
    assert key() != base


def test_the_software_key_covers_the_solvers_source(tmp_path):
    files = {f.relative_to(solve_cache.package_root()).as_posix() for f in solve_cache.source_files()}
    assert {"kinematics.py", "transforms.py", "calibrate/bundle/adjust.py", "calibrate/lsq.py",
            "calibrate/pipeline.py", "recordings/rig.py"} <= files
    for rel in ("a.py", "calibrate/bundle/b.py", "recordings/c.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    base = solve_cache.software_text(tmp_path)
    for rel in ("a.py", "calibrate/bundle/b.py", "recordings/c.py"):
        (tmp_path / rel).write_text("x = 2\n")
        assert solve_cache.software_text(tmp_path) != base, rel
        (tmp_path / rel).write_text("x = 1\n")
    assert solve_cache.software_text(tmp_path) == base


def test_a_damaged_entry_is_a_miss_and_is_rewritten(folder, tmp_path):
    opts = SolveOptions()
    cache = solve_cache.SolveCache(folder, "auto", None, opts, directory=tmp_path / "c")
    assert cache.load() is None
    cache.store({"answer": np.arange(3.0)})
    got = solve_cache.SolveCache(folder, "auto", None, opts, directory=tmp_path / "c").load()
    np.testing.assert_array_equal(got["answer"], np.arange(3.0))
    raw = cache.path.read_bytes()
    cache.path.write_bytes(raw[:-5] + bytes([raw[-5] ^ 1]) + raw[-4:])
    again = solve_cache.SolveCache(folder, "auto", None, opts, directory=tmp_path / "c")
    assert again.load() is None and "damaged" in again.notes[0]
    again.store({"answer": 1})
    assert solve_cache.SolveCache(folder, "auto", None, opts, directory=tmp_path / "c").load() == {"answer": 1}

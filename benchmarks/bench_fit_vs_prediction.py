"""Fit against prediction on real capture folders: why a better fit can predict new views worse.

Per set (a capture folder with a wrist camera and a still board) over N random half-splits, for
our image-level solve with the arm's poses exact and as observations (errors in variables), and
for OpenCV's ``calibrateHandEye`` / ``calibrateRobotWorldHandEye`` methods on PnP board poses of
the same half: each result's RMS misfit (px) over the corners of its own training views and over
the other half's (the board fitted on the training views with the camera held,
calibrate/validation.py ``predict_held_out``, for both), RMS over the fits. A model that fits the
training views best but predicts the held-out ones worst absorbs errors the new views do not
share (the arm's error, the same for every corner of a view).

    .venv/bin/python benchmarks/bench_fit_vs_prediction.py DIR ... [--splits 4]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_real as br  # noqa: E402

VARIANTS = {"ours, arm exact": {"robot_error": False}, "ours, errors in variables": {"robot_error": True}}


def measure(folder: Path, n_splits: int) -> dict[str, tuple[float, float]]:
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.calibrate.dataset import LoadOptions

    return measure_dataset(load_capture_folder(folder, LoadOptions(workers=1)), n_splits)


def measure_dataset(ds, n_splits: int) -> dict[str, tuple[float, float]]:
    """Per method, (training, held-out) RMS px over ``n_splits`` random half-splits of ``ds``."""
    from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust
    from hybrid_handeye.calibrate.validation import Split, predict_held_out, subset

    cam = ds.camera_names()[0]
    mount = ds.cameras[cam].mount
    pnp = br.pnp_poses(ds)
    acc: dict[str, list[list[float]]] = {}

    def score(name, T, train, test):
        r = br._as_result(cam, mount, T, len(train))
        a = acc.setdefault(name, [[], []])
        for i, s in enumerate((train, test)):
            a[i].append(predict_held_out(ds, Split(training=frozenset(train), held_out=frozenset(s)), r).cameras[cam]
                        .rms_px)

    base = dict(check_board_scale=False, empirical_sigma=False, check_intrinsics=False)
    for halves in br.splits(ds, n_splits + 1)[1:]:  # random splits only
        for train, test in (halves, halves[::-1]):
            for name, kw in VARIANTS.items():
                score(name, bundle_adjust(subset(ds, train), BundleOptions(**base, **kw)).cameras[cam], train, test)
            for m, T in br.opencv_solutions(ds, pnp, cam, False, train).items():
                score(f"opencv {m}", T, train, test)
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    return {k: (rms(a), rms(b)) for k, (a, b) in acc.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sets", nargs="+", type=Path, help="capture folders (wrist camera, still board)")
    p.add_argument("--splits", type=int, default=4)
    a = p.parse_args(argv)
    print("set | method | training views RMS px | held-out views RMS px")
    for folder in a.sets:
        if not folder.is_dir():
            print(f"{folder}: absent")
            continue
        for k, (fit, pred) in measure(folder, a.splits).items():
            print(f"{folder.name} | {k} | {fit:.3f} | {pred:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Per-view board detection time: ours (quick look, region of interest, board checks, fallbacks)
against one call of OpenCV's detector on the same image (``cv2.findChessboardCornersSB`` with
the default flags, or ``CharucoDetector.detectBoard``), and a second pass through the detection
cache against the first.

    .venv/bin/python benchmarks/bench_detect.py                       # shipped real set + renders
    .venv/bin/python benchmarks/bench_detect.py --real PATH [PATH...] # more capture folders

Sets: the shipped real UR5 wrist chessboard set, every capture folder given by ``--real``, and
renders (a 1920 x 1080 camera, a 5 x 4-square chessboard near, far, tilted, out of view, beside
a larger chessboard, and views without it). Each set: the median per-view time of ours and of
the peer (same process, OpenCV single-threaded, interleaved view by view), the ratio (target
<= 1.5x), views found by each, and the time of a second detection of the whole set through the
cache against the first (target <= 10 %). Always exits 0.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.chessboard import SB_DEFAULT
from hybrid_handeye.calibrate.detect import BoardDetector
from hybrid_handeye.calibrate.detect_run import detect_all
from hybrid_handeye.calibrate.detector_settings import make_charuco_detector
from hybrid_handeye.recordings.detection_cache import DetectionCache, image_key
from hybrid_handeye.recordings.rig import BoardSpec, load_rig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.support
from tests.support.synthetic import board_texture  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RATIO_TARGET, CACHE_TARGET = 1.5, 0.10


def _render(spec: BoardSpec, T: np.ndarray, size=(1920, 1080)) -> np.ndarray:
    K = np.array([[1400.0, 0, 960], [0, 1400.0, 540], [0, 0, 1]])
    tex, s, margin = board_texture(spec, px_per_square=40)
    M = np.array([[s, 0, (0.5 - margin) * s], [0, s, (0.5 - margin) * s], [0, 0, 1]])
    H = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ M
    img = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_AREA, borderValue=255)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    noise = np.random.default_rng(0).normal(0, 2.0, img.shape)
    return np.clip(img * 0.8 + 30 + noise, 0, 255).astype(np.uint8)


def render_set(folder: Path) -> tuple[BoardSpec, list[Path]]:
    spec = BoardSpec(type="chessboard", squares=(5, 4), square_length_m=0.04)
    big = BoardSpec(type="chessboard", squares=(9, 7), square_length_m=0.04)

    def T(r, t):
        return tf.make_T(tf.exp_so3(np.array(r, dtype=float)), np.array(t, dtype=float))

    images = [_render(spec, T((0.2, -0.1, 0.1), (-0.05, -0.05, 0.8))),
              _render(spec, T((-0.3, 0.3, -0.2), (0.2, 0.05, 1.2))),
              _render(spec, T((0.0, 0.0, 0.4), (-0.5, -0.2, 2.5))),
              np.minimum(_render(spec, T((0.1, 0.1, 0.0), (0.25, 0.0, 1.0))),
                         _render(big, T((-0.1, 0.2, 0.3), (-0.6, -0.3, 1.4)))),
              _render(big, T((-0.1, 0.2, 0.3), (-0.3, -0.2, 1.2))),  # no board, a larger chessboard
              np.full((1080, 1920), 150, np.uint8),
              cv2.GaussianBlur(np.random.default_rng(2).integers(0, 255, (1080, 1920)).astype(np.uint8), (0, 0), 2)]
    paths = []
    for k, img in enumerate(images):
        p = folder / f"{k:04d}.png"
        cv2.imwrite(str(p), img)
        paths.append(p)
    return spec, paths


def peer(spec: BoardSpec):
    if spec.type == "chessboard":
        size = spec.inner_corners
        return lambda g: cv2.findChessboardCornersSB(g, size, flags=SB_DEFAULT)[0]
    det = make_charuco_detector(spec, {})
    return lambda g: (lambda r: r[1] is not None and len(r[1]) >= 4)(det.detectBoard(g))


def measure(name: str, spec: BoardSpec, paths: list[Path], cache_dir: Path) -> dict:
    ours, theirs = BoardDetector(spec), peer(spec)
    t_ours, t_peer, n_ours, n_peer = [], [], 0, 0
    for p in paths:
        g = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        t0 = time.perf_counter()
        d = ours(g)
        t1 = time.perf_counter()
        ok = theirs(g)
        t2 = time.perf_counter()
        t_ours.append(t1 - t0)
        t_peer.append(t2 - t1)
        n_ours += d is not None
        n_peer += bool(ok)
    # the whole set through the cache: first pass (detects and stores), second pass (reads)
    shutil.rmtree(cache_dir, ignore_errors=True)
    cache_dir.mkdir(parents=True)
    passes = []
    for _ in range(2):
        t0 = time.perf_counter()
        cache = DetectionCache(cache_dir)
        detect_all(paths, spec, {}, workers=1, loader=lambda p: cv2.imread(str(p), cv2.IMREAD_GRAYSCALE),
                   cache=cache, key=lambda p: image_key(p.read_bytes()))
        cache.save()
        passes.append(time.perf_counter() - t0)
    return {"set": name, "views": len(paths), "ours": float(np.median(t_ours)), "peer": float(np.median(t_peer)),
            "sum_ours": sum(t_ours), "sum_peer": sum(t_peer), "found": (n_ours, n_peer), "passes": passes}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", nargs="*", default=[], help="more capture folders (rig.yaml, images/<camera>/)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    sets = [ROOT / "recordings" / "samples" / "ur5_wrist_chessboard", *map(Path, args.real)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for folder in sets:
            spec = load_rig(folder / "rig.yaml").board
            paths = sorted(p for p in (folder / "images").rglob("*") if p.suffix.lower() in (".png", ".jpg", ".bmp"))
            rows.append(measure(folder.name, spec, paths, tmp / f"cache-{folder.name}"))
        rdir = tmp / "renders"
        rdir.mkdir()
        spec, paths = render_set(rdir)
        rows.append(measure("renders 1920x1080 (2 of 7 without the board)", spec, paths, tmp / "cache-renders"))
    print("| set | views | ours median s/view | peer median s/view | ratio (<= 1.5) | ratio of sums | found ours / "
          "peer | first pass s | cached pass s | cached / first (<= 10 %) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ratio, total = r["ours"] / r["peer"], r["sum_ours"] / r["sum_peer"]
        cached = r["passes"][1] / r["passes"][0]
        print(f"| {r['set']} | {r['views']} | {r['ours']:.3f} | {r['peer']:.3f} | {ratio:.2f} "
              f"{'PASS' if ratio <= RATIO_TARGET else 'FAIL'} | {total:.2f} | {r['found'][0]} / {r['found'][1]} | "
              f"{r['passes'][0]:.2f} | {r['passes'][1]:.3f} | {cached:.1%} "
              f"{'PASS' if cached <= CACHE_TARGET else 'FAIL'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""PNG compression level of the recordings' images: encode time and size per level (issue 22).

    .venv/bin/python benchmarks/bench_png_level.py                 # 1280x720, 8 frames
    .venv/bin/python benchmarks/bench_png_level.py --size 1920 1080 --frames 4

Renders the simulated camera's view of a 7x5 ChArUco board (drivers.sim: lens distortion,
blur, sensor noise: a real sensor's noise is what makes a PNG large) at varied poses, then
encodes every frame with ``recordings.writer.encode_image`` at each zlib level 0-9 (libpng's
default filters) and with the writer's encoding (deflate's run-length strategy after the
Average filter). Per encoding: the median encode and decode time, the mean size, the encode time as a
ratio to the render (the simulated capture, the peer measured in the same process) and to a
30 fps camera's frame period (33.3 ms), and a check that decoding gives the frame back bit for
bit (lossless). ``--images DIR`` repeats the table on a capture folder's own images. The
writer's encoding is marked ``<- writer``. Target: it costs less than the capture (ratio below
1) at a size within 10 % of the smallest. Always exits 0.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

FRAME_PERIOD_S = 1 / 30


def _frames(W: int, H: int, n: int) -> tuple[list[np.ndarray], float]:
    from hybrid_handeye import transforms as tf
    from hybrid_handeye.drivers.sim.board import BoardTexture, SimBoard
    from hybrid_handeye.drivers.sim.render import BoardRenderer

    f = 0.75 * W
    K = np.array([[f, 0, W / 2 - 0.3], [0, f * 1.002, H / 2 + 0.7], [0, 0, 1.0]])
    dist = np.array([-0.15, 0.09, 0.0007, -0.0004, -0.02])
    geom = SimBoard.from_config({"squares": [7, 5], "square_length_m": 0.04, "marker_length_m": 0.03})
    r = BoardRenderer(W, H, K, dist, BoardTexture(geom))
    rng = np.random.default_rng(0)
    frames, ts = [], []
    for _ in range(n):
        R = tf.exp_so3(rng.normal(0, 0.3, 3))
        T = tf.make_T(R, np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), 0.5]) - R @ geom.spec.centre())
        t = time.perf_counter()
        frames.append(r.render(T))
        ts.append(time.perf_counter() - t)
    return frames, float(np.median(ts))


def _cases() -> list[tuple[str, int | None]]:
    return [(f"zlib level {level}", level) for level in range(10)] + [("run-length, avg filter", None)]


def _table(frames: list[np.ndarray], t_capture: float, capture: str) -> None:
    import cv2
    from hybrid_handeye.recordings import writer

    rows = []
    for name, level in _cases():
        enc, dec, sizes, lossless = [], [], [], True
        for img in frames:
            t = time.perf_counter()
            data = writer.encode_image(img, "png", png_compression=level)
            enc.append(time.perf_counter() - t)
            sizes.append(len(data))
            t = time.perf_counter()
            back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            dec.append(time.perf_counter() - t)
            lossless &= back.shape == img.shape and bool(np.array_equal(back, img))
        rows.append((name, level, float(np.median(enc)), float(np.median(dec)), float(np.mean(sizes)), lossless))
    smallest = min(r[4] for r in rows)
    h, w = frames[0].shape[:2]
    print(f"\n{w}x{h} {'grey' if frames[0].ndim == 2 else 'colour'}, {len(frames)} frames; {capture} "
          f"{t_capture * 1e3:.1f} ms median; raw frame {frames[0].nbytes / 1e6:.2f} MB")
    print(f"{'encoding':<26}  {'encode ms':>9}  {'decode ms':>9}  {'size MB':>7}  {'vs smallest':>11}  "
          f"{'/ capture':>9}  {'/ 33.3 ms':>9}  lossless")
    for name, level, t, td, size, ok in rows:
        mark = "  <- writer" if level == writer.PNG_COMPRESSION else ""
        print(f"{name:<26}  {t * 1e3:9.1f}  {td * 1e3:9.1f}  {size / 1e6:7.3f}  {size / smallest:10.2f}x  "
              f"{t / t_capture:9.2f}  {t / FRAME_PERIOD_S:9.2f}  {'yes' if ok else 'NO'}{mark}")
    name, level, t, td, size, ok = next(r for r in rows if r[1] == writer.PNG_COMPRESSION)
    verdict = "PASS" if ok and t < t_capture and size <= 1.10 * smallest else "FAIL"
    print(f"writer ({name}): {t * 1e3:.1f} ms = {t / t_capture:.2f}x the {capture}, {size / smallest:.2f}x the "
          f"smallest size, lossless {ok}: {verdict}")


def _real(folder: Path, n: int) -> tuple[list[np.ndarray], float]:
    """Up to ``n`` images of a capture folder, decoded (the JPEG decode stands in for the capture)."""
    import cv2

    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))[:n]
    frames, ts = [], []
    for f in files:
        t = time.perf_counter()
        frames.append(cv2.imread(str(f), cv2.IMREAD_UNCHANGED))
        ts.append(time.perf_counter() - t)
    return frames, float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--size", type=int, nargs=2, default=[1280, 720])
    ap.add_argument("--images", type=Path, default=None, metavar="DIR",
                    help="also a capture folder's own images (e.g. recordings/samples/ur5_wrist_chessboard)")
    args = ap.parse_args(argv)
    frames, t_render = _frames(*args.size, args.frames)
    _table(frames, t_render, "render (the simulated capture)")
    if args.images is not None:
        real, t_read = _real(args.images, args.frames)
        if real:
            _table(real, t_read, "file decode (stands in for the capture)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Image-level bundle adjustment against the pose-level pipeline, in one process.

1. Accuracy on simulated recordings (5 groups x 10 moves, 0.3 px corner noise, synthetic
   projections; several seeds): errors of calibrate.bundle vs PnP per view + the closed form
   (and the pose-level maximum-likelihood ``auto``) on the same views. Target ratio <= 0.6.
2. The same comparison through rendered images (board re-detected), one small run.
3. Solve time of 500 views x 2 cameras x 88 corners (target < 5 s), next to the pose-level
   pipeline's time on the same views.
4. Detection throughput with 1 and 2 workers.

    .venv/bin/python benchmarks/bench_image_level.py [--seeds 5] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.pipeline import solve_image_level, solve_pose_level

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.support
from tests.support.synthetic import board_texture, render_view, simulate, true_board_pose  # noqa: E402


def errors(result, truth) -> dict[str, tuple[float, float]]:
    return {n: tf.pose_error(result.T(n), truth.cameras[n]) for n in truth.cameras}


def accuracy(seeds: int) -> list[tuple]:
    rows = []
    acc: dict[str, list] = {"image-level": [], "closed-form": [], "pose auto": []}
    for seed in range(seeds):
        ds, truth = simulate(n_groups=5, per_group=10, noise_px=0.3, rng=100 + seed)
        acc["image-level"].append(errors(solve_image_level(ds), truth))
        acc["closed-form"].append(errors(solve_pose_level(ds, "closed-form"), truth))
        acc["pose auto"].append(errors(solve_pose_level(ds, "auto"), truth))
    base = _rms(acc["closed-form"])
    for name, runs in acc.items():
        if not runs:
            continue
        r = _rms(runs)
        for cam in r:
            rows.append((f"{name} {cam}", f"{r[cam][1] * 1e3:.4f} mm", f"{np.degrees(r[cam][0]):.5f} deg",
                         f"{r[cam][1] / base[cam][1]:.3f}", f"{r[cam][0] / base[cam][0]:.3f}"))
    return rows


def _rms(runs) -> dict[str, tuple[float, float]]:
    cams = runs[0].keys()
    return {c: (float(np.sqrt(np.mean([r[c][0] ** 2 for r in runs]))),
                float(np.sqrt(np.mean([r[c][1] ** 2 for r in runs])))) for c in cams}


def rendered(tmp: Path, groups: int, per_group: int) -> list[tuple]:
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics

    from tests.support.synthetic import write_capture_folder

    board = BoardSpec(squares=(9, 7), square_length_m=0.03, marker_length_m=0.022)
    intr = CameraIntrinsics((960, 720), np.array([[850.0, 0, 478], [0, 851.0, 362], [0, 0, 1]]),
                            np.array([-0.08, 0.04, 0.0005, -0.0005, 0.0]))
    ds, truth = simulate(board=board, intrinsics=intr, n_groups=groups, per_group=per_group, noise_px=0.0, rng=9)
    write_capture_folder(ds, truth, tmp, noise_grey=8.0, blur_px=1.0, rng=2)  # sensor noise 8 grey levels
    data = load_capture_folder(tmp)
    img = errors(solve_image_level(data), truth)
    pose = errors(solve_pose_level(data, "closed-form"), truth)
    rows = []
    for cam in img:
        rows.append((f"rendered image-level {cam}", f"{img[cam][1] * 1e3:.4f} mm", f"{np.degrees(img[cam][0]):.5f} deg",
                     f"{img[cam][1] / pose[cam][1]:.3f}", f"{img[cam][0] / pose[cam][0]:.3f}"))
        rows.append((f"rendered closed-form {cam}", f"{pose[cam][1] * 1e3:.4f} mm",
                     f"{np.degrees(pose[cam][0]):.5f} deg", "1.000", "1.000"))
    return rows


def timing() -> list[tuple]:
    from hybrid_handeye.calibrate.bundle import bundle_adjust

    ds, _ = simulate(n_groups=50, per_group=10, noise_px=0.3, rng=7)
    n_corners = sum(v.count for v in ds.views)
    t0 = time.perf_counter()
    res = bundle_adjust(ds)
    t_ba = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve_pose_level(ds, "closed-form")
    t_pose = time.perf_counter() - t0
    return [(f"bundle adjustment, {len(ds.views)} views, {n_corners} corners", f"{t_ba:.2f} s",
             f"{res.convergence.iterations} iterations", f"{t_ba / 5.0:.2f} of the 5 s target",
             f"{t_ba / t_pose:.2f}x PnP + closed form ({t_pose:.2f} s)")]


def detection(n: int) -> list[tuple]:
    import cv2
    from hybrid_handeye.calibrate.detect import detect_views

    from tests.support.synthetic import BOARD_88, default_intrinsics

    intr = default_intrinsics()
    ds, truth = simulate(n_groups=max(1, n // 10), per_group=10, noise_px=0.0, rng=3, wrist=1, fixed=0)
    tex = board_texture(BOARD_88)
    images = [cv2.imencode(".png", render_view(BOARD_88, true_board_pose(ds, truth, v.camera, v.sample), intr,
                                               texture=tex, supersample=1))[1].tobytes() for v in ds.views[:n]]
    times, cpu = {}, {}
    for workers in (1, 2):
        t0, c0 = time.perf_counter(), time.process_time()
        dets = detect_views(images, BOARD_88, workers=workers)
        times[workers], cpu[workers] = time.perf_counter() - t0, time.process_time() - c0
        found = sum(d is not None for d in dets)
    # CPU/wall near the worker count means the threads really ran at once (OpenCV releases the
    # GIL); a speed-up below it means the cores were busy with other work.
    return [(f"detection, {len(images)} images 1280x960, {w} worker(s)", f"{len(images) / times[w]:.1f} img/s",
             f"found {found}", f"{times[1] / times[w]:.2f}x one worker", f"CPU/wall {cpu[w] / times[w]:.2f}")
            for w in (1, 2)]


def table(title: str, header: tuple, rows: list[tuple]) -> None:
    print(f"\n{title}")
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    for r in (header, tuple("-" * w for w in widths), *rows):
        print("  " + "  ".join(str(x).ljust(w) for x, w in zip(r, widths)))


def main(argv=None) -> int:
    import tempfile

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="fewer seeds, smaller rendered run and detection set")
    a = p.parse_args(argv)
    seeds = 2 if a.quick else a.seeds
    hdr = ("method / camera", "RMS translation error", "RMS rotation error", "t ratio vs closed form",
           "r ratio vs closed form")
    table(f"accuracy: 5 groups x 10 moves, 0.3 px corner noise, {seeds} seeds (target ratio <= 0.6)", hdr,
          accuracy(seeds))
    with tempfile.TemporaryDirectory() as tmp:
        table("accuracy through rendered 960x720 images (blur 1 px, noise 8 grey levels; board re-detected; "
              "one run)", hdr,
              rendered(Path(tmp), 2 if a.quick else 4, 5 if a.quick else 8))
    table("solve time (target < 5 s)", ("problem", "time", "iterations", "vs target", "vs pose-level"), timing())
    table("detection throughput", ("images", "throughput", "", "speed-up", "parallelism"),
          detection(8 if a.quick else 24))
    return 0


if __name__ == "__main__":
    sys.exit(main())

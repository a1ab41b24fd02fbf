"""Real robots, real cameras: repeatability, honesty of the 1-sigma and detection coverage.

No ground truth exists for real data, so per data set (a capture folder) this measures:

- **repeatability**: the even and the odd samples solved separately; their discrepancy (mm,
  degrees) against the best of OpenCV's five ``calibrateHandEye`` methods run on PnP board poses
  of the same two halves (ratio, target <= 1); with ``--splits N`` (default 10) the same over N
  half-splits (even/odd, then random), as RMS discrepancies (the best OpenCV method over all of
  them): one split of 10 + 10 samples is a single noisy draw;
- **honest 1-sigma**: that discrepancy / the halves' combined 1-sigma ``sqrt(s_even^2 +
  s_odd^2)`` (target <= 2; about 1 when the 1-sigma is honest), the reported one (inflated where
  the jackknife is significantly larger) and the model's;
- **coverage**: views our detector finds and the solve uses / views any of OpenCV's detectors
  finds with any of several settings (target 1).

Sets: the shipped ``recordings/samples/ur5_wrist_chessboard`` (wrist camera, static board) and,
when given (``--abb DIR`` or the environment variable ``HANDEYE_ABB_DIR``), a fixed camera with
the board on the tool (solved with board mount ``tool``); a set that is not given is reported as
absent. ``--no-fallbacks`` detects with the configured detector only (the coverage before the
fallbacks existed).

    .venv/bin/python benchmarks/bench_real.py [--abb DIR] [--splits N] [--no-fallbacks] [--workers N]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf

UR5 = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "ur5_wrist_chessboard"
HANDEYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")


def opencv_finds(path: Path, spec) -> bool:
    """True when any of OpenCV's detectors, with any of several settings, finds the board."""
    import cv2

    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if spec.type == "chessboard":
        size = tuple(spec.inner_corners)
        for f in (1 | 2, 1 | 2 | 4, 0, 1):
            if cv2.findChessboardCorners(gray, size, flags=f)[0]:
                return True
        return any(cv2.findChessboardCornersSB(gray, size, flags=f)[0] for f in (2 | 16 | 32, 16 | 32, 2 | 16, 0))
    from hybrid_handeye.calibrate.board import make_board

    for legacy in (spec.legacy_pattern, not spec.legacy_pattern):
        board = make_board(dataclasses.replace(spec, legacy_pattern=legacy))
        for win_max, min_markers in ((23, 2), (53, 2), (23, 1)):
            p = cv2.aruco.DetectorParameters()
            p.adaptiveThreshWinSizeMax = win_max
            c = cv2.aruco.CharucoParameters()
            c.minMarkers = min_markers
            ids = cv2.aruco.CharucoDetector(board, c, p).detectBoard(gray)[1]
            if ids is not None and len(ids) >= 4:
                return True
    return False


def subset(ds, keep: set):
    return dataclasses.replace(ds, views=[v for v in ds.views if v.sample in keep],
                               samples={s: ds.samples[s] for s in keep})


def half(ds, parity: int):
    return subset(ds, {s for s in ds.samples if s % 2 == parity})


def splits(ds, n: int, seed: int = 0) -> list[tuple[set, set]]:
    """``n`` splits of the samples into two halves: the even and the odd samples first, then
    random ones (one split is one draw: with 10 samples a half, dropping a single sample moves
    the discrepancy by tens of per cent, so the ratios are RMS over the splits)."""
    samples = sorted(ds.samples)
    out = [({s for s in samples if s % 2 == 0}, {s for s in samples if s % 2 == 1})]
    rng = np.random.default_rng(seed)
    while len(out) < n:
        a = set(rng.permutation(samples)[: len(samples) // 2].tolist())
        out.append((a, set(samples) - a))
    return out


def opencv_halves(ds, camera: str, tool: bool, halves: tuple[set, set] | None = None
                  ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per OpenCV method, the camera pose from each half (PnP board poses, calibrateHandEye;
    board on the tool: the eye-to-hand form, arm poses inverted); ``halves`` the two sample sets
    (default: even and odd)."""
    import cv2
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.recordings.model import Detection

    intr = ds.cameras[camera].intrinsics
    out: dict[str, list] = {m: [] for m in HANDEYE_METHODS}
    for keep in halves or splits(ds, 1)[0]:
        A, B = [], []
        for v in subset(ds, keep).views:
            r = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), ds.board, intr.K, intr.dist)
            if r is not None:
                A.append(tf.inv_T(v.T_base_tcp) if tool else v.T_base_tcp)
                B.append(r[0])
        for m in HANDEYE_METHODS:
            R, t = cv2.calibrateHandEye([a[:3, :3] for a in A], [a[:3, 3] for a in A], [b[:3, :3] for b in B],
                                        [b[:3, 3] for b in B], method=getattr(cv2, f"CALIB_HAND_EYE_{m}"))
            out[m].append(tf.make_T(R, t.ravel()))
    return out


def measure(name: str, folder: Path, tool: bool, detector_params: dict, workers: int | None,
            robot_error: bool = True, n_splits: int = 1) -> dict:
    from hybrid_handeye.calibrate.bundle import BundleOptions
    from hybrid_handeye.calibrate.dataset import LoadOptions, load_capture_folder
    from hybrid_handeye.calibrate.pipeline import solve_image_level

    t0 = time.perf_counter()
    ds = load_capture_folder(folder, LoadOptions(detector_params=detector_params, workers=workers))
    t_detect = time.perf_counter() - t0
    camera = ds.camera_names()[0]
    images = sorted((folder / "images" / camera).iterdir())
    found = {v.sample for v in ds.views}
    any_cv = sum(1 for p in images if (int(p.stem) in found) or opencv_finds(p, ds.board))
    args = BundleOptions(board_mount="tool" if tool else "static", robot_error=robot_error)
    full = solve_image_level(ds, None, args)
    used = int(full.cameras[camera].extra.get("views_used", len(found)))
    per = []  # per split: ours (mm, deg), combined 1-sigma (mm, deg), OpenCV {method: (mm, deg)}
    model = []  # per split: the model's combined 1-sigma (before the jackknife's inflation)
    inflated = 0  # halves whose 1-sigma the jackknife inflated
    for halves in splits(ds, n_splits):
        res = [solve_image_level(subset(ds, h), None, args).cameras[camera] for h in halves]
        rot, tr = tf.pose_error(res[0].T, res[1].T)
        sig = (float(np.hypot(res[0].sigma_translation_mm, res[1].sigma_translation_mm)),
               float(np.hypot(res[0].sigma_rotation_deg, res[1].sigma_rotation_deg)))
        inflated += sum(any(f["factor"] > 1 for f in r.extra.get("sigma_inflation", {}).values()) for r in res)
        sm = [r.extra.get("sigma_model", {"translation_mm": r.sigma_translation_mm,
                                          "rotation_deg": r.sigma_rotation_deg}) for r in res]
        model.append((float(np.hypot(sm[0]["translation_mm"], sm[1]["translation_mm"])),
                      float(np.hypot(sm[0]["rotation_deg"], sm[1]["rotation_deg"]))))
        cv = {m: (tf.pose_error(*Ts)[1] * 1e3, np.degrees(tf.pose_error(*Ts)[0]))
              for m, Ts in opencv_halves(ds, camera, tool, halves).items()}
        per.append(((tr * 1e3, np.degrees(rot)), sig, cv))
    (d_mm, d_deg), (s_mm, s_deg), cv = per[0]
    best_mm = min(cv, key=lambda m: cv[m][0])
    best_deg = min(cv, key=lambda m: cv[m][1])
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    ours = [rms([p[0][i] for p in per]) for i in (0, 1)]
    cv_rms = {m: [rms([p[2][m][i] for p in per]) for i in (0, 1)] for m in HANDEYE_METHODS}
    all_mm, all_deg = min(cv_rms, key=lambda m: cv_rms[m][0]), min(cv_rms, key=lambda m: cv_rms[m][1])
    return {"set": name, "views": len(images), "detected": len(found), "used": used, "any": any_cv,
            "d_mm": d_mm, "d_deg": d_deg, "s_mm": s_mm, "s_deg": s_deg,
            "cv_mm": cv[best_mm][0], "cv_mm_by": best_mm.lower(),
            "cv_deg": cv[best_deg][1], "cv_deg_by": best_deg.lower(), "t_detect": t_detect,
            "splits": len(per), "ours_rms": ours, "cv_rms": (cv_rms[all_mm][0], cv_rms[all_deg][1]),
            "cv_rms_by": (all_mm.lower(), all_deg.lower()),
            "z_rms": [rms([p[0][i] / p[1][i] for p in per]) for i in (0, 1)],
            "z_model_rms": [rms([p[0][i] / m[i] for p, m in zip(per, model)]) for i in (0, 1)],
            "inflated": inflated}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ur5", type=Path, default=UR5, help="the UR5 wrist chessboard capture folder")
    p.add_argument("--abb", type=Path, default=os.environ.get("HANDEYE_ABB_DIR"),
                   help="the ABB fixed-camera ChArUco capture folder (board on the tool); default $HANDEYE_ABB_DIR")
    p.add_argument("--no-fallbacks", action="store_true", help="the configured detector only")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--splits", type=int, default=10,
                   help="half-splits of the samples (even/odd first, then random; default 10): the ratios "
                        "over all of them are RMS discrepancies")
    p.add_argument("--no-robot-error", action="store_true",
                   help="take the arm's poses as exact (the bundle adjustment before errors in variables)")
    a = p.parse_args(argv)
    params = {"fallbacks": False} if a.no_fallbacks else {}
    rows = []
    for name, folder, tool in (("ur5_wrist_chessboard", a.ur5, False), ("abb_fixed_charuco", a.abb, True)):
        if folder is None or not Path(folder).is_dir():
            print(f"{name}: absent (give --abb DIR or set HANDEYE_ABB_DIR)" if name.startswith("abb") else
                  f"{name}: absent ({folder})")
            continue
        rows.append(measure(name, Path(folder), tool, params, a.workers, robot_error=not a.no_robot_error,
                            n_splits=max(1, a.splits)))
    cols = ("set", "ours mm", "ours deg", "OpenCV mm", "OpenCV deg", "ratio mm", "ratio deg", "d/sig mm",
            "d/sig deg", "detected/any", "used/any", "detect s")
    print(" | ".join(cols))
    for r in rows:
        cells = (r["set"], f"{r['d_mm']:.2f}", f"{r['d_deg']:.3f}", f"{r['cv_mm']:.2f} ({r['cv_mm_by']})",
                 f"{r['cv_deg']:.3f} ({r['cv_deg_by']})", f"{r['d_mm'] / r['cv_mm']:.2f}",
                 f"{r['d_deg'] / r['cv_deg']:.2f}", f"{r['d_mm'] / r['s_mm']:.1f}", f"{r['d_deg'] / r['s_deg']:.1f}",
                 f"{r['detected']}/{r['any']} = {r['detected'] / r['any']:.2f}", f"{r['used'] / r['any']:.2f}",
                 f"{r['t_detect']:.1f}")
        print(" | ".join(cells))
    if rows and rows[0]["splits"] > 1:
        print(f"over {rows[0]['splits']} half-splits (RMS): set | ours mm | ours deg | OpenCV mm | OpenCV deg | "
              "ratio mm | ratio deg | d/sig mm | d/sig deg | d/model sig mm | d/model sig deg | halves inflated")
        for r in rows:
            o, c, by, z, zm = r["ours_rms"], r["cv_rms"], r["cv_rms_by"], r["z_rms"], r["z_model_rms"]
            print(f"{r['set']} | {o[0]:.2f} | {o[1]:.3f} | {c[0]:.2f} ({by[0]}) | {c[1]:.3f} ({by[1]}) | "
                  f"{o[0] / c[0]:.2f} | {o[1] / c[1]:.2f} | {z[0]:.2f} | {z[1]:.2f} | {zm[0]:.2f} | {zm[1]:.2f} | "
                  f"{r['inflated']}/{2 * r['splits']}")
    print("targets: ratio <= 1 (our halves agree at least as well as OpenCV's best), diff/1-sigma <= 2, "
          "used/any = 1")
    return 0


if __name__ == "__main__":
    sys.exit(main())

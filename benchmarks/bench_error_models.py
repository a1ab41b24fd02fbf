"""The real sets' held-out prediction against the same sets simulated with the errors our model assumes.

Per set (a capture folder with a wrist camera and a still board): our errors-in-variables solve on
every view gives the noise it assumes (corner noise, the arm's translation and rotation noise per
tool axis, independent per sample). A simulated twin keeps the set's arm poses, board, intrinsics
and detected corner ids, and puts the corners where the solved camera and board project them
through the true pose, the reported pose being the true one moved by that noise. Both, the real set
and its twin, are scored the same way (``bench_fit_vs_prediction.measure``'s protocol: random
half-splits, each half's result predicting the other half's corners from their reported poses,
the board fitted on the training half; RMS px) for ours (arm exact, errors in variables) and
OpenCV's methods. Where our model is the right one, ours predicts best on the twin; where the real
set ranks the methods otherwise, its errors are not the independent per-sample ones the model
assumes.

    .venv/bin/python benchmarks/bench_error_models.py DIR ... [--splits 3] [--twins 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_fit_vs_prediction as fvp  # noqa: E402
import bench_real as br  # noqa: E402


def _noise(ds, cam: str):
    from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust

    base = dict(check_board_scale=False, empirical_sigma=False, check_intrinsics=False)
    eiv = bundle_adjust(ds, BundleOptions(**base, robot_error=True)).noise
    exact = bundle_adjust(ds, BundleOptions(**base, robot_error=False))
    return eiv, exact.cameras[cam], exact.board_poses


def neighbour_ratio(ds, cam: str) -> float:
    """How alike the arm's error is at nearby poses: each view's discrepancy between its reported
    pose and the pose its image implies (through the arm-exact solve's camera and board; tool
    frame, mm and 0.1 deg), its semivariance with the view nearest in pose (mm + 10 mm per deg)
    over the discrepancies' variance. Near 0 for an error that is a smooth function of the pose;
    for errors independent per sample it is what the twins give (0.5-0.8 on the real sets' poses,
    below 1 because the solve has fitted part of the errors away)."""
    from hybrid_handeye import transforms as tf
    from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust

    r = bundle_adjust(ds, BundleOptions(check_board_scale=False, empirical_sigma=False, check_intrinsics=False,
                                        robot_error=False))
    X, pnp = r.cameras[cam], br.pnp_poses(ds)
    used = [v for i, v in enumerate(ds.views) if v.camera == cam and not r.view_flagged[i] and (cam, v.sample) in pnp]
    A = [v.T_base_tcp for v in used]
    D = np.array([np.r_[E[:3, 3] * 1e3, np.degrees(tf.log_so3(E[:3, :3])) * 10] for E in
                  (tf.inv_T(a) @ r.board_poses[v.group] @ tf.inv_T(pnp[(cam, v.sample)]) @ tf.inv_T(X)
                   for a, v in zip(A, used))])
    dist = np.array([[np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1e3
                      + 10 * np.degrees(np.linalg.norm(tf.log_so3(a[:3, :3].T @ b[:3, :3]))) for b in A] for a in A])
    np.fill_diagonal(dist, np.inf)
    near = np.argmin(dist, axis=1)
    semi = 0.5 * np.mean(np.sum((D - D[near]) ** 2, axis=1))
    return float(semi / np.mean(np.sum((D - D.mean(0)) ** 2, axis=1)))


def twin(ds, cam: str, rng, noise, X: np.ndarray, boards: dict):
    """The set with its corners made by ``X`` and its board poses through the true arm poses, the
    reported poses the true ones moved by ``noise`` (a NoiseEstimate) per tool axis."""
    import cv2
    from hybrid_handeye import transforms as tf
    from hybrid_handeye.calibrate.board import object_points

    P = object_points(ds.board)[1]
    intr = ds.cameras[cam].intrinsics
    s_t = np.asarray(noise.robot_translation_mm_tool_xyz) * 1e-3
    s_r = np.radians(noise.robot_rotation_deg_tool_xyz)
    reported, views = {}, []
    for s, (g, A) in ds.samples.items():
        E = tf.make_T(tf.exp_so3(rng.normal(0, 1, 3) * s_r), rng.normal(0, 1, 3) * s_t)
        reported[s] = (g, A @ E)
    for v in ds.views:
        if v.camera != cam or v.group not in boards:
            continue
        T = tf.inv_T(v.T_base_tcp @ X) @ boards[v.group]
        px, _ = cv2.projectPoints(P[v.corner_ids], cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], intr.K, intr.dist)
        px = px.reshape(-1, 2) + rng.normal(0, noise.pixel_px, (len(v.corner_ids), 2))
        views.append(dataclasses.replace(v, corners_px=px, T_base_tcp=reported[v.sample][1]))
    return dataclasses.replace(ds, views=views, samples={s: reported[s] for s in {v.sample for v in views}})


def main(argv=None) -> int:
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.calibrate.dataset import LoadOptions

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sets", nargs="+", type=Path, help="capture folders (wrist camera, still board)")
    p.add_argument("--splits", type=int, default=3, help="random half-splits per set and twin")
    p.add_argument("--twins", type=int, default=2, help="simulated twins per set")
    a = p.parse_args(argv)
    print("set | method | real: held-out RMS px | twin: held-out RMS px (mean over twins)")
    for folder in a.sets:
        if not folder.is_dir():
            print(f"{folder}: absent")
            continue
        ds = load_capture_folder(folder, LoadOptions(workers=1))
        cam = ds.camera_names()[0]
        noise, X, boards = _noise(ds, cam)
        real = fvp.measure_dataset(ds, a.splits)
        twins = [twin(ds, cam, np.random.default_rng(k), noise, X, boards) for k in range(a.twins)]
        sims = [fvp.measure_dataset(t, a.splits) for t in twins]
        print(f"{folder.name}: the noise assumed: corners {noise.pixel_px:.2f} px, arm "
              f"{np.round(noise.robot_translation_mm_tool_xyz, 2).tolist()} mm, "
              f"{np.round(noise.robot_rotation_deg_tool_xyz, 3).tolist()} deg per tool axis; the arm's error at the "
              f"nearest pose alike (semivariance / variance): real {neighbour_ratio(ds, cam):.2f}, "
              f"twins {np.mean([neighbour_ratio(t, cam) for t in twins]):.2f}", flush=True)
        for k in sorted(real, key=lambda k: real[k][1]):
            sim = np.mean([s[k][1] for s in sims])
            print(f"{folder.name} | {k} | {real[k][1]:.3f} | {sim:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

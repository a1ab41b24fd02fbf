"""The arm's error models on real capture folders: repeatability and held-out prediction per model.

Per set (a capture folder; ``DIR:tool`` for a board on the tool) and arm model (``exact``,
``errors-in-variables``, ``smooth``: calibrate/bundle/model_choice.py), over N random
half-splits of the samples:

- **repeatability**: the RMS discrepancy (mm, deg) of the camera solved on each half;
- **prediction**: each half's result predicts the other half's corners from their reported arm
  poses (the board pose from the training half): the median over views of their RMS misfit (px),
  averaged over the splits and both directions;
- **honesty**: the discrepancy over the halves' combined 1-sigma (RMS over the splits);

beside OpenCV's five ``calibrateHandEye`` methods on PnP board poses of the same halves (their
board pose: the mean of the training views' PnP chains), and, with ``--choose``, the model the
cross-validated choice takes on the whole set. Real sets are not shipped (``/work``-style paths
are given on the command line).

    .venv/bin/python benchmarks/bench_arm_models.py DIR[:tool] ... [--splits N] [--models a,b] [--choose]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_real as br  # noqa: E402
from hybrid_handeye import transforms as tf  # noqa: E402


def _median_view_rms(misfit: dict[int, float]) -> float:
    return float(np.median(np.sqrt(list(misfit.values())))) if misfit else float("nan")


def _board_from_chains(ds, camera, T_cam, tool, train) -> dict:
    """Board pose(s) with the camera held: the mean of the training views' PnP chains."""
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.recordings.model import Detection

    intr = ds.cameras[camera].intrinsics
    chains: dict = {}
    for v in ds.views:
        if v.sample in train and v.camera == camera:
            r = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), ds.board, intr.K,
                              intr.dist)
            if r is not None:
                W = tf.inv_T(v.T_base_tcp) @ T_cam @ r[0] if tool else v.T_base_tcp @ T_cam @ r[0]
                chains.setdefault("tool" if tool else v.group, []).append(W)
    out = {}
    for k, Ws in chains.items():
        R = sum(W[:3, :3] for W in Ws)
        U, _, Vt = np.linalg.svd(R)
        out[k] = tf.make_T(U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt, np.mean([W[:3, 3] for W in Ws], axis=0))
    return out


def _peer_misfit(ds, camera, T_cam, tool, train, test, P_all) -> dict[int, float]:
    from hybrid_handeye.calibrate.bundle.camera import project_points

    boards = _board_from_chains(ds, camera, T_cam, tool, train)
    intr = ds.cameras[camera].intrinsics
    out = {}
    for i, v in enumerate(ds.views):
        key = "tool" if tool else v.group
        if v.sample in test and v.camera == camera and key in boards:
            T = (tf.inv_T(T_cam) @ v.T_base_tcp @ boards[key] if tool
                 else tf.inv_T(T_cam) @ tf.inv_T(v.T_base_tcp) @ boards[key])
            e = project_points(T, P_all[v.corner_ids], intr.K, intr.dist) - v.corners_px
            out[i] = float(np.mean(np.sum(e * e, axis=1)))
    return out


def measure(folder: Path, tool: bool, models, n_splits: int, choose: bool) -> list[tuple]:
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust
    from hybrid_handeye.calibrate.bundle.model_choice import CANDIDATES, choose_model, predicted_misfit
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.calibrate.dataset import LoadOptions

    ds = load_capture_folder(folder, LoadOptions(workers=1))
    camera = ds.camera_names()[0]
    P_all = object_points(ds.board)[1]
    base = BundleOptions(board_mount="tool" if tool else "static", check_board_scale=False)
    from hybrid_handeye.calibrate.validation import subset

    halves_list = br.splits(ds, n_splits + 1)[1:]  # random splits only (even/odd favours sequential data)
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    rows = []
    for m in models:
        opts = BundleOptions(**{**base.__dict__, **CANDIDATES[m]})
        d_mm, d_deg, pred, z = [], [], [], []
        for halves in halves_list:
            res = [bundle_adjust(subset(ds, h), opts) for h in halves]
            rot, tr = tf.pose_error(res[0].cameras[camera], res[1].cameras[camera])
            d_mm.append(tr * 1e3)
            d_deg.append(np.degrees(rot))
            sig = np.hypot(*[np.sqrt(np.trace(r.covariance[camera][:3, :3])) * 1e3 for r in res])
            z.append(tr * 1e3 / sig)
            for r, test in ((res[0], halves[1]), (res[1], halves[0])):
                pred.append(_median_view_rms(predicted_misfit(r, ds, set(test), P_all)))
        rows.append((folder.name, m, rms(d_mm), rms(d_deg), float(np.mean(pred)), rms(z)))
    pnp = br.pnp_poses(ds)
    peer: dict = {}
    for halves in halves_list:
        sols = [br.opencv_solutions(ds, pnp, camera, tool, h) for h in halves]
        for k in sols[0]:
            T0, T1 = sols[0][k], sols[1][k]
            peer.setdefault(k, ([], [], []))
            rot, tr = tf.pose_error(T0, T1)
            peer[k][0].append(tr * 1e3)
            peer[k][1].append(np.degrees(rot))
            for T, tr_, te in ((T0, halves[0], halves[1]), (T1, halves[1], halves[0])):
                peer[k][2].append(_median_view_rms(_peer_misfit(ds, camera, T, tool, tr_, te, P_all)))
    for k, (a, b, c) in peer.items():
        rows.append((folder.name, f"opencv {k.lower()}", rms(a), rms(b), float(np.mean(c)), float("nan")))
    if choose:
        c = choose_model(ds, base)
        cv = next(s.rms_px for s in c.scores if s.name == c.chosen)
        rows.append((folder.name, f"chosen: {c.chosen} (5-fold)", float("nan"), float("nan"), cv, float("nan")))
        print(f"{folder.name}: {c.chosen}, because {c.why}", flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sets", nargs="+", help="capture folders; DIR:tool for a board on the tool")
    p.add_argument("--splits", type=int, default=10)
    p.add_argument("--models", default="exact,errors-in-variables,smooth")
    p.add_argument("--choose", action="store_true", help="also the cross-validated choice on the whole set")
    a = p.parse_args(argv)
    print("set | model | random splits RMS mm | deg | held-out prediction, median view px | d/1-sigma (RMS)")
    for spec in a.sets:
        tool = spec.endswith(":tool")
        folder = Path(spec[:-5] if tool else spec)
        if not folder.is_dir():
            print(f"{folder}: absent")
            continue
        for r in measure(folder, tool, a.models.split(","), a.splits, a.choose):
            print(f"{r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

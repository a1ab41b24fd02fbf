"""A synthetic cell's ground truth against its own images: is an error against the truth ours?

For a capture folder whose rig file gives each fixed camera's ``true_pose`` (T_base_cam; the board
on the tool, e.g. ``real_sets.py workcell``), this solves it as ``handeye calibrate --board-mount
tool`` does and measures:

- each camera's error against the truth, beside its 1-sigma;
- how well each set of camera poses fits the images given the arm's reported poses: the RMS
  reprojection error (px) with the board's pose on the tool fitted, for our solution and for the
  truth. A truth that fits worse than our solution is not what the images and poses say;
- the same with the principal point moved where the images put it when the rig file's is Gazebo's
  ((w+1)/2, (h+1)/2; calibrate/dataset.py ``intrinsics_warnings``), and the solve on those;
- the errors left after one rigid offset common to every camera (the truth's frame against the
  robot's base), fitted to all cameras at once: what an error shared by every camera is.

    .venv/bin/python benchmarks/bench_workcell_truth.py DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml
from hybrid_handeye import transforms as tf
from scipy.optimize import least_squares


def _fit(ds, cams: dict[str, np.ndarray], T0: np.ndarray) -> float:
    """RMS px over every view with the cameras held and T_tcp_board fitted (robust to a stray view)."""
    from hybrid_handeye.calibrate.board import object_points

    P = object_points(ds.board)[1]

    def res(p):
        out = []
        for v in ds.views:
            intr = ds.cameras[v.camera].intrinsics
            T = tf.inv_T(cams[v.camera]) @ v.T_base_tcp @ tf.T_from_pose6(p)
            px, _ = cv2.projectPoints(P[v.corner_ids], cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], intr.K, intr.dist)
            out.append((px.reshape(-1, 2) - v.corners_px).ravel())
        return np.concatenate(out)

    r = least_squares(res, tf.pose6_from_T(T0), loss="soft_l1", f_scale=0.5).fun
    n = np.linalg.norm(r.reshape(-1, 2), axis=1)
    return float(np.sqrt(np.mean(n[n < 2] ** 2)))


def _errors(cams: dict, truth: dict, W: np.ndarray | None = None) -> dict[str, tuple[float, float]]:
    W = np.eye(4) if W is None else W
    return {n: (e[1] * 1e3, float(np.degrees(e[0]))) for n, T in cams.items() for e in [tf.pose_error(W @ T, truth[n])]}


def _common_offset(cams: dict, truth: dict, sig: dict) -> np.ndarray:
    """The one rigid transform W (truth ~ W cams) that best brings every camera to the truth, each
    camera's error in units of its 1-sigma."""
    def res(p):
        W = tf.T_from_pose6(np.r_[p[:3] * 1e-3, p[3:]])
        out = []
        for n, T in cams.items():
            D = tf.inv_T(truth[n]) @ W @ T
            out += list(D[:3, 3] * 1e3 / sig[n][0]) + list(np.degrees(tf.log_so3(D[:3, :3])) / sig[n][1])
        return np.array(out)

    p = least_squares(res, np.zeros(6)).x
    return tf.T_from_pose6(np.r_[p[:3] * 1e-3, p[3:]])


def _solve(ds):
    from hybrid_handeye.calibrate.bundle import BundleOptions, bundle_adjust

    r = bundle_adjust(ds, BundleOptions(board_mount="tool"))
    sig = {n: (float(np.sqrt(np.trace(C[:3, :3])) * 1e3), float(np.degrees(np.sqrt(np.trace(C[3:, 3:])))))
           for n, C in r.covariance.items()}
    return r, sig


def _centred(ds):
    cams = {}
    for n, c in ds.cameras.items():
        centre = c.intrinsics.gazebo_centre()
        K = c.intrinsics.K.copy()
        if centre is not None:
            K[0, 2], K[1, 2] = centre
        cams[n] = dataclasses.replace(c, intrinsics=dataclasses.replace(c.intrinsics, K=K))
    return dataclasses.replace(ds, cameras=cams)


def _table(title: str, errs: dict, sig: dict) -> None:
    print(f"\n{title}\ncamera | error mm | error deg | 1-sigma mm | 1-sigma deg | error / 1-sigma (mm, deg)")
    for n in sorted(errs):
        (e_t, e_r), (s_t, s_r) = errs[n], sig[n]
        print(f"{n} | {e_t:.2f} | {e_r:.4f} | {s_t:.2f} | {s_r:.4f} | {e_t / s_t:.1f}, {e_r / s_r:.1f}")


def main(argv=None) -> int:
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.calibrate.dataset import LoadOptions

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", type=Path, help="a capture folder whose rig.yaml gives cameras.*.true_pose")
    a = p.parse_args(argv)
    rig = yaml.safe_load((a.folder / "rig.yaml").read_text())
    truth = {n: np.array(c["true_pose"], float) for n, c in rig["cameras"].items() if "true_pose" in c}
    if not truth:
        print(f"{a.folder}: its rig.yaml gives no cameras.*.true_pose")
        return 2
    ds = load_capture_folder(a.folder, LoadOptions(workers=1))
    r, sig = _solve(ds)
    _table("as the rig file gives the intrinsics", _errors(r.cameras, truth), sig)
    fixed = _centred(ds)
    r2, sig2 = _solve(fixed)
    T0 = r.T_tcp_board
    print("\nreprojection RMS px, the board's pose on the tool fitted | ours | the truth")
    print(f"the rig file's principal point | {_fit(ds, r.cameras, T0):.3f} | {_fit(ds, truth, T0):.3f}")
    print(f"the images' centre (Gazebo's point moved) | {_fit(fixed, r2.cameras, T0):.3f} | "
          f"{_fit(fixed, truth, T0):.3f}")
    _table("the images' centre as the principal point", _errors(r2.cameras, truth), sig2)
    W = _common_offset(r2.cameras, truth, sig2)
    off = np.degrees(tf.log_so3(W[:3, :3]))
    print(f"\none offset common to every camera: {np.round(off, 4).tolist()} deg, "
          f"{np.round(W[:3, 3] * 1e3, 3).tolist()} mm")
    _table("after that common offset", _errors(r2.cameras, truth, W), sig2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

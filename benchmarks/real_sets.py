"""Public real hand-eye data sets converted to the capture-folder form, for ``bench_real.py``.

None of these sets is shipped: their licences do not allow it or say nothing. Fetch the source
repository yourself (``git clone``), then convert it into a directory outside the repository::

    .venv/bin/python benchmarks/real_sets.py rwhe SRC_DIR OUT_DIR   # writes OUT_DIR/kuka_1, ...

One function per source format, each taking the fetched source directory and writing one capture
folder per set (``rig.yaml``, ``samples.csv`` = T_base_tcp in metres + rotation vector,
``images/<camera>/<sample>.<ext>``, ``SOURCE.md`` naming the repository, commit and licence).
Where the source gives no intrinsics, they are OpenCV's ``calibrateCamera`` on the same images
(as for the shipped UR5 set), so a set's intrinsics carry the same images' information twice.

Sets and sources (repository @ commit checked; licence):

- ``kuka_1`` (chessboard), ``kuka_2`` (chessboard), ``kuka_3`` (ChArUco):
  ihtishamaliktk/RWHE-Calib @ 610a412f, ``Datasets/kuka_*`` -- KUKA arm, eye-in-hand camera
  1928 x 1208 (kuka_2 1920 x 1200), one still board per set; data of Ali, Suominen, Gotchev and
  Ruiz Morales, "Methods for simultaneous robot-world-hand-eye calibration: a comparative study",
  Sensors 19(12) 2837, 2019. The repository has no licence file; its README calls the data
  open-access (CIVIT) and asks to cite the paper. Kept out of this repository for that reason.
  ``RobotPosesVec.txt``: one row-major 4 x 4 T_base_tcp per line, metres; image ``NN`` pairs with
  row ``NN``. Boards: kuka_1 29 x 18 squares of 20 mm; kuka_2 25 x 18 squares of 15 mm; kuka_3
  ChArUco 12 x 9 squares of 60 mm, DICT_5X5_100, markers 45 mm (measured in the images: 0.76 of a
  square).
- ``medium_workcell`` (synthetic, with ground truth): davidea97/Multi-Camera-Hand-Eye-Calibration
  @ 6bbc9001, ``data/medium_workcell`` (Apache-2.0) -- the rendered work cell of Allegro, Terreran
  and Ghidoni, "Multi-camera hand-eye calibration for human-robot collaboration in industrial
  robotic workcells", RA-L 2024: 4 fixed 1920 x 1080 pinhole cameras (intrinsics given), a
  chessboard of 4 x 5 squares (3 x 4 inner corners) of 50 mm on the tool, 251 arm poses
  (``cameraN/pose/NNNN.csv``: T_base_tcp, metres, the same in every camera folder to 5 um; camera1's
  kept), the true
  T_base_cam per camera (``GT/gt_camN.csv``, written as the rig's ``true_pose``). Every third
  pose is kept by default (84 poses, 336 views, as in issue #18's measurement).
- ``ur_paper_chessboard``: JonesCVBS/HandEyeCalibration-using-OpenCV @ e61e9254, ``Cal2`` -- a
  UR-type arm (six joint angles recorded, radians), eye-in-hand camera 640 x 480, 31 views of a
  paper chessboard of 8 x 5 squares (7 x 4 inner corners) of 33 mm taped to a table;
  ``T_base2ee/TBase2EE_NNN.npz`` a 4 x 4 T_base_tcp in metres, ``RGBImgs/color_imageNNN.png``,
  ``JointPositions/JointPos_NNN.npz``. No licence file (all rights reserved by default): used
  locally, not redistributed.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

RWHE = {  # set: (images glob, board section)
    "kuka_1": ("[0-9][0-9].png", {"type": "chessboard", "squares": [29, 18], "square_length_m": 0.020}),
    "kuka_2": ("im_[0-9][0-9].bmp", {"type": "chessboard", "squares": [25, 18], "square_length_m": 0.015}),
    "kuka_3": ("[0-9][0-9].png", {"type": "charuco", "squares": [12, 9], "square_length_m": 0.060,
                                  "marker_length_m": 0.045, "dictionary": "DICT_5X5_100",
                                  "legacy_pattern": False}),
}
RWHE_SOURCE = ("ihtishamaliktk/RWHE-Calib @ 610a412fdfe32850cc619359f121a2b063563a3e, Datasets/{name}. "
               "No licence file; the README calls the data open-access (Centre for Immersive Visual "
               "Technologies, Tampere University) and asks to cite Ali et al., Sensors 19(12) 2837, 2019. "
               "Not redistributed.")


def _board_corners(gray: np.ndarray, board: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """``(object points (N, 3), image points (N, 2))`` of one image, or None: OpenCV's own
    detectors, for the intrinsics only (the benchmark detects with the project's detector)."""
    import cv2
    from hybrid_handeye.board_geometry import parse_board
    from hybrid_handeye.calibrate.board import make_board

    spec = parse_board(board, "board")
    if spec.type == "chessboard":
        for flags in (0, cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE):  # the default finds more here
            ok, c = cv2.findChessboardCornersSB(gray, tuple(spec.inner_corners), flags=flags)
            if ok:
                return spec.corner_points(), c.reshape(-1, 2)
        return None
    b = make_board(spec)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(b).detectBoard(gray)
    if ids is None or len(ids) < 12:
        return None
    return b.getChessboardCorners()[ids.ravel()], corners.reshape(-1, 2)


def opencv_intrinsics(images: list[Path], board: dict) -> dict:
    """The contract's ``{size, K, dist}`` from ``cv2.calibrateCamera`` over ``images``."""
    import cv2

    obj, img, size = [], [], None
    for p in images:
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        size = (gray.shape[1], gray.shape[0])
        found = _board_corners(gray, board)
        if found is not None:
            obj.append(found[0].astype(np.float32))
            img.append(found[1].astype(np.float32))
    if len(obj) < 5:
        raise SystemExit(f"only {len(obj)} of {len(images)} images show the board; cannot calibrate intrinsics")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    print(f"  intrinsics from {len(obj)}/{len(images)} images, reprojection RMS {rms:.3f} px")
    return {"size": list(size), "K": K.tolist(), "dist": np.ravel(dist)[:5].tolist()}


def write_capture_folder(out: Path, board: dict, cameras: dict[str, tuple[str, dict]],
                         samples: dict[int, tuple[int, np.ndarray]], images: dict[str, dict[int, Path]],
                         source: str) -> None:
    """One capture folder: ``cameras`` name -> (mount, intrinsics), ``samples`` sample -> (group,
    T_base_tcp), ``images`` camera -> sample -> source image (copied, extension kept). The rig
    goes through the project's rig parser and the samples through its samples.csv writer."""
    from hybrid_handeye.calibrate.samples_csv import write_samples_csv
    from hybrid_handeye.recordings.rig import parse_rig

    if out.exists():
        shutil.rmtree(out)
    rig = parse_rig({"board": board, "cameras": {n: {"mount": m, "intrinsics": i} for n, (m, i) in cameras.items()}})
    (out / "images").mkdir(parents=True)
    (out / "rig.yaml").write_text(rig.to_yaml())
    write_samples_csv(out / "samples.csv", samples)
    for cam, by_sample in images.items():
        d = out / "images" / cam
        d.mkdir()
        for s, src in by_sample.items():
            shutil.copyfile(src, d / f"{s:04d}{src.suffix.lower()}")
    (out / "SOURCE.md").write_text(source + "\n")


def convert_rwhe(src: Path, out_root: Path, names=tuple(RWHE)) -> list[Path]:
    """ihtishamaliktk/RWHE-Calib's ``Datasets/kuka_*`` (eye-in-hand, still board)."""
    done = []
    for name in names:
        pattern, board = RWHE[name]
        d = Path(src) / "Datasets" / name
        files = sorted(d.glob(pattern))
        rows = np.loadtxt(d / "RobotPosesVec.txt").reshape(-1, 4, 4)
        if len(rows) != len(files):
            raise SystemExit(f"{d}: {len(files)} images but {len(rows)} poses")
        print(f"{name}: {len(files)} views")
        intr = opencv_intrinsics(files, board)
        samples = {i: (0, rows[i]) for i in range(len(files))}
        write_capture_folder(out_root / name, board, {"wrist": ("wrist", intr)}, samples,
                             {"wrist": dict(enumerate(files))}, RWHE_SOURCE.format(name=name))
        done.append(out_root / name)
    return done


WORKCELL_SOURCE = ("davidea97/Multi-Camera-Hand-Eye-Calibration @ 6bbc900100604b1ce8b5cf4aaa751cbd257ef010, "
                   "data/medium_workcell (Apache-2.0; synthetic renders with ground truth). Every {step}. pose "
                   "of 251 kept. Solve with --board-mount tool.")


def _workcell_intrinsics(path: Path) -> dict:
    import yaml

    d = yaml.safe_load(path.read_text())
    K = [[d["fx"], 0.0, d["cx"]], [0.0, d["fy"], d["cy"]], [0.0, 0.0, 1.0]]
    dist = [d["dist_k0"], d["dist_k1"], d["dist_px"], d["dist_py"], d["dist_k2"]]  # k1 k2 p1 p2 k3
    return {"size": [int(d["img_width"]), int(d["img_height"])], "K": K, "dist": [float(v) for v in dist]}


def convert_workcell(src: Path, out_root: Path, names=("medium_workcell",), step: int = 3) -> list[Path]:
    """davidea97/Multi-Camera-Hand-Eye-Calibration's ``data/<name>`` (fixed cameras, board on the
    tool, ground truth); every ``step``-th pose."""
    import yaml
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    done = []
    for name in names:
        d = Path(src) / "data" / name
        info = yaml.safe_load((d / "CalibrationInfo.yaml").read_text())
        if info["calibration_setup"] != 1 or info["pattern_type"] != "checkerboard":
            raise CalibrationInputError(f"{d}: only eye-on-base checkerboard sets are converted")
        board = {"type": "chessboard", "squares": [info["number_of_columns"] + 1, info["number_of_rows"] + 1],
                 "square_length_m": float(info["size"])}
        cams = [f"cam{i}" for i in range(1, int(info["number_of_cameras"]) + 1)]
        poses = sorted((d / "camera1" / "pose").glob("*.csv"))[::step]
        samples = {i: (0, np.loadtxt(p).reshape(4, 4)) for i, p in enumerate(poses)}
        for cam in cams[1:]:  # the same arm poses in every camera's folder (to a few micrometres: camera1's kept)
            for i, p in enumerate(poses):
                other = np.loadtxt(d / f"camera{cam[3:]}" / "pose" / p.name).reshape(4, 4)
                if not np.allclose(other, samples[i][1], atol=1e-4):
                    raise CalibrationInputError(f"{d}: camera {cam} pose {p.name} differs from camera1's")
        cameras, images = {}, {}
        for cam in cams:
            cdir = d / f"camera{cam[3:]}"
            cameras[cam] = ("fixed", _workcell_intrinsics(cdir / "intrinsic_pars_file.yaml"))
            images[cam] = {i: cdir / "image" / (p.stem + ".png") for i, p in enumerate(poses)}
        out = out_root / name
        write_capture_folder(out, board, cameras, samples, images, WORKCELL_SOURCE.format(step=step))
        rig = yaml.safe_load((out / "rig.yaml").read_text())  # the truth as the rig's true_pose
        for cam in cams:
            rig["cameras"][cam]["true_pose"] = np.loadtxt(d / "GT" / f"gt_{cam}.csv").reshape(4, 4).tolist()
        from hybrid_handeye.recordings.rig import parse_rig

        (out / "rig.yaml").write_text(parse_rig(rig).to_yaml())
        print(f"{name}: {len(poses)} poses x {len(cams)} cameras")
        done.append(out)
    return done


JONES_BOARD = {"type": "chessboard", "squares": [8, 5], "square_length_m": 0.033}
JONES_SOURCE = ("JonesCVBS/HandEyeCalibration-using-OpenCV @ e61e92545b1a06ba8659b4f5265488f405c7138f, Cal2. "
                "No licence file (all rights reserved by default): local benchmark use only, not redistributed.")


def convert_jones(src: Path, out_root: Path, names=("ur_paper_chessboard",)) -> list[Path]:
    """JonesCVBS/HandEyeCalibration-using-OpenCV's ``Cal2`` (eye-in-hand, paper chessboard; joints kept)."""
    from hybrid_handeye.calibrate.samples_csv import write_samples_csv

    d = Path(src) / "Cal2"
    files = sorted((d / "RGBImgs").glob("color_image*.png"))
    nums = [int(p.stem.removeprefix("color_image")) for p in files]
    T = {n: np.load(d / "T_base2ee" / f"TBase2EE_{n:03d}.npz")["arr_0"] for n in nums}
    q = {n: np.load(d / "JointPositions" / f"JointPos_{n:03d}.npz")["arr_0"].ravel() for n in nums}
    print(f"ur_paper_chessboard: {len(files)} views")
    intr = opencv_intrinsics(files, JONES_BOARD)
    out = out_root / names[0]
    samples = {i: (0, T[n]) for i, n in enumerate(nums)}
    write_capture_folder(out, JONES_BOARD, {"wrist": ("wrist", intr)}, samples, {"wrist": dict(enumerate(files))},
                         JONES_SOURCE)
    write_samples_csv(out / "samples.csv", samples, {i: q[n] for i, n in enumerate(nums)})
    return [out]


CONVERTERS = {"rwhe": convert_rwhe, "workcell": convert_workcell, "jones": convert_jones}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("format", choices=sorted(CONVERTERS))
    p.add_argument("src", type=Path, help="the fetched source repository's work tree")
    p.add_argument("out", type=Path, help="directory to write the capture folders into")
    p.add_argument("--only", action="append", help="convert only this set (repeatable)")
    a = p.parse_args(argv)
    for f in CONVERTERS[a.format](a.src, a.out, *([tuple(a.only)] if a.only else [])):
        print(f"wrote {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

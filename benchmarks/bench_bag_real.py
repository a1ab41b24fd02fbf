"""A ROS 2 bag made from a real capture folder solves as the folder does, and how reading it
compares with decoding its images alone (issue 24's targets on real data).

Per capture folder (``rig.yaml``, ``samples.csv``, ``images/<camera>/<sample>.<ext>``; the
shipped ``recordings/samples/ur5_wrist_chessboard`` by default, the converted public sets of
``benchmarks/real_sets.py`` with ``--data``), the bag is written by ``rosbags`` (an independent
writer) as the UR ROS 2 driver's cell would record it:

- ``/tf`` at ``--tf-hz`` (500: the UR driver's rate), ``base_link -> tool0``: the arm moves
  smoothly (a cosine ramp, ``--move-s``) from each recorded pose to the next and stands still
  ``--still-s`` at each, where the transform is the recorded ``T_base_tcp`` exactly;
- ``/tf_static``: ``base_link -> base`` (the UR description's half turn) and a rough frame per
  camera, ``<camera>_camera_optical_frame`` (under ``tool0`` for a wrist camera, ``base_link``
  for a fixed one), 5 mm and 2 degrees off the folder's own result, as a URDF would give it;
- each camera's images at ``--image-hz`` throughout (0: one per still period, at its middle):
  during a move the previous pose's image (a stale view the tool must drop), while still the
  sample's own; as ``sensor_msgs/CompressedImage`` holding the file's bytes unchanged
  (``--images compressed``), as ``sensor_msgs/Image`` holding its decoded pixels (``raw``:
  mono8 / bgr8 / bgra8), or both topics; a ``CameraInfo`` per cycle from the folder's intrinsics.

Then ``handeye calibrate FOLDER`` and ``handeye calibrate BAG --rig board.yaml`` (the board
section alone), each in its own process, and per camera: the two results' difference in mm and
degrees, set against the folder's 1-sigma, and the views each used (the bag's kept and dropped
images as the tool reports them). ``--timing`` also measures, each in a fresh process: reading the
bag as ``handeye calibrate`` does before detection (``bench_rosbag``'s "read") against reading and
decoding every image message alone ("decode"), with each one's peak RSS.

    .venv/bin/python benchmarks/bench_bag_real.py [--data FOLDER ...] [--images compressed|raw|both]
        [--tf-hz 500] [--image-hz 0] [--repeat 1] [--timing] [--no-solve] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
UR5 = ROOT / "recordings" / "samples" / "ur5_wrist_chessboard"
ROUGH = (np.radians([1.2, -1.0, 1.3]), np.array([0.003, -0.003, 0.0025]))  # 2.0 deg, 5 mm: a URDF's guess


def board_rig(folder: Path, out: Path) -> Path:
    """A rig file holding the folder's board section alone (and its robot section, if any)."""
    import yaml

    raw = yaml.safe_load((folder / "rig.yaml").read_text())
    keep = {k: raw[k] for k in ("board", "robot") if k in raw}
    out.write_text(yaml.safe_dump(keep, sort_keys=False))
    return out


def calibrate(inp: Path, out: Path, extra: list[str]) -> tuple[dict, list[str], float]:
    """(calibration.yaml, stderr lines, seconds) of ``handeye calibrate`` in its own process."""
    import yaml

    cmd = [str(Path(sys.executable).parent / "handeye"), "calibrate", str(inp), "--out", str(out), "--no-report",
           "--workers", "1", *extra]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return yaml.safe_load((out / "calibration.yaml").read_text()), p.stderr.splitlines(), dt


def _board_mount(rig) -> list[str]:
    return [] if any(c.mount == "wrist" for c in rig.cameras.values()) else ["--board-mount", "tool"]


def rough_frames(result: dict) -> dict:
    from hybrid_handeye import transforms as tf

    off = tf.make_T(tf.exp_so3(ROUGH[0]), ROUGH[1])
    return {n: np.asarray(c["matrix"], float) @ off for n, c in result["cameras"].items()}


def _plan(args):
    from tests.support.rosbag_writer import FolderBagPlan

    return FolderBagPlan(images=args.images, tf_hz=args.tf_hz, image_hz=args.image_hz, move_s=args.move_s,
                         still_s=args.still_s, repeat=args.repeat)


def solve_one(folder: Path, work: Path, args) -> list[str]:
    from hybrid_handeye import transforms as tf

    from tests.support.rosbag_writer import folder_content, write_folder_bag

    rig, samples, files = folder_content(folder)
    extra = _board_mount(rig)
    ref, _, t_ref = calibrate(folder, work / "from_folder", extra)
    t = time.perf_counter()
    bag = write_folder_bag(folder, work / "bag", rough_frames(ref), _plan(args))
    t_write = time.perf_counter() - t
    got, err, t_bag = calibrate(bag, work / "from_bag", ["--rig", str(board_rig(folder, work / "board.yaml")),
                                                          *extra])
    lines = [f"## {folder.name}: {len(samples)} samples, bag {bag.stat().st_size / 1e6:.1f} MB "
             f"(written in {t_write:.1f} s); calibrate: folder {t_ref:.1f} s, bag {t_bag:.1f} s",
             *[f"    {ln}" for ln in err if "still period" in ln or ln.startswith(("dropped", "group"))
               or "sample(s) in" in ln],
             f"{'camera':<10} {'mm':>9} {'deg':>9} {'1-sigma mm':>10} {'1-sigma deg':>11} {'mm/sig':>7} "
             f"{'deg/sig':>7} {'views folder':>12} {'views bag':>9}"]
    for n, c in ref["cameras"].items():
        b = got["cameras"].get(n)
        if b is None:
            lines.append(f"{n:<10} missing from the bag's result")
            continue
        rot, tr = tf.pose_error(np.asarray(c["matrix"], float), np.asarray(b["matrix"], float))
        sm, sd = c["sigma"]["translation_mm"], c["sigma"]["rotation_deg"]
        lines.append(f"{n:<10} {tr * 1e3:>9.4f} {np.degrees(rot):>9.5f} {sm:>10.3f} {sd:>11.4f} "
                     f"{tr * 1e3 / sm:>7.3f} {np.degrees(rot) / sd:>7.3f} {c['views_used']:>12} {b['views_used']:>9}")
    return lines


# ---------------------------------------------------------------------------------------------- timing
def measure(what: str, bag: Path) -> dict:
    """Time and peak RSS of one measurement, in this (fresh) process."""
    from benchmarks.bench_rosbag import _decode_all, _read

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    n = _read(bag) if what == "read" else (_decode_all(bag), 0)
    dt = time.perf_counter() - t
    return {"s": dt, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "base_mb": base / 1024,
            "n": n}


def timing(bag: Path) -> list[str]:
    res = {}
    for what in ("decode", "read"):
        p = subprocess.run([sys.executable, __file__, "--measure", what, str(bag)], capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(p.stderr[-3000:])
        res[what] = json.loads(p.stdout.strip().splitlines()[-1])
    d, r = res["decode"], res["read"]
    return [f"bag {bag.stat().st_size / 1e9:.2f} GB: decode every image {d['s']:.2f} s (peak RSS "
            f"{d['rss_mb']:.0f} MB); "
            f"read for calibration {r['s']:.2f} s (peak RSS {r['rss_mb']:.0f} MB, {r['n'][1]} image stamps, "
            f"{r['n'][0]} picked); read / decode {r['s'] / d['s']:.2f} (target < 2)"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, action="append", default=[], help="a capture folder (repeatable)")
    ap.add_argument("--images", choices=("compressed", "raw", "both"), default="both")
    ap.add_argument("--tf-hz", type=float, default=500.0)
    ap.add_argument("--image-hz", type=float, default=0.0, help="images per second per camera (0: one per still)")
    ap.add_argument("--move-s", type=float, default=1.0)
    ap.add_argument("--still-s", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=1, help="go through the poses this many times (a longer bag)")
    ap.add_argument("--timing", action="store_true", help="also time reading against decoding the images")
    ap.add_argument("--no-solve", action="store_true",
                    help="only write the bag (camera frames: identity) and, with --timing, time it")
    ap.add_argument("--keep", type=Path, default=None, help="write the bags and results here (kept)")
    ap.add_argument("--time-bag", type=Path, action="append", default=[], help="only time this bag's .mcap file")
    ap.add_argument("--measure", nargs=2, metavar=("WHAT", "BAG"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure[0], Path(args.measure[1]))))
        return 0
    for bag in args.time_bag:
        print("\n".join(timing(bag)), flush=True)
    if args.time_bag:
        return 0
    folders = args.data or [UR5]
    with tempfile.TemporaryDirectory() as scratch:
        tmp = args.keep or scratch
        for folder in folders:
            if not (folder / "samples.csv").is_file():
                print(f"## {folder}: absent (no samples.csv)")
                continue
            work = Path(tmp) / folder.name
            work.mkdir(parents=True)
            if args.no_solve:
                from tests.support.rosbag_writer import folder_content, write_folder_bag

                rough = {n: np.eye(4) for n in folder_content(folder)[0].cameras}
                bag = write_folder_bag(folder, work / "bag", rough, _plan(args))
            else:
                for line in solve_one(folder, work, args):
                    print(line, flush=True)
                bag = next((work / "bag").glob("*.mcap"))
            if args.timing:
                for line in timing(bag):
                    print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

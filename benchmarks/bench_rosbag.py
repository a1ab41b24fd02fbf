"""Reading a ROS 2 bag for calibration against decoding its images alone (issue 24's target: the
read takes less than 2x the decode) and its memory as the bag grows (flat: it streams).

Writes bags with ``rosbags`` from recordings/samples/sim_2x10.mcap (raw mono8 wrist images, PNG
fixed ones, TF at 100 Hz), at ``--scale`` 1 and 3 times the image rate, then in this process:

- read: what ``calibrate.bag_dataset.load_bag`` does before detection: the log pass
  (``rosbag.read_log``), the still periods and picks, and the picked images read back and
  decoded (``rosbag.read_images`` + ``to_gray``);
- decode: every image message of the bag read (streaming) and decoded to grey (``to_gray``),
  no other message decoded;
- the Python heap's peak (tracemalloc) during the read.

    .venv/bin/python benchmarks/bench_rosbag.py [--rate 8]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _read(bag):
    import numpy as np
    from hybrid_handeye.recordings import rosbag
    from hybrid_handeye.recordings.still import StillRule, pick_images, still_periods

    log = rosbag.read_log(bag)
    times = log.tf.stamps("base", "tool0")
    rule = StillRule()
    periods = still_periods(times, log.tf.lookup("base", "tool0", times), rule)
    sel = pick_images(periods, {t: [(s.stamp_ns, s) for s in v] for t, v in log.images.items()}, rule)
    n = 0
    for _, _, msg, typ in rosbag.read_images(bag, [(p.item.topic, p.item.log_time_ns) for p in sel.picks]):
        n += int(np.asarray(rosbag.to_gray(msg, typ)).size > 0)
    return n, sum(len(v) for v in log.images.values())


def _decode_all(bag):
    """Every image message read (streaming, record by record) and decoded to grey; no other
    message decoded."""
    from hybrid_handeye.recordings import rosbag
    from mcap.reader import NonSeekingReader, SeekingReader

    n = 0
    with open(bag, "rb") as f:
        summary = SeekingReader(f).get_summary()
        topics = [c.topic for c in summary.channels.values()
                  if summary.schemas[c.schema_id].name in rosbag.IMAGE_TYPES]
        f.seek(0)
        for schema, _, _, msg in rosbag._messages(NonSeekingReader(f), topics=topics):
            rosbag.to_gray(msg, schema.name)
            n += 1
    return n


def main() -> int:
    from tests.support.rosbag_writer import BagPlan, write_bag

    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=8.0, help="images per second per camera at scale 1")
    args = ap.parse_args()
    rec = ROOT / "recordings" / "samples" / "sim_2x10.mcap"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in (1, 3):
            hz = args.rate * scale
            plan = BagPlan(image_times=tuple(i / hz for i in range(int(2.0 * hz))), encodings={"fixed": "png"})
            bag = write_bag(Path(tmp) / f"bag{scale}", rec, plan)
            t = time.perf_counter()
            decoded = _decode_all(bag)
            t_dec = time.perf_counter() - t
            tracemalloc.start()
            t = time.perf_counter()
            picked, total = _read(bag)
            t_read = time.perf_counter() - t
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            rows.append((scale, bag.stat().st_size / 1e6, total, picked, t_dec, t_read, peak / 1e6))
            assert decoded == total
    print(f"{'scale':>5} {'bag MB':>8} {'images':>7} {'picked':>7} {'decode s':>9} {'read s':>7} "
          f"{'read/decode':>11} {'peak MB':>8}")
    for scale, mb, total, picked, t_dec, t_read, peak in rows:
        print(f"{scale:>5} {mb:>8.1f} {total:>7} {picked:>7} {t_dec:>9.2f} {t_read:>7.2f} {t_read / t_dec:>11.2f} "
              f"{peak:>8.1f}")
    ratio = max(r[5] / r[4] for r in rows)
    growth = rows[1][6] / rows[0][6]
    print(f"read / decode-all: {ratio:.2f} (target < 2: {'PASS' if ratio < 2 else 'FAIL'}); heap peak x{growth:.2f} "
          f"for x{rows[1][1] / rows[0][1]:.1f} the bag ({'flat' if growth < 1.5 else 'grows'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Regenerates the sample recordings in recordings/samples/: ``python -m tests.support.samples``
(from the repository root; a developer tool, not installed).

``sim_2x10.mcap``: a guided session on the simulated rig (the contract's example rig at
640x480, JPEG images), two board poses x ten arm moves, every view detected; its session
metadata carries the simulated truth (``extra.sim_truth``). Small enough to ship (< 3 MB) and
to use in tests and the docs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SAMPLES_DIR = Path(__file__).resolve().parents[2] / "recordings" / "samples"


def sample_rig() -> dict:
    from hybrid_handeye.drivers.sim.example import example_rig

    raw = example_rig(640, 480)
    raw["robot"] = {"driver": "sim", "sim": {"time_scale": 200}}
    raw["plan"] = {"groups": 2, "moves_per_group": 10, "seed": 0}
    raw["capture"] = {"image_format": "jpeg", "jpeg_quality": 90, "settle_s": 0.0}
    return raw


def make_samples(out_dir: Path = SAMPLES_DIR, progress=print) -> list[Path]:
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.recordings.rig import parse_rig

    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "sim_2x10.mcap"
    if path.exists():
        path.unlink()
    summary = run_session(parse_rig(sample_rig()), path, progress=progress)
    progress(f"wrote {path} ({summary.samples} samples, {path.stat().st_size / 1e6:.2f} MB)")
    return [path]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.support.samples", description=__doc__.splitlines()[0])
    p.add_argument("--out-dir", type=Path, default=SAMPLES_DIR)
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    make_samples(args.out_dir, (lambda line: None) if args.quiet else print)
    return 0


if __name__ == "__main__":
    sys.exit(main())

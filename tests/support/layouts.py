"""Cell layouts beyond the example rigs, shared by tests and benchmarks."""

from __future__ import annotations

from pathlib import Path

from hybrid_handeye.drivers.sim.example import _look_at
from hybrid_handeye.recordings.rig import load_rig

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
# issue 19's far side: a fixed 1080p camera (f 1000 px) about 1.1 m from the base, across the work
# area looking back at it, and a 10 x 7 ChArUco of 25 mm squares (the board faces away from the arm,
# which reaches past it to the edge of its workspace to see it)
FAR_SIDE_FIXED = ([-1.1, 0.3, 0.8], [-0.3, 0.0, 0.1])


def emulated_rig(layout: str = "example", groups: int = 5) -> dict:
    """``examples/emulated_ur_rig.yaml`` (robot.driver ur) as a mapping, or its far-side variant."""
    raw = dict(load_rig(EXAMPLES / "emulated_ur_rig.yaml").raw)
    raw["cameras"] = {k: dict(v) for k, v in raw["cameras"].items()}
    raw["plan"] = {**(raw.get("plan") or {}), "groups": groups}
    if layout == "far-side":
        fixed = raw["cameras"]["fixed"]
        fixed["true_pose"] = _look_at(*FAR_SIDE_FIXED)
        fixed["intrinsics"] = {**fixed["intrinsics"], "size": [1920, 1080],
                               "K": [[1000.0, 0, 960.0], [0, 1000.0, 540.0], [0, 0, 1]]}
        raw["board"] = {"type": "charuco", "squares": [10, 7], "square_length_m": 0.025,
                        "marker_length_m": 0.018, "dictionary": "DICT_5X5_100", "legacy_pattern": False}
    elif layout != "example":
        raise ValueError(f"unknown layout {layout!r}")
    return raw


def simulated(raw: dict) -> dict:
    """An emulated rig's arm (robot.sim) simulated in-process on the virtual clock, as the path
    check's tests and the offline benchmarks plan it."""
    raw = dict(raw)
    raw["robot"] = {"driver": "sim", "sim": {**raw["robot"]["sim"], "clock": "virtual", "time_scale": 1000}}
    raw["capture"] = {**(raw.get("capture") or {}), "settle_s": 0.0}
    return raw

"""``handeye demo [--out DIR] [--groups N] [--seed S] [--force]``: the whole pipeline on the simulated rig.

1. writes the simulated rig (:data:`DEMO_RIG`, built in so an installed package needs no
   repository files) to ``DIR/rig.yaml``;
2. guided acquisition on it into ``DIR/demo.mcap`` (:func:`acquire.session.run_session`: the
   simulated operator places the board, the simulated UR5 moves, the simulated cameras render);
3. the offline image-level solve of the recording (:func:`calibrate.pipeline.calibrate_path`:
   board re-detection in the stored images, bundle adjustment) into ``DIR/calibration.yaml``,
   the report ``DIR/report.html`` and the ROS 2 / URDF / JSON exports;
4. prints each camera's error against the simulated truth (the rig's ``true_pose``) next to the
   1-sigma the solve reports, and where the report is.

The simulated rig runs on the virtual clock (``robot.sim.clock: virtual``,
:class:`drivers.sim.clock.SimClock`): the same seed gives the same recording (but for its host
timestamps) and the same result, however the host schedules the threads.

The images are 960 x 540 so that the default run (5 groups x 10 moves, two cameras) finishes in
well under a minute on two cores; ``benchmarks/demo_time.py`` measures it.
"""

from __future__ import annotations

import copy
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_OUT = "handeye_demo"
RECORDING = "demo.mcap"
PARTIAL_RECORDING = "demo.partial.mcap"  # a --force run's recording until it is finished
DEFAULT_GROUPS = 5
MOVES_PER_GROUP = 10

# The simulated rig of examples/sim_rig.yaml (the seed paper's Table I wrist camera, a fixed camera
# looking down at the work area), with images at 960 x 540 (K scaled by 0.75) for speed.
DEMO_RIG = {
    "board": {"type": "charuco", "squares": [7, 5], "square_length_m": 0.04, "marker_length_m": 0.03,
              "dictionary": "DICT_5X5_100", "legacy_pattern": False},
    # simulated seconds per wall-clock second, on the virtual clock (every run of a seed is the
    # same: the reading noise, frames and controller times follow the simulation, not the host's
    # timing); the arm has a real UR5's pose error (the default robot.sim.factory_calibration,
    # kinematic_error and reading_noise: it reports through its own calibrated table, which the
    # solve does not know), so the printed errors are a real cell's
    "robot": {"driver": "sim", "sim": {"time_scale": 200, "clock": "virtual"}},
    "cameras": {
        "wrist": {
            "mount": "wrist", "driver": "sim",
            "true_pose": [[-1, 0, 0, 0.0], [0, -1, 0, 0.02], [0, 0, 1, -0.05], [0, 0, 0, 1]],
            "intrinsics": {"size": [960, 540], "K": [[750.0, 0, 480.0], [0, 750.0, 270.0], [0, 0, 1]],
                           "dist": [-0.05, 0.02, 0.0, 0.0, 0.0]},
        },
        "fixed": {
            "mount": "fixed", "driver": "sim",
            "true_pose": [[0.699117632, -0.409682304, 0.585999101, -0.80],
                          [-0.715006669, -0.400578253, 0.572976899, -0.55],
                          [0.0, -0.819571518, -0.572976899, 0.40],
                          [0, 0, 0, 1]],
            "intrinsics": {"size": [960, 540], "K": [[825.0, 0, 480.0], [0, 825.0, 270.0], [0, 0, 1]],
                           "dist": [0.03, -0.01, 0.0, 0.0, 0.0]},
        },
    },
    "plan": {"groups": DEFAULT_GROUPS, "moves_per_group": MOVES_PER_GROUP},
}


def add_arguments(p) -> None:
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"folder for the recording, result, report and exports (default ./{DEFAULT_OUT})")
    p.add_argument("--groups", type=int, default=DEFAULT_GROUPS,
                   help=f"board poses to record (default {DEFAULT_GROUPS}; {MOVES_PER_GROUP} arm moves each)")
    p.add_argument("--moves-per-group", type=int, default=MOVES_PER_GROUP, metavar="M",
                   help=f"arm moves per board pose (default {MOVES_PER_GROUP})")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulation (board placements, noise, plan)")
    from hybrid_handeye.acquire.live import options as live_options

    live_options.add_arguments(p)  # --view PORT, --view-host, --foxglove PORT
    p.add_argument("--force", action="store_true",
                   help="replace the outputs of an earlier demo in DIR (otherwise they are never overwritten)")


def demo_rig(seed: int = 0, groups: int = DEFAULT_GROUPS, moves_per_group: int = MOVES_PER_GROUP) -> dict:
    """The demo's rig file as a dict, with every random choice of the simulation seeded by ``seed``
    (and drawn on the virtual clock, so the draws do not depend on the host's timing)."""
    rig = copy.deepcopy(DEMO_RIG)
    rig["plan"].update(groups=int(groups), moves_per_group=int(moves_per_group), seed=int(seed))
    rig["robot"]["sim"]["seed"] = int(seed)  # the arm's error, its reading noise and the operator's placements
    for k, cam in enumerate(rig["cameras"].values()):
        cam.setdefault("sim", {})["seed"] = int(seed) * 17 + k
    return rig


@dataclass
class CameraPoseDeviation:
    """How far one camera's calibrated pose is from the simulation's truth (a row of the demo's
    error table; not an exception)."""

    camera: str
    mount: str
    rotation_deg: float
    translation_mm: float
    sigma_rotation_deg: float | None
    sigma_translation_mm: float | None


@dataclass
class DemoOutcome:
    out_dir: Path
    recording: Path
    calibration: Path
    report: Path | None
    errors: list[CameraPoseDeviation] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)


def true_errors(result, truth: dict) -> list[CameraPoseDeviation]:
    """Each camera's rotation (deg) and translation (mm) error against ``truth`` ({name: 4x4})."""
    import numpy as np
    from hybrid_handeye import transforms as tf

    out = []
    for name, cam in result.cameras.items():
        if name not in truth:
            continue
        rot, t = tf.pose_error(cam.T_mount, np.asarray(truth[name], dtype=float))
        out.append(CameraPoseDeviation(name, cam.mount, float(np.degrees(rot)), t * 1e3,
                               cam.sigma_rotation_deg, cam.sigma_translation_mm))
    return out


def error_table(errors: list[CameraPoseDeviation]) -> list[str]:
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    lines = [f"  {'camera':<10} {'mount':<6} {'rotation error (deg)':>21} {'1-sigma (deg)':>14} "
             f"{'translation error (mm)':>23} {'1-sigma (mm)':>13}"]
    for e in errors:
        lines.append(f"  {e.camera:<10} {e.mount:<6} {e.rotation_deg:>21.4f} {f(e.sigma_rotation_deg, '.4f'):>14} "
                     f"{e.translation_mm:>23.3f} {f(e.sigma_translation_mm, '.3f'):>13}")
    return lines


def earlier_outputs(out: Path) -> list[str]:
    """The names in ``out`` that a demo (or ``handeye calibrate``) wrote there before: the demo's
    rig file and recording, and a result (``calibrate.output.earlier_result``, the one rule)."""
    from hybrid_handeye.calibrate.output import earlier_result

    if not out.is_dir():
        return []
    return [n for n in ("rig.yaml", RECORDING) if (out / n).exists()] + earlier_result(out)


def run_demo(out_dir: str | Path = DEFAULT_OUT, groups: int = DEFAULT_GROUPS, seed: int = 0, *,
             moves_per_group: int = MOVES_PER_GROUP, rig: dict | None = None, progress=print,
             observer=None, force: bool = False) -> DemoOutcome:
    """The demo's steps (see the module docstring); ``rig`` replaces :func:`demo_rig`'s (tests);
    ``observer`` watches the acquisition (the live view, :mod:`acquire.live`). An earlier run's
    outputs in ``out_dir`` are an error unless ``force``; then the old recording is replaced only
    once the new one is finished, the result swapped in whole."""
    import numpy as np
    from hybrid_handeye.acquire.errors import SessionError
    from hybrid_handeye.acquire.planner import MAX_MOVES_PER_GROUP
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.calibrate.pipeline import calibrate_path
    from hybrid_handeye.calibrate.result import read_calibration_yaml
    from hybrid_handeye.recordings.calibration_file import CALIBRATION_FILE
    from hybrid_handeye.recordings.rig import parse_rig, rig_text

    if isinstance(groups, bool) or int(groups) < 1:
        raise SessionError(f"--groups must be a positive number of board poses, got {groups!r}.")
    if isinstance(moves_per_group, bool) or not 3 <= int(moves_per_group) <= MAX_MOVES_PER_GROUP:
        raise SessionError(f"--moves-per-group must be 3 to {MAX_MOVES_PER_GROUP} arm moves per board pose (10 is "
                           f"plenty), got {moves_per_group!r}.")
    if isinstance(seed, bool) or int(seed) < 0:
        raise SessionError(f"--seed must be a whole number >= 0, got {seed!r}.")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SessionError(f"--out {out} is a file; give a folder for the demo's outputs.")
    earlier = earlier_outputs(out)
    if earlier and not force:
        raise SessionError(f"--out {out} already holds an earlier run's outputs ({', '.join(earlier)}), which are "
                           f"never overwritten: give a new folder (--out {out.name}_2) or add --force to replace "
                           "them.")
    out.mkdir(parents=True, exist_ok=True)
    raw = rig if rig is not None else demo_rig(seed, groups, moves_per_group)
    rig_path = out / "rig.yaml"
    the_rig = parse_rig(raw, rig_path)
    truth = {n: np.asarray(c.true_pose, dtype=float) for n, c in the_rig.cameras.items() if c.true_pose is not None}
    recording = out / RECORDING
    # an earlier recording is replaced only by a finished new one: record beside it
    taking = out / PARTIAL_RECORDING if recording.exists() else recording
    if taking != recording and taking.exists():  # what an interrupted --force run left
        taking.unlink()
    times: dict[str, float] = {}

    t0 = time.perf_counter()
    progress(f"[1/2] guided acquisition on the simulated rig ({groups} board poses x "
             f"{raw.get('plan', {}).get('moves_per_group', moves_per_group)} arm moves) -> {recording}")
    run_session(the_rig, taking, groups=int(groups), progress=lambda m: progress(f"      {m}"),
                observer=observer,
                continue_hint=lambda path: f"a demo is not resumed: run 'handeye demo --out {out} --force' to "
                                           f"start again, or calibrate what was kept with 'handeye calibrate {path} "
                                           "--out DIR'")
    os.replace(taking, recording)
    tmp = rig_path.with_name(rig_path.name + ".tmp")
    tmp.write_text("# The simulated rig of 'handeye demo'.\n" + rig_text(raw))
    os.replace(tmp, rig_path)
    times["acquisition"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    progress(f"[2/2] offline image-level solve of {recording.name} (board re-detection, bundle adjustment)")
    calibrate_path(recording, out, "auto")
    times["solve"] = time.perf_counter() - t1
    times["total"] = time.perf_counter() - t0

    calibration = out / CALIBRATION_FILE
    result = read_calibration_yaml(calibration)
    report = out / "report.html"
    return DemoOutcome(out_dir=out, recording=recording, calibration=calibration,
                       report=report if report.exists() else None, errors=true_errors(result, truth),
                       seconds=times)


def run(args) -> int:
    from hybrid_handeye.acquire.live.options import live_view

    cameras = list(demo_rig(args.seed, args.groups, args.moves_per_group)["cameras"])
    with live_view(args.view, args.foxglove, print, args.view_host, cameras=cameras) as live:
        outcome = run_demo(args.out, args.groups, args.seed, moves_per_group=args.moves_per_group,
                           progress=live.progress, observer=live.observer,
                           force=args.force)
    result_method = _method(outcome.calibration)
    print(f"\nErrors against the simulated truth (method {result_method}):")
    for line in error_table(outcome.errors):
        print(line)
    s = outcome.seconds
    print(f"\nrecording:   {outcome.recording}")
    print(f"calibration: {outcome.calibration}")
    if outcome.report is not None:
        print(f"report:      {outcome.report.resolve()}")
    print(f"time: {s['total']:.1f} s (acquisition {s['acquisition']:.1f} s, solve and report {s['solve']:.1f} s)")
    return 0


def _method(path: Path) -> str:
    from hybrid_handeye.recordings.calibration_file import read_calibration_file
    from hybrid_handeye.recordings.errors import RecordingError

    try:
        return read_calibration_file(path).method
    except (OSError, RecordingError):
        return "?"

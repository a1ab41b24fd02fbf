"""``handeye recover IN OUT``: writes a finished copy of a recording whose writer died (crash,
``kill -9``, power loss), keeping every sample that was committed. The reader reads unfinished
files too; recovering gives a file every MCAP tool (Foxglove, ``mcap info``) opens.

With ``--calibration DIR/calibration.yaml`` the copy also gets the calibrated camera poses on
``/tf_static`` (tcp -> wrist camera, base -> fixed camera), so Foxglove shows the cameras in the
frame tree."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="IN", help="the unfinished (or finished) recording, .mcap")
    parser.add_argument("output", metavar="OUT", help="the finished copy to write, .mcap (never overwritten "
                                                      "unless --force)")
    parser.add_argument("--calibration", metavar="calibration.yaml", default=None,
                        help="add the camera poses of this calibration result to the copy (/tf_static)")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists")


def calibrated_transforms(path) -> dict:
    """``{camera: (parent, T_parent_camera)}`` from a ``calibration.yaml`` (read by
    :mod:`recordings.calibration_file`, the file's one module)."""
    from hybrid_handeye.recordings.calibration_file import read_calibration_file

    return {n: (c.parent, c.T) for n, c in read_calibration_file(path).cameras.items()}


def run(args) -> int:
    from hybrid_handeye.recordings.reader import RECOVER_ADVICE
    from hybrid_handeye.recordings.writer import copy_recording

    transforms = calibrated_transforms(args.calibration) if args.calibration else None
    report = copy_recording(args.input, args.output, static_transforms=transforms, overwrite=args.force)
    state = ("was damaged" if report.source_damaged else
             "was already finished" if report.source_complete else "was unfinished")
    def n(count, word):
        return f"{count} {word}" + ("" if count == 1 else "s")

    print(f"{args.input} {state}; saved {n(report.samples, 'sample')} in {n(report.groups, 'group')} "
          f"({n(report.events, 'event')}) to {args.output}")
    if transforms:
        print("added calibrated transforms: " + ", ".join(f"{p} -> {c}" for c, (p, _) in transforms.items()))
    for w in report.warnings:
        w = w.replace(RECOVER_ADVICE, "")  # this is that copy
        print(f"  warning: {w}")
    return 0

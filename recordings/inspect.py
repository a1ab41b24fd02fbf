"""``handeye inspect REC.mcap``: a plain-text summary of a recording: format version, finished or
not, time span, robot and cameras, groups with samples per group, detections per camera, missing
or rejected views, events and warnings, and what the detection cache holds for it. Reads no images."""

from __future__ import annotations

import argparse
import re
from datetime import UTC, datetime

MAX_PROBLEMS = 40


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="REC.mcap",
                        help="a recording made by `handeye acquire`, or a ROS 2 bag (.mcap or bag folder)")
    parser.add_argument("--all", action="store_true", help="list every problem view and event, not only the "
                                                           f"first {MAX_PROBLEMS}")


def run(args) -> int:
    from hybrid_handeye.recordings.errors import RecordingError
    from hybrid_handeye.recordings.reader import open_recording
    from hybrid_handeye.recordings.rosbag import bag_file

    bag = bag_file(args.recording)
    if bag is not None:  # a ROS 2 bag (docs/ROS2.md)
        from hybrid_handeye.recordings.bag_summary import summary as bag_summary

        print(bag_summary(bag))
        return 0
    rec = open_recording(args.recording)
    try:
        text = summary(rec, limit=None if args.all else MAX_PROBLEMS)
    except (TypeError, ValueError, AttributeError, KeyError, IndexError, OverflowError) as exc:
        # The reader checked the metadata's top-level fields; this is a hand-made or foreign file
        # with our profile whose inner fields are not what handeye writes.
        raise RecordingError(f"recording {rec.path}: its session metadata is not in the form handeye writes "
                             f"({type(exc).__name__}: {exc}). Use a recording made by `handeye acquire`.") from None
    print(text)
    return 0


def _utc(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _duration(ns: int) -> str:
    s = max(0, int(round(ns / 1e9)))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h} h {m:02d} min {s:02d} s" if h else f"{m} min {s:02d} s"


def _table(rows: list[list[str]], indent: str = "  ") -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return [indent + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def _n(count: int, word: str) -> str:
    return f"{count} {word}" + ("" if count == 1 else "s")


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def summary(rec, limit: int | None = MAX_PROBLEMS) -> str:
    samples, events = rec.samples(load_images=False), rec.events
    lines = _head(rec, samples, events) + _robot_and_board(rec.meta) + _cameras(rec.meta)
    lines += _groups(rec, samples) + _detections(rec, samples, limit) + _events(events, limit)
    statics = rec.static_transforms
    if statics:
        lines.append("static transforms")
        for st in statics.values():
            t = st.T_parent_child[:3, 3]
            lines.append(f"  T_{st.parent}_{st.child}: translation [{', '.join(f'{v:.4f}' for v in t)}] m")
    warnings = rec.warnings
    shown = warning_lines(warnings, limit)
    lines.append(f"warnings ({len(warnings)}{', summarised; --all lists each' if len(shown) < len(warnings) else ''})")
    lines += ["  " + w for w in shown]
    return "\n".join(lines)


def _head(rec, samples, events) -> list[str]:
    """The file, its format, whether it is finished, its time span, software and cached detections."""
    from hybrid_handeye.recordings import detection_cache  # numpy: not at the parser's start-up

    meta = rec.meta
    size = rec.path.stat().st_size
    lines = [f"recording    {rec.path} ({size / 1e6:.1f} MB)" if size >= 100_000 else
             f"recording    {rec.path} ({size} bytes)"]
    lines.append(f"format       version {rec.format_version} (written by {rec.library})")
    if rec.damaged:
        lines.append(f"status       DAMAGED (corrupted after it was written; see the warnings); `handeye recover "
                     f"{rec.path} OUT` saves the readable part")
    elif rec.complete:
        lines.append("status       finished")
    else:
        lines.append(f"status       NOT finished (the writer stopped); `handeye recover {rec.path} OUT` writes a "
                     "finished copy")
    times = [s.host_time_ns for s in samples] + [e.host_time_ns for e in events]
    if times:
        t0, t1 = min(times), max(times)
        lines.append(f"time span    {_utc(t0)} .. {_utc(t1)} ({_duration(t1 - t0)})")
    else:
        lines.append(f"time span    started {_utc(meta.start_time_ns)}, nothing recorded")
    lines.append(f"software     hybrid-handeye {meta.software_version}")
    lines.append(f"detections   cached: {detection_cache.describe(rec.path)}")
    return lines


def _robot_and_board(meta) -> list[str]:
    robot = meta.robot or {}
    rparts = [str(robot.get("model", "unknown model"))]
    if robot.get("controller_version"):
        rparts.append(f"controller {robot['controller_version']}")
    if robot.get("serial"):
        rparts.append(f"serial {robot['serial']}")
    if robot.get("tcp_offset") is not None:
        rparts.append("TCP offset [" + ", ".join(f"{float(v):.4g}" for v in robot["tcp_offset"]) + "] (m, rad)")
    b = meta.board or {}
    board = f"{b.get('type', '?')} {'x'.join(str(v) for v in b.get('squares', []))} squares"
    if b.get("square_length_m"):
        board += f", square {1000 * float(b['square_length_m']):.1f} mm"
    if b.get("type") == "charuco":
        board += f", marker {1000 * float(b.get('marker_length_m', 0)):.1f} mm, {b.get('dictionary')}"
        if b.get("legacy_pattern"):
            board += ", legacy pattern"
    return ["robot        " + ", ".join(rparts), "board        " + board]


def _cameras(meta) -> list[str]:
    cam_rows = [["camera", "mount", "device", "size", "intrinsics"]]
    for name, c in meta.cameras.items():
        intr = (c or {}).get("intrinsics") or {}
        size = "x".join(str(v) for v in intr.get("size", [])) or "-"
        kind = f"fx {float(intr['K'][0][0]):.1f}, {len(intr.get('dist', []))} dist" if intr.get("K") else "none"
        cam_rows.append([name, str(c.get("mount", "?")), str(c.get("device_id", "-")), size, kind])
    return ["cameras", *_table(cam_rows)]


def _groups(rec, samples) -> list[str]:
    from hybrid_handeye.recordings.model import group_number

    groups = rec.groups()
    lines = [f"samples      {len(samples)} in {_n(len(groups), 'group')}"]
    if groups:
        by_index = {s.index: s for s in samples}
        rows = [["group", "samples"] + [f"{c} ok/rejected/missing" for c in rec.cameras]]
        for g, idx in groups.items():
            row = [str(group_number(g)), str(len(idx))]
            for c in rec.cameras:
                views = [by_index[i].views.get(c) for i in idx]
                ok = sum(1 for v in views if v is not None and v.accepted)
                bad = sum(1 for v in views if v is not None and not v.accepted)
                row.append(f"{ok}/{bad}/{len(views) - ok - bad}")
            rows.append(row)
        lines += _table(rows)
    return lines


def _detections(rec, samples, limit: int | None) -> list[str]:
    """Per camera its views and their detections, then each missing or rejected view."""
    from hybrid_handeye.recordings.model import group_number

    lines = ["detections per camera"]
    rows = [["camera", "views", "accepted", "rejected", "missing", "mean corners", "mean rms px"]]
    problems = []
    for c in rec.cameras:
        views = [s.views.get(c) for s in samples]
        present = [v for v in views if v is not None]
        acc = [v for v in present if v.accepted]
        counts = [v.detection.count for v in present if v.detection is not None]
        rms = [v.reprojection_rms_px for v in acc if v.reprojection_rms_px is not None]
        rows.append([c, str(len(present)), str(len(acc)), str(len(present) - len(acc)),
                     str(len(views) - len(present)),
                     _fmt(sum(counts) / len(counts) if counts else None, ".1f"),
                     _fmt(sum(rms) / len(rms) if rms else None, ".3f")])
    lines += _table(rows)
    for s in samples:
        for c in rec.cameras:
            v = s.views.get(c)
            if v is None:
                problems.append(f"sample {s.index} (group {group_number(s.group)}) {c}: missing (no view recorded)")
            elif not v.accepted:
                n = 0 if v.detection is None else v.detection.count
                problems.append(f"sample {s.index} (group {group_number(s.group)}) {c}: rejected "
                                f"({v.reject_reason or 'no reason given'}), {n} corners")
    lines.append(f"missing or rejected views ({len(problems)})")
    lines += ["  " + p for p in problems[:limit]]
    if limit is not None and len(problems) > limit:
        lines.append(f"  ... {len(problems) - limit} more (use --all)")
    return lines


def _events(events, limit: int | None) -> list[str]:
    from hybrid_handeye.recordings.model import group_number

    lines = [f"events ({len(events)})"]
    ev_rows = []
    for e in events[:limit]:
        group = "-" if e.group is None else f"group {group_number(e.group)}"
        ev_rows.append([_utc(e.host_time_ns)[11:19], e.kind, group, e.message])
    if ev_rows:
        lines += _table(ev_rows)
    if limit is not None and len(events) > limit:
        lines.append(f"  ... {len(events) - limit} more (use --all)")
    return lines


_DAMAGED = re.compile(r"the file is damaged in bytes (\d+)\.\.(\d+) of (\d+) \((.*?)\), but its end is intact")
_LOST = re.compile(r"sample ([\d, ]+) lost its views in the damaged bytes")
SHOWN_RANGES = 5
SUMMARISE_FROM = 3  # more damaged regions than this are summarised in one line


def warning_lines(warnings: list[str], limit: int | None = MAX_PROBLEMS) -> list[str]:
    """The reader's warnings for people: one summary of the damaged regions of a finished file
    (how many, the first byte ranges, the first error) instead of one long line each; the rest
    as they are, at most ``limit``. ``limit=None``: every warning in full."""
    if limit is None:
        return list(warnings)
    damaged = [m for m in map(_DAMAGED.match, warnings) if m]
    lost = [int(i) for m in map(_LOST.match, warnings) if m for i in m.group(1).split(",")]
    rest = [w for w in warnings if not _DAMAGED.match(w) and not _LOST.match(w)]
    out = []
    if len(damaged) > SUMMARISE_FROM:
        ranges = ", ".join(f"{m.group(1)}..{m.group(2)}" for m in damaged[:SHOWN_RANGES])
        more = f" and {len(damaged) - SHOWN_RANGES} more" if len(damaged) > SHOWN_RANGES else ""
        out.append(f"{len(damaged)} damaged regions in the {damaged[0].group(3)}-byte file were skipped (bytes "
                   f"{ranges}{more}; the first: {damaged[0].group(4)[:120]}). The writer finished the file and "
                   "it was corrupted later (disk, copy or transfer); the samples stored there are lost. Use "
                   "another copy if you have one; `handeye recover IN OUT` writes a copy without the damage.")
    else:
        rest = [w for w in warnings if not _LOST.match(w)]
    if lost:
        ids = ", ".join(map(str, lost[:10])) + (" ..." if len(lost) > 10 else "")
        out.append(f"{len(lost)} sample(s) lost views in the damaged bytes and were dropped: {ids}")
    out += rest[:limit]
    if len(rest) > limit:
        out.append(f"... {len(rest) - limit} more (use --all)")
    return out

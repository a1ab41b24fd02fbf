"""``handeye inspect BAG.mcap`` for a ROS 2 bag: topics, TF frames, cameras (image topics with
their frames and camera infos) and the still periods of the arm that ``handeye calibrate`` would
take samples from (with the UR driver's frame names, base and tool0). Reads no image data."""

from __future__ import annotations

from hybrid_handeye.recordings import rosbag
from hybrid_handeye.recordings.still import StillRule, pick_images, still_periods


def summary(path, base: str = "base", tool: str = "tool0") -> str:
    log = rosbag.read_log(path)
    span = (log.end_ns - log.start_ns) * 1e-9
    lines = [f"ROS 2 bag    {path} ({path.stat().st_size / 1e6:.1f} MB)", f"time span    {span:.1f} s", "topics"]
    lines += [f"  {t:<40} {typ:<34} {n}" for t, (typ, n) in sorted(log.topics.items())]
    lines.append(f"TF frames    {', '.join(log.tf.frames()) or 'none'}")
    lines.append("cameras")
    for topic in log.topics_of(*rosbag.IMAGE_TYPES):
        stamps = log.images.get(topic) or []
        frame = stamps[0].frame_id if stamps else "?"
        infos = [i for i in log.infos.values() if i.frame_id == frame]
        info = ("no camera info" if not infos else infos[0].problem or
                f"camera info {infos[0].topic} ({infos[0].intrinsics.size[0]}x{infos[0].intrinsics.size[1]})")
        lines.append(f"  {topic}: frame {frame}, {len(stamps)} images, {info}")
    lines += _still(log, base, tool)
    lines += [f"note         {n}" for n in log.notes]
    return "\n".join(lines)


def _still(log, base: str, tool: str) -> list[str]:
    tree = log.tf
    if not (tree.has_frame(base) and tree.has_frame(tool) and tree.connected(base, tool)):
        return [f"still        not judged: no TF from {base} to {tool} (handeye calibrate --base-frame, "
                "--tool-frame or --pose-topic)"]
    times = tree.stamps(base, tool)
    rule = StillRule()
    periods = still_periods(times, tree.lookup(base, tool, times), rule)
    sel = pick_images(periods, {t: [(s.stamp_ns, s) for s in v] for t, v in log.images.items()}, rule)
    longest = max((p.duration_s for p in periods), default=0.0)
    return [f"still        ({base} -> {tool}, {2 * rule.half_window_s:g} s around each exposure; longest "
            f"{longest:.2f} s)"] + [f"  {line}" for line in sel.lines()] + \
        ["  samples at  " + ", ".join(f"{(sel.periods[i].middle_ns - log.start_ns) * 1e-9:.1f}"
                                       for i in sel.usable[:30]) + (" ..." if len(sel.usable) > 30 else "") + " s"
         ] if sel.usable else []

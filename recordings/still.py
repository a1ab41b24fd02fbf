"""Where the arm stood still in a continuous log, and which image of each camera to take from
each still period: samples for a calibration out of a recording of everything (a ROS 2 bag).

A still period is a stretch of the arm's pose track (T_base_tool at each stamp) over which the
pose stays within ``StillRule.translation_mm`` / ``rotation_deg`` of its first pose, and, when
the log has joint velocities, no joint turns faster than ``joint_speed``. From each period at
least ``2 * half_window_s`` long, each camera gives the image nearest the period's middle whose
stamp has ``half_window_s`` of stillness on both sides; every other image is dropped, and why is
counted.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

MAX_TRACK_HZ = 250.0  # the pose track is thinned to this rate (stillness is judged over tenths of a second)


@dataclass(frozen=True)
class StillRule:
    half_window_s: float = 0.25  # stillness needed before and after an exposure
    translation_mm: float = 0.3
    rotation_deg: float = 0.03
    joint_speed: float = 0.005  # rad/s, when the log has joint velocities


@dataclass(frozen=True)
class StillPeriod:
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def middle_ns(self) -> int:
        return (self.start_ns + self.end_ns) // 2


@dataclass(frozen=True)
class Pick:
    period: int  # index into Selection.periods
    key: str  # the camera (or topic) the stamp belongs to
    stamp_ns: int
    item: object = None  # what the caller passed with the stamp (e.g. a rosbag.ImageStamp)


@dataclass(frozen=True)
class Selection:
    periods: list[StillPeriod]  # every still period, long enough or not
    usable: list[int]  # the periods at least 2 * half_window_s long
    picks: list[Pick]
    dropped: dict[str, int] = field(default_factory=dict)  # reason -> images

    def lines(self) -> list[str]:
        kept = Counter(p.key for p in self.picks)
        out = [f"{len(self.periods)} still period(s) of the arm, {len(self.usable)} long enough; kept "
               + (", ".join(f"{n} image(s) of {k}" for k, n in sorted(kept.items())) or "no image")]
        out += [f"dropped {n} image(s): {why}" for why, n in self.dropped.items() if n]
        return out


def still_periods(times_ns: np.ndarray, T: np.ndarray, rule: StillRule, joint_times_ns: np.ndarray | None = None,
                  joint_speeds: np.ndarray | None = None) -> list[StillPeriod]:
    """The still periods of a pose track (``times_ns`` (N,) sorted, ``T`` (N, 4, 4); NaN poses
    break periods). ``joint_speeds`` (M,): the largest joint speed at ``joint_times_ns``."""
    times_ns, T = _thinned(np.asarray(times_ns, np.int64), np.asarray(T, float))
    if len(times_ns) == 0:
        return []
    moving = ~np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    if joint_speeds is not None and len(joint_speeds) and np.any(np.isfinite(joint_speeds)):
        speed = np.interp(times_ns.astype(float), np.asarray(joint_times_ns, float),
                          np.nan_to_num(np.asarray(joint_speeds, float), nan=0.0))
        moving |= speed > rule.joint_speed
    pos = (T[:, :3, 3] * 1e3).tolist()
    rot = T[:, :3, :3]
    cos_tol = float(np.cos(np.radians(rule.rotation_deg)))
    tol2 = rule.translation_mm ** 2
    periods, anchor = [], None
    for i in range(len(times_ns)):
        if moving[i]:
            if anchor is not None:
                periods.append(StillPeriod(int(times_ns[anchor]), int(times_ns[i - 1])))
            anchor = None
            continue
        if anchor is None:
            anchor = i
            continue
        d = (pos[i][0] - pos[anchor][0]) ** 2 + (pos[i][1] - pos[anchor][1]) ** 2 + (pos[i][2] - pos[anchor][2]) ** 2
        # cos of the angle between the two rotations: (trace(Ra^T Ri) - 1) / 2
        c = (float(np.sum(rot[anchor] * rot[i])) - 1.0) / 2.0
        if d > tol2 or c < cos_tol:
            periods.append(StillPeriod(int(times_ns[anchor]), int(times_ns[i - 1])))
            anchor = i
    if anchor is not None:
        periods.append(StillPeriod(int(times_ns[anchor]), int(times_ns[-1])))
    return [p for p in periods if p.end_ns > p.start_ns]


def _thinned(times_ns: np.ndarray, T: np.ndarray):
    if len(times_ns) < 3:
        return times_ns, T
    span = (times_ns[-1] - times_ns[0]) * 1e-9
    step = int(len(times_ns) / max(span * MAX_TRACK_HZ, 1.0))
    return (times_ns[::step], T[::step]) if step > 1 else (times_ns, T)


def pick_images(periods: list[StillPeriod], stamps: dict[str, list[tuple[int, object]]],
                rule: StillRule) -> Selection:
    """One image per usable period per key (``stamps``: key -> [(stamp_ns, item)]), the one
    nearest the period's middle with ``rule.half_window_s`` of stillness on both sides."""
    w = int(rule.half_window_s * 1e9)
    usable = [i for i, p in enumerate(periods) if p.end_ns - p.start_ns >= 2 * w]
    starts = np.asarray([p.start_ns for p in periods], np.int64)
    ends = np.asarray([p.end_ns for p in periods], np.int64)
    picks: list[Pick] = []
    dropped = Counter()
    for key, items in stamps.items():
        best: dict[int, tuple[int, int, object]] = {}  # period -> (distance to the middle, stamp, item)
        for stamp, item in items:
            i = int(np.searchsorted(starts, stamp, side="right")) - 1
            if i < 0 or stamp > ends[i]:
                dropped["taken while the arm moved"] += 1
                continue
            if ends[i] - starts[i] < 2 * w:
                dropped[f"in a still period shorter than {2 * rule.half_window_s:g} s"] += 1
                continue
            if stamp - starts[i] < w or ends[i] - stamp < w:
                dropped[f"within {rule.half_window_s:g} s of the arm moving"] += 1
                continue
            d = abs(stamp - periods[i].middle_ns)
            if i in best:
                dropped["another image of the same still period is nearer its middle"] += 1
                if d >= best[i][0]:
                    continue
            best[i] = (d, stamp, item)
        picks += [Pick(i, key, s, it) for i, (_, s, it) in sorted(best.items())]
    picks.sort(key=lambda p: (p.period, p.key))
    return Selection(periods=periods, usable=usable, picks=picks, dropped=dict(dropped))

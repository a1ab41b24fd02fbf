"""A ROS 2 bag (rosbag2 MCAP) as calibration input: the same :class:`calibrate.dataset.Dataset`
a recording or a capture folder gives, so the solve is unchanged (docs/ROS2.md).

The board comes from the rig file (``--rig``); the cameras from the bag's image topics (named
after their frames, ``<name>_camera_optical_frame``, or the rig's ``cameras.<name>.topic``), their
intrinsics from CameraInfo; the arm's pose T_base_tool from TF (or a PoseStamped topic); a
camera whose frame moves with the arm in the TF tree is on the wrist, one that does not is
fixed. Samples are the images taken where the arm stood still (recordings.still); groups (board
poses) end where the board moved: a fixed camera's board pose jumps, or the wrist views stop
agreeing with the arm's motion (the rotation angle and the screw translation of AX = XB), or at
the user's ``--new-group-at`` marks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bag_options import BagOptions
from hybrid_handeye.calibrate.dataset import CHUNK, Dataset, LoadOptions, View, _ticker, intrinsics_warnings
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.recordings import rosbag
from hybrid_handeye.recordings.rig import BagRig, CameraSpec, load_bag_rig
from hybrid_handeye.recordings.still import Selection, StillRule, pick_images, still_periods

LEVER_M = 1.0  # a wrist camera is within this of the tool frame's origin (the AX = XB distance test)
FRAME_SUFFIXES = ("_camera_optical_frame", "_optical_frame", "_camera_frame", "_camera_link", "_frame", "_link")


@dataclass(frozen=True)
class BagCameraSource:
    """One camera of the bag: its image topic, frame, mount and intrinsics."""

    name: str
    topic: str
    frame: str
    spec: CameraSpec


@dataclass(frozen=True)
class ArmTrack:
    """The arm's pose over the bag: ``T_base_tool`` (N, 4, 4) at ``times_ns`` and how it was read."""

    times_ns: np.ndarray
    T: np.ndarray
    source: str  # "TF base -> tool0" or "topic /pose"
    lookup: object  # (times_ns) -> (N, 4, 4)


def load_bag(path, options: LoadOptions | None = None, progress=None) -> Dataset:
    """The dataset of the ROS 2 bag at ``path`` (its .mcap file or folder)."""
    opts = options or LoadOptions()
    bag = opts.bag
    file = rosbag.bag_file(path)
    where = f"bag {path}"
    if not bag.rig:
        raise CalibrationInputError(f"{where}: a ROS 2 bag does not know the calibration board; give the rig file "
                                    "with --rig RIG.yaml (its board section alone is enough; docs/ROS2.md).")
    rig = load_bag_rig(bag.rig)
    _say(progress, f"reading {file} (TF, joint states, camera infos, image stamps)")
    log = rosbag.read_log(file, [c.topic for c in rig.cameras.values()] or None)
    cams = bag_cameras(log, rig, bag, where)
    arm = arm_track(log, bag, where)
    _mounts(cams, log, bag, rig, where)
    rule = StillRule(half_window_s=bag.still_time_s / 2, translation_mm=bag.still_mm, rotation_deg=bag.still_deg)
    speeds = None
    if log.joints is not None and np.any(np.isfinite(log.joints.velocities)):
        speeds = np.nanmax(np.abs(log.joints.velocities), axis=1)
    periods = still_periods(arm.times_ns, arm.T, rule, log.joints.times_ns if log.joints else None, speeds)
    stamps = {c.name: [(s.stamp_ns, s) for s in log.images.get(c.topic, [])] for c in cams.values()}
    sel = pick_images(periods, stamps, rule)
    if not sel.usable:
        longest = max((p.duration_s for p in periods), default=0.0)
        raise CalibrationInputError(
            f"{where}: the arm never stood still for {bag.still_time_s:g} s ({arm.source}: {len(periods)} still "
            f"period(s), the longest {longest:.2f} s), so no image can be taken as a sample. Stop the arm for about "
            "a second at each pose while recording, or lower --still-time if it settles faster.")
    if not sel.picks:
        raise CalibrationInputError(f"{where}: none of the cameras ({', '.join(cams)}) has an image inside the arm's "
                                    f"{len(sel.usable)} still period(s); record the image topics while the arm stands "
                                    "still.")
    for line in sel.lines():
        _say(progress, line)
    return _dataset(file, log, rig, cams, arm, sel, opts, progress)


def _say(progress, text: str) -> None:
    if progress is not None:
        progress.line(text)


# ---------------------------------------------------------------------------------------------- cameras
def bag_cameras(log, rig: BagRig, bag: BagOptions, where: str) -> dict[str, BagCameraSource]:
    """The cameras of the bag: the rig's ``cameras.<name>.topic`` or else every image topic."""
    found = log.topics_of(*rosbag.IMAGE_TYPES)
    if rig.cameras:
        topics = {}
        for name, c in rig.cameras.items():
            if c.topic not in found:
                raise CalibrationInputError(f"{where}: camera '{name}' of {rig.path} names topic {c.topic}, which is "
                                            f"not an image topic of the bag (image topics: "
                                            f"{', '.join(found) or 'none'}).")
            topics[name] = c.topic
    else:
        if not found:
            raise CalibrationInputError(f"{where} has no sensor_msgs Image or CompressedImage topic (topics: "
                                        f"{', '.join(sorted(log.topics)) or 'none'}); record the cameras' images.")
        raw = set(found)
        found = [t for t in found if not (t.endswith("/compressed") and t[:-len("/compressed")] in raw)]
        topics = _names(log, found)
    out = {}
    for name, topic in topics.items():
        stamps = log.images.get(topic) or []
        frame = stamps[0].frame_id.lstrip("/") if stamps else ""
        intr = rig.intrinsics.get(name) or _info(log, topic, frame, rig.cameras.get(name), name, where)
        out[name] = BagCameraSource(name, topic, frame, CameraSpec(name=name, mount="fixed", driver="ros2",
                                                                   intrinsics=intr, raw={"topic": topic}))
    return out


def _names(log, topics: list[str]) -> dict[str, str]:
    names = {}
    for topic in topics:
        stamps = log.images.get(topic) or []
        name = _frame_name(stamps[0].frame_id) if stamps else ""
        names.setdefault(name or _topic_name(topic), []).append(topic)
    out = {}
    for name, ts in names.items():
        for t in ts:
            out[name if len(ts) == 1 else _topic_name(t)] = t
    return out


def _frame_name(frame: str) -> str:
    frame = frame.lstrip("/")
    for suffix in FRAME_SUFFIXES:
        if frame.endswith(suffix) and len(frame) > len(suffix):
            return frame[:-len(suffix)]
    return frame


def _topic_name(topic: str) -> str:
    parts = [p for p in topic.strip("/").split("/") if p not in ("compressed", "image_raw", "image", "image_rect",
                                                                  "color", "rgb", "mono")]
    return "_".join(parts) or topic.strip("/").replace("/", "_")


def _info(log, topic: str, frame: str, cam, name: str, where: str):
    base = topic[:-len("/compressed")] if topic.endswith("/compressed") else topic
    sibling = base.rsplit("/", 1)[0] + "/camera_info"
    choices = [cam.camera_info] if cam is not None and cam.camera_info else [sibling]
    info = next((log.infos[t] for t in choices if t in log.infos), None)
    if info is None and not (cam is not None and cam.camera_info):
        info = next((i for i in log.infos.values() if frame and i.frame_id.lstrip("/") == frame), None)
    if info is None:
        raise CalibrationInputError(
            f"{where}: no CameraInfo for camera '{name}' ({topic}; looked for {choices[0]}"
            f"{' or frame ' + frame if frame else ''}; camera info topics: {', '.join(sorted(log.infos)) or 'none'}). "
            f"Record its camera_info topic, or give cameras.{name}: {{topic: {topic}, camera_info: TOPIC}} or "
            "intrinsics in the rig file.")
    if info.intrinsics is None:
        raise CalibrationInputError(f"{where}: camera '{name}': {info.problem}.")
    return info.intrinsics


def _mounts(cams: dict[str, BagCameraSource], log, bag: BagOptions, rig: BagRig, where: str) -> None:
    """Each camera's mount: the rig's, else from the TF tree (a frame that moves with the arm is on the wrist)."""
    for name, cam in list(cams.items()):
        mount = rig.cameras[name].mount if name in rig.cameras else None
        if mount is None and cam.frame and log.tf.has_frame(cam.frame) and log.tf.has_frame(bag.base_frame) \
                and log.tf.connected(cam.frame, bag.base_frame):
            mount = "wrist" if log.tf.dynamic_edges(bag.base_frame, cam.frame) else "fixed"
        if mount is None:
            raise CalibrationInputError(
                f"{where}: camera '{name}' ({cam.topic}, frame '{cam.frame or '(none)'}'): the bag's TF tree does not "
                f"join that frame to '{bag.base_frame}', so whether it is on the wrist or fixed is not known (TF "
                f"frames found: {', '.join(log.tf.frames()) or 'none'}). Add cameras.{name}: {{topic: {cam.topic}, "
                "mount: wrist}} (or fixed) to the rig file.")
        cams[name] = BagCameraSource(name, cam.topic, cam.frame,
                                     CameraSpec(name=name, mount=mount, driver="ros2", intrinsics=cam.spec.intrinsics,
                                                raw={"topic": cam.topic, "frame": cam.frame}))


# ---------------------------------------------------------------------------------------------- the arm
def arm_track(log, bag: BagOptions, where: str) -> ArmTrack:
    """T_base_tool over the bag, from the pose topic if given, else from TF."""
    if bag.pose_topic:
        track = log.poses.get(bag.pose_topic)
        if track is None:
            poses = log.topics_of(rosbag.POSE_STAMPED)
            raise CalibrationInputError(f"{where}: --pose-topic {bag.pose_topic} is not a PoseStamped topic of the "
                                        f"bag (PoseStamped topics: {', '.join(poses) or 'none'}).")

        def nearest(times):
            i = np.clip(np.searchsorted(track.times_ns, np.atleast_1d(times)), 1, len(track.times_ns) - 1)
            left = np.abs(track.times_ns[i - 1] - times) <= np.abs(track.times_ns[i] - times)
            return track.T[np.where(left, i - 1, i)] if len(track.times_ns) > 1 else track.T[[0] * len(i)]

        return ArmTrack(track.times_ns, track.T, f"topic {bag.pose_topic}", nearest)
    tree = log.tf
    missing = [f for f in (bag.base_frame, bag.tool_frame) if not tree.has_frame(f)]
    if missing:
        raise CalibrationInputError(
            f"{where}: the TF tree has no frame {' and no frame '.join(repr(m) for m in missing)} (frames found: "
            f"{', '.join(tree.frames()) or 'none: /tf and /tf_static were not recorded'}). Name the arm's frames "
            "with --base-frame and --tool-frame, or give its pose topic with --pose-topic.")
    if not tree.connected(bag.base_frame, bag.tool_frame):
        raise CalibrationInputError(f"{where}: frames '{bag.base_frame}' and '{bag.tool_frame}' are in separate TF "
                                    f"trees (frames found: {', '.join(tree.frames())}); record /tf_static too.")
    times = tree.stamps(bag.base_frame, bag.tool_frame)
    if len(times) == 0:
        raise CalibrationInputError(f"{where}: the transform {bag.base_frame} -> {bag.tool_frame} never changes in "
                                    "the bag (only /tf_static joins them); record /tf while the arm moves.")

    def lookup(t):
        return tree.lookup(bag.base_frame, bag.tool_frame, t)

    return ArmTrack(times, lookup(times), f"TF {bag.base_frame} -> {bag.tool_frame}", lookup)


# ---------------------------------------------------------------------------------------------- samples
def _dataset(file: Path, log, rig: BagRig, cams, arm: ArmTrack, sel: Selection, opts: LoadOptions,
             progress) -> Dataset:
    from hybrid_handeye.calibrate.detect import BoardDetector, detect_views, detection_warnings

    periods = sorted({p.period for p in sel.picks})
    index = {p: s for s, p in enumerate(periods)}  # sample number: the still periods in time order
    mids = np.asarray([sel.periods[p].middle_ns for p in periods], np.int64)
    A = arm.lookup(mids)
    warnings: list[str] = []
    topics = {c.topic: c.name for c in cams.values()}
    picks = {(p.item.topic, p.item.log_time_ns): p for p in sel.picks}
    dets: dict[tuple[str, int], object] = {}
    where = f"bag {file}"
    pending: list = []
    undecodable = []
    detected = []
    tick = _ticker(progress, len(picks))

    def flush():
        if pending:
            found = detect_views([p[1] for p in pending], rig.board, dict(opts.detector_params), workers=opts.workers,
                                 on_done=tick)
            detected.extend(found)
            dets.update({key: d for (key, _), d in zip(pending, found)})
            pending.clear()

    for topic, t, msg, typ in rosbag.read_images(file, list(picks)):
        pick = picks[(topic, t)]
        name = topics[topic]
        img = rosbag.to_gray(msg, typ)
        if img is None:
            undecodable.append(f"{name} at {(pick.stamp_ns - log.start_ns) * 1e-9:.2f} s")
            continue
        w, h = cams[name].spec.intrinsics.size
        if (img.shape[1], img.shape[0]) != (w, h):
            raise CalibrationInputError(f"{where}: the images of camera '{name}' ({topic}) are {img.shape[1]}x"
                                        f"{img.shape[0]} pixels but its intrinsics are for {w}x{h}; record the camera "
                                        "info of these images, or fix cameras.{name}.intrinsics in the rig file.")
        pending.append(((name, index[pick.period]), img))
        if len(pending) >= CHUNK:
            flush()
    flush()
    if undecodable:
        warnings.append(f"{len(undecodable)} image(s) of {where} cannot be decoded and were left out: "
                        + ", ".join(undecodable[:10]))
    min_corners = opts.min_corners
    seen = {k: d for k, d in dets.items() if d is not None and d.count >= min_corners}
    if not seen:
        raise CalibrationInputError(f"{where}: the board of {rig.path} was not found (with >= {min_corners} corners) "
                                    f"in any of the {len(dets)} images taken where the arm stood still. Check the "
                                    "board section (type, squares, dictionary) against the printed board.")
    groups, split_lines = split_groups(seen, A, mids, cams, rig, log.start_ns, opts.bag)
    for line in split_lines:
        _say(progress, line)
    samples = {s: (groups[s], A[s]) for s in range(len(periods))}
    views = [View(cam, groups[s], s, A[s], np.asarray(d.corner_ids, int).reshape(-1),
                  np.asarray(d.corners_px, float).reshape(-1, 2), detector=d.detector)
             for (cam, s), d in sorted(seen.items(), key=lambda kv: (kv[0][1], kv[0][0]))]
    detector = BoardDetector(rig.board, dict(opts.detector_params))
    warnings += detection_warnings(detected, detector, where)
    warnings += intrinsics_warnings({n: c.spec for n, c in cams.items()}, where)
    not_seen = {c: len(samples) - sum(1 for v in views if v.camera == c) for c in cams}
    refs = {(topics[p.item.topic], index[p.period]): (p.item.topic, p.item.log_time_ns) for p in sel.picks}
    return Dataset(board=rig.board, cameras={n: c.spec for n, c in cams.items()}, views=views, samples=samples,
                   source=str(file), not_seen=not_seen, warnings=warnings, image_loader=_loader(file, refs),
                   primary_detector=detector.primary, joints=_joints(log, mids),
                   robot={"model": str(rig.robot.get("model") or ""), "tcp_offset": rig.robot.get("tcp_offset"),
                          "rig": dict(rig.robot)})


def _joints(log, times_ns: np.ndarray) -> dict[int, np.ndarray]:
    jt = log.joints
    if jt is None or len(jt.times_ns) < 2:
        return {}
    q = np.stack([np.interp(times_ns.astype(float), jt.times_ns.astype(float), jt.positions[:, k])
                  for k in range(6)], axis=1)
    return {s: q[s] for s in range(len(times_ns))}


def _loader(file: Path, refs: dict):
    def load(view: View):
        ref = refs.get((view.camera, view.sample))
        if ref is None:
            return None
        for _, _, msg, typ in rosbag.read_images(file, [ref]):
            return rosbag.to_gray(msg, typ)
        return None

    return load


# ---------------------------------------------------------------------------------------------- groups
def split_groups(seen: dict, A: np.ndarray, mids: np.ndarray, cams, rig: BagRig, start_ns: int,
                 bag: BagOptions) -> tuple[list[int], list[str]]:
    """A group number per sample (in time order): a new group at each user mark and wherever the
    board moved between two samples; and what was found, as lines."""
    from hybrid_handeye.calibrate.detect import estimate_pose

    B: dict[tuple[str, int], np.ndarray] = {}
    for (cam, s), det in seen.items():
        intr = cams[cam].spec.intrinsics
        est = estimate_pose(det, rig.board, intr.K, intr.dist)
        if est is not None:
            B[(cam, s)] = est[0]
    wrist = [n for n, c in cams.items() if c.spec.mount == "wrist"]
    fixed = [n for n, c in cams.items() if c.spec.mount == "fixed"] if wrist else []  # fixed only: board on the tool
    marks = sorted(start_ns + int(m * 1e9) for m in bag.new_group_at_s)
    groups, g, lines = [0], 0, []
    for s in range(1, len(mids)):
        why = ""
        if any(mids[s - 1] < m <= mids[s] for m in marks):
            why = "--new-group-at"
        else:
            why = _moved(s, A, B, wrist, fixed, bag)
        if why:
            g += 1
            lines.append(f"group {g + 1} starts at {(mids[s] - start_ns) * 1e-9:.1f} s: {why}")
        groups.append(g)
    lines.insert(0, f"{len(mids)} sample(s) in {g + 1} group(s) (board poses)")
    return groups, lines


def _moved(s: int, A, B, wrist, fixed, bag: BagOptions) -> str:
    for cam in fixed:
        if (cam, s) in B and (cam, s - 1) in B:
            rot, dist = tf.pose_error(B[(cam, s)], B[(cam, s - 1)])
            if dist * 1e3 > bag.board_moved_mm or np.degrees(rot) > bag.board_moved_deg:
                return f"camera '{cam}' sees the board {dist * 1e3:.1f} mm, {np.degrees(rot):.2f} deg away"
            return ""
    for cam in wrist:
        if (cam, s) in B and (cam, s - 1) in B:
            why = wrist_motion_disagrees(tf.inv_T(A[s - 1]) @ A[s], B[(cam, s - 1)] @ tf.inv_T(B[(cam, s)]), bag)
            return f"camera '{cam}' {why}" if why else ""
    return ""


def wrist_motion_disagrees(Ar: np.ndarray, Br: np.ndarray, bag: BagOptions) -> str:
    """Why the tool's motion ``Ar`` and a wrist camera's ``Br`` between two samples cannot be
    one motion seen from two frames on the same body (AX = XB: the same rotation angle, the same
    translation along the rotation axis, and for a small turn nearly the same distance), or ""
    (they can: the board stood still). The tolerances (``bag.wrist_motion_deg``, ``board_moved_*``)
    grow with the motion, and the axis's translation's with the axis's uncertainty (the arm's
    error over the turn: a turn of a degree or less has no axis to speak of)."""
    (aa, pa), (ab, pb) = _screw(Ar), _screw(Br)
    travel = max(np.linalg.norm(Ar[:3, 3]), np.linalg.norm(Br[:3, 3])) * 1e3
    d_ang = abs(np.degrees(aa - ab))
    ang_tol = bag.wrist_motion_deg + bag.board_moved_fraction * np.degrees(aa)
    axis_err = np.radians(bag.wrist_motion_deg) / max(aa, 1e-9)  # radians; large for a small turn
    pitch_tol = bag.board_moved_mm + (bag.board_moved_fraction + 2 * axis_err) * travel  # both axes off
    # |t| differs between the frames by at most 2 sin(angle / 2) |t_X|: the lever bound below
    dist_tol = bag.board_moved_mm + bag.board_moved_fraction * travel + 2 * np.sin(aa / 2) * LEVER_M * 1e3
    d_pitch = abs(pa - pb) * 1e3
    d_dist = abs(np.linalg.norm(Ar[:3, 3]) - np.linalg.norm(Br[:3, 3])) * 1e3
    if d_ang > ang_tol or d_pitch > pitch_tol or d_dist > dist_tol:
        return (f"moved {np.degrees(ab):.2f} deg, {np.linalg.norm(Br[:3, 3]) * 1e3:.1f} mm while the arm turned "
                f"{np.degrees(aa):.2f} deg, {np.linalg.norm(Ar[:3, 3]) * 1e3:.1f} mm (screw translations "
                f"{pb * 1e3:.1f} and {pa * 1e3:.1f} mm)")
    return ""


def _screw(T: np.ndarray) -> tuple[float, float]:
    """The rotation angle of ``T`` and its translation along the rotation axis."""
    w = tf.log_so3(T[:3, :3])
    ang = float(np.linalg.norm(w))
    return ang, float(T[:3, 3] @ (w / ang)) if ang > 1e-6 else float(np.linalg.norm(T[:3, 3]))

"""ROS 2 bags for the tests, written by ``rosbags`` (an independent writer) from a recording's
samples (images, arm poses, joints): the arm moves between the samples and stands still at
each, TF at ``tf_hz`` (a URDF-like tree: base_link -> base static, base_link -> tool0 moving,
rough camera frames in /tf_static), joint states with velocities, camera infos, and images at
a steady rate throughout, so the images taken while the arm moves show the previous pose's
view (stale: a tool taking them would be wrong). ``write_folder_bag`` does the same from a
capture folder (a real data set: its images at their original bytes, no joint states).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.rig import parse_rig

T0_NS = 1_750_000_000 * 1_000_000_000
UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint")
T_BASELINK_BASE = tf.make_T(tf.exp_so3(np.array([0.0, 0.0, np.pi])), np.zeros(3))  # the UR description's


@dataclass
class BagPlan:
    """What the bag holds and how the arm moves."""

    move_s: float = 1.0
    still_s: float = 1.0
    tf_hz: float = 100.0
    image_times: tuple = (0.4, 1.15, 1.5, 1.85)  # s into each move + still cycle (moving, moving, still ...)
    encodings: dict = field(default_factory=dict)  # camera -> mono8 | bgr8 | rgb8 | bayer_rggb8 | mono16 | png | jpeg
    pose: str = "tf"  # tf | pose_stamped | none
    camera_frames: bool = True  # the cameras' frames in /tf_static
    joint_states: bool = True
    distortion_model: str = "plumb_bob"
    samples: int | None = None  # the first N samples only


def recording_content(path):
    """(samples, intrinsics per camera, true camera poses) of a recording."""
    with open_recording(path) as rec:
        rig = parse_rig(rec.meta.rig_yaml)
        cams = {n: rec.meta.cameras[n]["intrinsics"] for n in rec.meta.cameras}
        samples = rec.samples(load_images=True)
    return samples, cams, {n: c.true_pose for n, c in rig.cameras.items()}, {n: c.mount for n, c in rig.cameras.items()}


def write_bag(out_dir: Path, recording, plan: BagPlan | None = None) -> Path:
    """The bag folder ``out_dir`` (rosbag2 MCAP storage) made from ``recording``; returns the .mcap file."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    plan = plan or BagPlan()
    samples, intr, true_poses, mounts = recording_content(recording)
    if plan.samples:
        samples = samples[:plan.samples]
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs = _Messages(ts)
    events: list[tuple[int, str, object]] = []
    rough = {n: true_poses[n] @ tf.make_T(tf.exp_so3(np.radians([1.5, -1.0, 2.0])), np.array([0.004, -0.003, 0.006]))
             for n in intr}
    static = [msgs.transform("base_link", "base", T0_NS, T_BASELINK_BASE)]
    if plan.camera_frames:
        for n in intr:
            parent = "tool0" if mounts[n] == "wrist" else "base_link"
            T = rough[n] if mounts[n] == "wrist" else T_BASELINK_BASE @ rough[n]
            static.append(msgs.transform(parent, f"{n}_camera_optical_frame", T0_NS, T))
    events.append((T0_NS, "/tf_static", msgs.tf(static)))
    cycle = plan.move_s + plan.still_s
    dt = 1.0 / plan.tf_hz
    for k, smp in enumerate(samples):
        prev = samples[k - 1]  # the first move comes from the last pose
        start = T0_NS + int(k * cycle * 1e9)
        for t in np.arange(0.0, cycle, dt):
            u = min(t / plan.move_s, 1.0)
            s = 0.5 - 0.5 * np.cos(np.pi * u)  # smooth start and stop
            A = _interp(prev.T_base_tcp, smp.T_base_tcp, s)
            q = prev.joints + (smp.joints - prev.joints) * s
            qd = (smp.joints - prev.joints) * (0.5 * np.pi * np.sin(np.pi * u) / plan.move_s) if u < 1 else 0 * q
            stamp = start + int(round(t * 1e9))
            if plan.pose == "tf":
                arm = msgs.transform("base_link", "tool0", stamp, T_BASELINK_BASE @ A)
                events.append((stamp, "/tf", msgs.tf([arm])))
            elif plan.pose == "pose_stamped":
                events.append((stamp, "/tcp_pose", msgs.pose("base", stamp, A)))
            if plan.joint_states:
                events.append((stamp, "/joint_states", msgs.joints(stamp, q, qd)))
        for n, c in intr.items():
            events.append((start + 1, f"/{n}/camera_info", msgs.info(n, start + 1, c, plan.distortion_model)))
            for t in plan.image_times:
                shown = prev if t < plan.move_s + 0.05 else smp  # while moving: the previous pose's view
                stamp = start + int(t * 1e9)
                enc = plan.encodings.get(n, "mono8")
                topic = f"/{n}/image_raw" + ("/compressed" if enc in ("png", "jpeg") else "")
                events.append((stamp + 5_000_000, topic, msgs.image(n, stamp, shown.views[n].image, enc)))
    out_dir = Path(out_dir)
    with Writer(out_dir, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for log_time, topic, msg in sorted(events, key=lambda e: e[0]):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=ts)
            w.write(conns[topic], log_time, ts.serialize_cdr(msg, msg.__msgtype__))
    return next(out_dir.glob("*.mcap"))


@dataclass
class FolderBagPlan:
    """How a capture folder becomes a bag (``write_folder_bag``)."""

    images: str = "both"  # compressed (the files' bytes) | raw (their pixels) | both
    tf_hz: float = 500.0  # the UR driver's rate
    image_hz: float = 0.0  # per camera, throughout (0: one image per still period, at its middle)
    move_s: float = 1.0
    still_s: float = 1.0
    repeat: int = 1  # go through the poses this many times (a longer bag)


def folder_content(folder: Path):
    """(rig, {sample: (group, T_base_tcp)}, {camera: {sample: image file}}) of a capture folder."""
    from hybrid_handeye.calibrate.dataset import IMAGE_EXTS
    from hybrid_handeye.calibrate.samples_csv import read_samples_csv
    from hybrid_handeye.recordings.rig import load_rig

    rig = load_rig(folder / "rig.yaml")
    samples = read_samples_csv(folder / "samples.csv").samples
    files = {}
    for cam in rig.cameras:
        sub = folder / "images" / cam
        files[cam] = {int(f.stem): f for f in sorted(sub.iterdir()) if f.suffix.lower() in IMAGE_EXTS
                      and f.stem.isdigit() and int(f.stem) in samples} if sub.is_dir() else {}
    return rig, samples, files


def _image_msg(ts, header, path: Path, kind: str):
    t = ts.types
    data = path.read_bytes()
    if kind == "compressed":
        fmt = "png" if path.suffix.lower() == ".png" else "jpeg" if path.suffix.lower() in (".jpg", ".jpeg") else "bmp"
        return t["sensor_msgs/msg/CompressedImage"](header=header, format=fmt, data=np.frombuffer(data, np.uint8))
    px = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if px.dtype != np.uint8:
        px = (px >> 8).astype(np.uint8) if px.dtype == np.uint16 else px.astype(np.uint8)
    c = 1 if px.ndim == 2 else px.shape[2]
    enc = {1: "mono8", 3: "bgr8", 4: "bgra8"}[c]
    h, w = px.shape[:2]
    return t["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding=enc, is_bigendian=0, step=w * c,
                                      data=np.frombuffer(np.ascontiguousarray(px).tobytes(), np.uint8))


def write_folder_bag(folder: Path, out_dir: Path, rough: dict, plan: FolderBagPlan) -> Path:
    """The bag folder ``out_dir`` made from the capture folder; returns its .mcap file. Written
    one move + still cycle at a time (a 2 GB bag never sits in memory)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    rig, samples, files = folder_content(folder)
    order = sorted(samples)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs = _Messages(ts)
    static = [msgs.transform("base_link", "base", T0_NS, T_BASELINK_BASE)]
    for n, c in rig.cameras.items():
        parent = "tool0" if c.mount == "wrist" else "base_link"
        T = rough[n] if c.mount == "wrist" else T_BASELINK_BASE @ rough[n]
        static.append(msgs.transform(parent, f"{n}_camera_optical_frame", T0_NS, T))
    intr = {n: {"K": c.intrinsics.K, "dist": c.intrinsics.dist, "size": c.intrinsics.size}
            for n, c in rig.cameras.items()}
    kinds = ("compressed", "raw") if plan.images == "both" else (plan.images,)
    cycle = plan.move_s + plan.still_s
    out_dir = Path(out_dir)
    with Writer(out_dir, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns: dict = {}

        def put(log_time, topic, msg):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=ts)
            w.write(conns[topic], log_time, ts.serialize_cdr(msg, msg.__msgtype__))

        put(T0_NS, "/tf_static", msgs.tf(static))
        k = 0
        for _ in range(plan.repeat):
            for i, s in enumerate(order):
                prev = samples[order[i - 1]][1]
                here = samples[s][1]
                start = T0_NS + int(k * cycle * 1e9)
                events = []
                for t in np.arange(0.0, cycle, 1.0 / plan.tf_hz):
                    u = min(t / plan.move_s, 1.0)
                    A = here if u >= 1.0 else _interp(prev, here, 0.5 - 0.5 * np.cos(np.pi * u))
                    stamp = start + int(round(t * 1e9))
                    events.append((stamp, "/tf", msgs.tf([msgs.transform("base_link", "tool0", stamp,
                                                                         T_BASELINK_BASE @ A)])))
                times = ([plan.move_s + plan.still_s / 2] if plan.image_hz <= 0
                         else np.arange(0.0, cycle, 1.0 / plan.image_hz) + 0.5 / plan.image_hz)
                for n in rig.cameras:
                    events.append((start + 1, f"/{n}/camera_info", msgs.info(n, start + 1, intr[n], _model(intr[n]))))
                    for t in times:
                        shown = s if t >= plan.move_s else order[i - 1]
                        if shown not in files[n]:
                            continue
                        stamp = start + int(round(t * 1e9))
                        header = msgs.header(stamp, f"{n}_camera_optical_frame")
                        for kind in kinds:
                            topic = f"/{n}/image_raw" + ("/compressed" if kind == "compressed" else "")
                            events.append((stamp + 5_000_000, topic, _image_msg(ts, header, files[n][shown], kind)))
                for log_time, topic, msg in sorted(events, key=lambda e: e[0]):
                    put(log_time, topic, msg)
                k += 1
    return next(out_dir.glob("*.mcap"))


def _model(intr: dict) -> str:
    return "rational_polynomial" if len(np.ravel(intr["dist"])) > 5 else "plumb_bob"


def _interp(T0, T1, s):
    R = T0[:3, :3] @ tf.exp_so3(s * tf.log_so3(T0[:3, :3].T @ T1[:3, :3]))
    return tf.make_T(R, T0[:3, 3] + s * (T1[:3, 3] - T0[:3, 3]))


def mosaic(bgr: np.ndarray, pattern: str) -> np.ndarray:
    """A colour image sampled through a Bayer filter (``pattern``: the 2x2 tile in ROS order, e.g. rggb)."""
    ch = {"b": 0, "g": 1, "r": 2}
    out = np.empty(bgr.shape[:2], bgr.dtype)
    for (dy, dx), c in zip(((0, 0), (0, 1), (1, 0), (1, 1)), pattern):
        out[dy::2, dx::2] = bgr[dy::2, dx::2, ch[c]]
    return out


class _Messages:
    def __init__(self, ts):
        self.t = ts.types

    def header(self, stamp: int, frame: str):
        return self.t["std_msgs/msg/Header"](stamp=self.t["builtin_interfaces/msg/Time"](
            sec=int(stamp // 1_000_000_000), nanosec=int(stamp % 1_000_000_000)), frame_id=frame)

    def transform(self, parent, child, stamp, T):
        q = tf.quat_from_matrix(T[:3, :3])
        g = self.t
        return g["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp, parent), child_frame_id=child,
            transform=g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](*T[:3, 3]),
                                                       rotation=g["geometry_msgs/msg/Quaternion"](*q)))

    def tf(self, transforms):
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def pose(self, frame, stamp, T):
        g = self.t
        q = tf.quat_from_matrix(T[:3, :3])
        return g["geometry_msgs/msg/PoseStamped"](header=self.header(stamp, frame), pose=g["geometry_msgs/msg/Pose"](
            position=g["geometry_msgs/msg/Point"](*T[:3, 3]), orientation=g["geometry_msgs/msg/Quaternion"](*q)))

    def joints(self, stamp, q, qd):
        return self.t["sensor_msgs/msg/JointState"](header=self.header(stamp, ""), name=list(UR_JOINTS),
                                                    position=np.asarray(q, float), velocity=np.asarray(qd, float),
                                                    effort=np.zeros(0))

    def info(self, cam, stamp, intr, model):
        K = np.asarray(intr["K"], float)
        d = np.asarray(intr["dist"], float)
        if model == "rational_polynomial":
            d = np.concatenate([d, np.zeros(8 - len(d))])
        P = np.hstack([K, np.zeros((3, 1))])
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=self.header(stamp, f"{cam}_camera_optical_frame"), height=int(intr["size"][1]),
            width=int(intr["size"][0]), distortion_model=model, d=d, k=K.ravel(), r=np.eye(3).ravel(), p=P.ravel(),
            binning_x=0, binning_y=0, roi=roi)

    def image(self, cam, stamp, png: bytes, enc: str):
        header = self.header(stamp, f"{cam}_camera_optical_frame")
        bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        if enc in ("png", "jpeg"):
            ok, data = cv2.imencode("." + ("jpg" if enc == "jpeg" else "png"), bgr)
            return self.t["sensor_msgs/msg/CompressedImage"](header=header, format=enc,
                                                             data=np.frombuffer(data.tobytes(), np.uint8))
        h, w = bgr.shape[:2]
        if enc == "mono8":
            px, step = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), w
        elif enc == "bgr8":
            px, step = bgr, 3 * w
        elif enc == "rgb8":
            px, step = bgr[:, :, ::-1], 3 * w
        elif enc.startswith("bayer_"):
            px, step = mosaic(bgr, enc[6:10]), w
        elif enc == "mono16":
            px, step = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype("<u2") * 16, 2 * w  # 12 bits used
        else:
            raise ValueError(enc)
        return self.t["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding=enc, is_bigendian=0,
                                               step=step, data=np.frombuffer(np.ascontiguousarray(px).tobytes(),
                                                                             np.uint8))

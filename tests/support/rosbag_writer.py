"""ROS 2 bags for the tests, written by ``rosbags`` (an independent writer) from a recording's
samples (images, arm poses, joints): the arm moves between the samples and stands still at
each, TF at ``tf_hz`` (a URDF-like tree: base_link -> base static, base_link -> tool0 moving,
rough camera frames in /tf_static), joint states with velocities, camera infos, and images at
a steady rate throughout, so the images taken while the arm moves show the previous pose's
view (stale: a tool taking them would be wrong).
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

"""ROS 2 bags (rosbag2, MCAP storage) as calibration input: one streaming pass reads what is
small (TF, joint states, pose topics, camera infos, each image's stamp), then only the chosen
images are read again, through the file's chunk index, and decoded.

Messages are decoded by ``rosbags``' CDR deserialiser (code it generates per message type), the
types read from the ``ros2msg`` schemas the bag carries (no message package is needed); the
``mcap`` package reads the records. A bag is a ``.mcap`` file whose MCAP profile is ``ros2`` or a bag
folder (``metadata.yaml`` beside one ``.mcap`` file).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hybrid_handeye.intrinsics import CameraIntrinsics
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.recordings.tf_tree import TfTree, pose_matrix

PROFILE = "ros2"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
IMAGE_TYPES = (IMAGE, COMPRESSED)
TF_TOPICS = ("/tf", "/tf_static")
UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint")
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}
_BAYER = {"rggb": "BG", "bggr": "RG", "gbrg": "GR", "grbg": "GB"}  # ROS order -> OpenCV's (older) names
_CHANNELS = {"mono8": 1, "8uc1": 1, "bgr8": 3, "rgb8": 3, "8uc3": 3, "bgra8": 4, "rgba8": 4, "8uc4": 4}
ENCODINGS = ("mono8", "mono16", "bgr8", "rgb8", "bgra8", "rgba8", "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8",
             "bayer_grbg8", "bayer_*16", "yuv422 (uyvy)", "yuv422_yuy2")


@dataclass(frozen=True)
class ImageStamp:
    topic: str
    log_time_ns: int  # when the bag received it (the key to read it again)
    stamp_ns: int  # header.stamp: the exposure
    frame_id: str


@dataclass(frozen=True)
class CameraInfo:
    topic: str
    frame_id: str
    intrinsics: CameraIntrinsics | None
    problem: str = ""  # why the intrinsics cannot be used (a model this tool does not take, binning, ...)


@dataclass(frozen=True)
class JointTrack:
    """``/joint_states`` in the UR driver's joint order: times (N,) ns, positions and velocities (N, 6)
    (velocities NaN where the messages carry none)."""

    times_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray


@dataclass(frozen=True)
class PoseTrack:
    """A ``geometry_msgs/PoseStamped`` topic: times (N,) ns and ``T_frame_pose`` (N, 4, 4)."""

    topic: str
    frame_id: str
    times_ns: np.ndarray
    T: np.ndarray


@dataclass
class BagLog:
    """What one pass over a bag gathers (no image data)."""

    path: Path
    topics: dict[str, tuple[str, int]]  # topic -> (message type, count)
    tf: TfTree
    images: dict[str, list[ImageStamp]]
    infos: dict[str, CameraInfo]
    joints: JointTrack | None
    poses: dict[str, PoseTrack]
    start_ns: int
    end_ns: int
    notes: list[str] = field(default_factory=list)

    def topics_of(self, *types: str) -> list[str]:
        return sorted(t for t, (typ, _) in self.topics.items() if typ in types)


# ---------------------------------------------------------------------------------------------- files
def bag_file(path) -> Path | None:
    """The ``.mcap`` file of a ROS 2 bag at ``path`` (the file, or a bag folder), or None when
    ``path`` is not a ROS 2 bag."""
    p = Path(path)
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            return None
        files = sorted(f for f in p.iterdir() if f.suffix.lower() == ".mcap" and f.is_file())
        if len(files) != 1:
            raise RecordingError(f"bag folder {p} holds {len(files)} .mcap files; this tool reads a bag of one "
                                 "file. Give the .mcap file itself, or record without splitting (no "
                                 "--max-bag-size / --max-bag-duration).")
        p = files[0]
    if p.suffix.lower() != ".mcap" or not p.is_file():
        return None
    return p if _profile(p) == PROFILE else None


def _profile(path: Path) -> str | None:
    from mcap.records import Header
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as f:
            header = next(StreamReader(f).records)
    except Exception:  # not MCAP, or cut off: the recording reader says what is wrong
        return None
    return header.profile if isinstance(header, Header) else None


def _reader(f):
    from mcap.reader import NonSeekingReader, SeekingReader

    try:
        reader = SeekingReader(f)
        if reader.get_summary() is None:
            raise ValueError("no summary")
        return reader
    except Exception:  # no summary (the recorder was killed): one sequential pass still reads it
        f.seek(0)
        return NonSeekingReader(f)


# ---------------------------------------------------------------------------------------------- pass 1
def read_log(path, image_topics: Iterable[str] | None = None) -> BagLog:
    """One pass over the bag: TF, joint states, pose topics, camera infos and image stamps
    (``image_topics``: those to keep stamps of; None: every image topic)."""
    path = Path(path)
    wanted = None if image_topics is None else set(image_topics)
    tree, images, infos, poses = TfTree(), {}, {}, {}
    joints: list = []
    topics: dict[str, list] = {}
    start, end = None, None
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        try:  # record by record: the seeking reader, unordered, reads every chunk before the first message
            for schema, channel, message, msg in _messages(NonSeekingReader(f)):
                typ = schema.name if schema is not None else ""
                entry = topics.setdefault(channel.topic, [typ, 0])
                entry[1] += 1
                start = message.log_time if start is None else min(start, message.log_time)
                end = message.log_time if end is None else max(end, message.log_time)
                if msg is None:
                    continue
                if typ == TF_MESSAGE:
                    _add_tf(tree, msg, static=channel.topic.endswith("tf_static"))
                elif typ in IMAGE_TYPES and (wanted is None or channel.topic in wanted):
                    images.setdefault(channel.topic, []).append(
                        ImageStamp(channel.topic, int(message.log_time), _stamp(msg.header), msg.header.frame_id))
                elif typ == CAMERA_INFO and channel.topic not in infos:
                    infos[channel.topic] = camera_info(channel.topic, msg)
                elif typ == JOINT_STATE:
                    joints.append(msg)
                elif typ == POSE_STAMPED:
                    poses.setdefault(channel.topic, []).append(msg)
        except RecordingError:
            raise
        except Exception as exc:
            if start is None:
                raise RecordingError(f"bag {path} cannot be read ({type(exc).__name__}: {exc}). Check that it is "
                                     "a ROS 2 bag in MCAP storage (ros2 bag record -s mcap).") from None
            note = f"the bag ends early ({type(exc).__name__}); the messages before that point are used."
            return _log(path, topics, tree, images, infos, joints, poses, start, end, [note])
    if start is None:
        raise RecordingError(f"bag {path} holds no messages; record the camera, TF and joint state topics.")
    return _log(path, topics, tree, images, infos, joints, poses, start, end, [])


def _log(path, topics, tree, images, infos, joints, poses, start, end, notes) -> BagLog:
    return BagLog(path=path, topics={t: (v[0], v[1]) for t, v in topics.items()}, tf=tree, images=images,
                  infos=infos, joints=_joint_track(joints), poses={t: _pose_track(t, m) for t, m in poses.items()},
                  start_ns=int(start), end_ns=int(end), notes=notes)


_SMALL = {TF_MESSAGE, CAMERA_INFO, JOINT_STATE, POSE_STAMPED}


def _messages(reader, decoders: dict | None = None, **query) -> Iterator:
    """(schema, channel, message, decoded or None) for every message (``query``: the reader's
    topics, starting_at, ending_before); an image's data is a view of the record's bytes, its
    pixels are not decoded."""
    decoders = {} if decoders is None else decoders  # channel id -> its types, kept across calls
    for schema, channel, message in reader.iter_messages(log_time_order=False, **query):
        name = schema.name if schema is not None else ""
        if name not in _SMALL and name not in IMAGE_TYPES:
            yield schema, channel, message, None
            continue
        store = decoders.get(channel.id)
        if store is None:
            store = decoders[channel.id] = _types(schema, channel)
        yield schema, channel, message, store.deserialize_cdr(message.data, name)


def _types(schema, channel):
    """A rosbags type store holding the message type of ``schema`` (one per channel: two
    channels may carry different definitions of a type)."""
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

    if channel.message_encoding != "cdr" or schema.encoding != "ros2msg":
        raise RecordingError(f"topic {channel.topic}: its messages are encoded {channel.message_encoding!r} with a "
                             f"{schema.encoding!r} schema; a ROS 2 bag's are cdr with ros2msg schemas.")
    store = get_typestore(Stores.EMPTY)
    try:
        store.register(get_types_from_msg(schema.data.decode(), schema.name))
    except (TypesysError, UnicodeDecodeError) as exc:
        raise RecordingError(f"topic {channel.topic} ({schema.name}): its schema cannot be read ({exc}).") from None
    return store


def _stamp(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _add_tf(tree: TfTree, msg, static: bool) -> None:
    for t in msg.transforms:
        tr, q = t.transform.translation, t.transform.rotation
        tree.add(t.header.frame_id, t.child_frame_id, _stamp(t.header), (tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w),
                 static)


def _joint_track(msgs: list) -> JointTrack | None:
    rows_t, rows_q, rows_v = [], [], []
    for m in msgs:
        order = _ur_order(list(m.name))
        if order is None or len(m.position) < len(m.name):
            continue
        rows_t.append(_stamp(m.header))
        rows_q.append([m.position[i] for i in order])
        rows_v.append([m.velocity[i] for i in order] if len(m.velocity) == len(m.name) else [np.nan] * 6)
    if not rows_t:
        return None
    order = np.argsort(rows_t, kind="stable")
    return JointTrack(np.asarray(rows_t, np.int64)[order], np.asarray(rows_q, float)[order],
                      np.asarray(rows_v, float)[order])


def _ur_order(names: list[str]) -> list[int] | None:
    """Indices of the six UR joints in ``names`` (with or without a tf_prefix), or None."""
    out = []
    for joint in UR_JOINTS:
        hits = [i for i, n in enumerate(names) if n == joint or n.endswith("_" + joint) or n.endswith("/" + joint)]
        if len(hits) != 1:
            return None
        out.append(hits[0])
    return out


def _pose_track(topic: str, msgs: list) -> PoseTrack:
    times = np.asarray([_stamp(m.header) for m in msgs], np.int64)
    T = np.stack([pose_matrix((m.pose.position.x, m.pose.position.y, m.pose.position.z),
                              (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                               m.pose.orientation.w)) for m in msgs])
    order = np.argsort(times, kind="stable")
    return PoseTrack(topic, msgs[0].header.frame_id, times[order], T[order])


# ---------------------------------------------------------------------------------------------- camera info
def camera_info(topic: str, msg) -> CameraInfo:
    """A CameraInfo message as intrinsics (``problem`` says why when it cannot be used)."""
    model = (msg.distortion_model or "").strip().lower()
    D = [float(x) for x in msg.d]
    K = np.asarray([float(x) for x in msg.k], float).reshape(3, 3)
    where = f"camera info on {topic}"
    if model in ("equidistant", "fisheye", "kannala_brandt"):
        return CameraInfo(topic, msg.header.frame_id, None,
                          f"{where} uses the {model} (fisheye) lens model, which this tool does not calibrate "
                          "with; give the camera's intrinsics in the pinhole model with OpenCV's radial-tangential "
                          "distortion as cameras.<name>.intrinsics in the rig file")
    if model not in DISTORTION_MODELS and not (model == "" and not any(D)):
        return CameraInfo(topic, msg.header.frame_id, None,
                          f"{where} has the distortion model {msg.distortion_model!r}; this tool takes plumb_bob "
                          "or rational_polynomial (or give cameras.<name>.intrinsics in the rig file)")
    n = DISTORTION_MODELS.get(model, 5)
    D = (D + [0.0] * n)[:n] if len(D) <= n else D[:n]
    binned = max(int(msg.binning_x), 1) > 1 or max(int(msg.binning_y), 1) > 1
    roi = msg.roi
    cropped = int(roi.width) not in (0, int(msg.width)) or int(roi.height) not in (0, int(msg.height))
    if binned or cropped:
        return CameraInfo(topic, msg.header.frame_id, None,
                          f"{where} describes a binned or cropped image (binning {msg.binning_x}x{msg.binning_y}, "
                          f"roi {roi.width}x{roi.height}); record the full-resolution image, or give "
                          "cameras.<name>.intrinsics for the recorded images in the rig file")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or int(msg.width) <= 0:
        return CameraInfo(topic, msg.header.frame_id, None,
                          f"{where} is not calibrated (K is {K.ravel().tolist()}, size {msg.width}x{msg.height}); "
                          "calibrate the camera's intrinsics, or give cameras.<name>.intrinsics in the rig file")
    return CameraInfo(topic, msg.header.frame_id,
                      CameraIntrinsics(size=(int(msg.width), int(msg.height)), K=K, dist=np.asarray(D)))


# ---------------------------------------------------------------------------------------------- pass 2
def read_images(path, wanted: list[tuple[str, int]]) -> Iterator[tuple[str, int, object, str]]:
    """``(topic, log_time_ns, decoded message, type)`` of the images ``wanted`` as ``(topic,
    log_time_ns)``, in time order, read through the chunk index (only the chunks holding them)."""
    from mcap.reader import SeekingReader

    wanted = sorted(set(wanted), key=lambda w: (w[1], w[0]))
    with open(path, "rb") as f:
        reader = _reader(f)
        if isinstance(reader, SeekingReader):
            decoders: dict = {}
            for topic, t in wanted:
                one = {"topics": [topic], "starting_at": t, "ending_before": t + 1}
                for schema, _, _, msg in _messages(reader, decoders, **one):
                    if msg is not None:
                        yield topic, t, msg, schema.name
                        break
            return
        keys = set(wanted)
        for schema, channel, message, msg in _messages(reader):
            if (channel.topic, message.log_time) in keys and msg is not None:
                yield channel.topic, int(message.log_time), msg, schema.name


def to_gray(msg, typ: str) -> np.ndarray | None:
    """An Image or CompressedImage message as an 8-bit grey image; None when a compressed image
    cannot be decoded. Raises RecordingError for an encoding it does not take."""
    import cv2

    if typ == COMPRESSED:
        fmt = (msg.format or "").lower()
        if "compresseddepth" in fmt:
            raise RecordingError(f"compressed image format {msg.format!r} is a depth image; record the camera's "
                                 "intensity image (image_raw or image_raw/compressed).")
        return cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    enc = (msg.encoding or "").lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(msg.data, np.uint8)
    if data.size < h * step or step <= 0:
        raise RecordingError(f"an image ({enc}, {w}x{h}) holds {data.size} bytes, fewer than height x step "
                             f"({h} x {step}); the message is damaged.")
    rows = data[:h * step].reshape(h, step)
    if enc in _CHANNELS:
        c = _CHANNELS[enc]
        img = rows[:, :w * c].reshape(h, w, c) if c > 1 else rows[:, :w]
        code = {3: cv2.COLOR_RGB2GRAY if enc == "rgb8" else cv2.COLOR_BGR2GRAY,
                4: cv2.COLOR_RGBA2GRAY if enc == "rgba8" else cv2.COLOR_BGRA2GRAY}.get(c)
        return np.ascontiguousarray(img) if code is None else cv2.cvtColor(np.ascontiguousarray(img), code)
    if enc in ("yuv422", "uyvy", "yuv422_yuy2", "yuyv"):
        code = cv2.COLOR_YUV2GRAY_UYVY if enc in ("yuv422", "uyvy") else cv2.COLOR_YUV2GRAY_YUY2
        return cv2.cvtColor(np.ascontiguousarray(rows[:, :w * 2].reshape(h, w, 2)), code)
    if enc.startswith("bayer_") and enc[6:10] in _BAYER:
        bits = enc[10:]
        if bits == "8":
            raw = np.ascontiguousarray(rows[:, :w])
        elif bits == "16":
            raw = _to8(_words(rows, w, msg.is_bigendian))
        else:
            raw = None
        if raw is not None:
            return cv2.cvtColor(raw, getattr(cv2, f"COLOR_Bayer{_BAYER[enc[6:10]]}2GRAY"))
    if enc in ("mono16", "16uc1"):
        return _to8(_words(rows, w, msg.is_bigendian))
    raise RecordingError(f"image encoding {msg.encoding!r} is not one this tool reads ({', '.join(ENCODINGS)}, or "
                         "a CompressedImage in JPEG or PNG); republish the camera in one of them.")


def _words(rows: np.ndarray, w: int, big_endian) -> np.ndarray:
    return rows[:, :w * 2].copy().view(">u2" if big_endian else "<u2").astype(np.uint16)


def _to8(img: np.ndarray) -> np.ndarray:
    """16-bit intensities as 8 bits, scaled by the image's largest value (sensors fill 10-16 bits)."""
    top = int(img.max()) if img.size else 0
    return np.clip(img.astype(np.float32) * (255.0 / max(top, 1)), 0, 255).astype(np.uint8)

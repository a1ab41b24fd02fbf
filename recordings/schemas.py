"""The recording format's constants and JSON schemas (see recordings/README.md).

Our own messages (``handeye.*``) and the Foxglove well-known ones (``foxglove.*``) are JSON
encoded; each channel's schema is one of the JSON schemas below (schema encoding
``jsonschema``). Poses are stored as :func:`pose_to_dict` gives them: translation in metres,
rotation vector in radians (authoritative) and the same rotation as a quaternion (x, y, z, w).
"""

from __future__ import annotations

import json
import re

import numpy as np
from hybrid_handeye import transforms as tf

FORMAT_VERSION = 1  # bump when a reader of the previous version could misread a file
PROFILE = "handeye"  # MCAP header profile of every recording this package writes
LIBRARY_PREFIX = "hybrid-handeye"  # MCAP header library: "hybrid-handeye <sw>; recording format <N>"
SESSION_METADATA = "handeye.session"  # MCAP metadata record: {"format_version": "N", "session": JSON}

TOPIC_SAMPLE = "/handeye/sample"
TOPIC_EVENT = "/handeye/event"
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"


def camera_topic(camera: str, kind: str) -> str:
    """``/<camera>/<kind>`` with kind one of image, calibration, corners, view."""
    return f"/{camera}/{kind}"


def library_string(software_version: str, format_version: int | None = None) -> str:
    version = FORMAT_VERSION if format_version is None else format_version
    return f"{LIBRARY_PREFIX} {software_version}; recording format {version}"


def format_version_from_library(library: str) -> int | None:
    m = re.search(r"recording format (\d+)", library or "")
    return int(m.group(1)) if m else None


EVENT_KINDS = ("group_start", "group_end", "skip", "retry", "fault", "resume", "note", "static_transforms")
REJECT_REASONS = ("too_few_corners", "high_reprojection", "blur", "not_seen", "pnp_failed", "operator")

# --- value encodings -------------------------------------------------------------------------


def pose_to_dict(T: np.ndarray) -> dict:
    """A 4x4 rigid transform as {translation_m, rotation_vector, quaternion_xyzw} (transforms.log_so3
    and quat_from_matrix: a file's pose comes back to ~1e-15, a half turn included)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"a pose must be a finite 4x4 matrix, got shape {T.shape}")
    return {
        "translation_m": [float(v) for v in T[:3, 3]],
        "rotation_vector": [float(v) for v in tf.log_so3(T[:3, :3])],
        "quaternion_xyzw": [float(v) for v in tf.quat_from_matrix(T[:3, :3])],
    }


def pose_from_dict(d: dict) -> np.ndarray:
    """Inverse of :func:`pose_to_dict` (uses the rotation vector; the quaternion is a copy)."""
    T = np.eye(4)
    T[:3, :3] = tf.exp_so3(np.asarray(d["rotation_vector"], dtype=float))
    T[:3, 3] = np.asarray(d["translation_m"], dtype=float)
    return T


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, tuple | set):
        return list(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _finite(o):
    if isinstance(o, float | np.floating):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    return o


def dumps(obj) -> bytes:
    """Compact JSON (numpy values converted). NaN and infinity are not JSON: free-form values
    (event data, metadata extras) that hold them are stored as null."""
    try:
        text = json.dumps(obj, default=_json_default, allow_nan=False, separators=(",", ":"))
    except ValueError:
        text = json.dumps(_finite(obj), default=_json_default, allow_nan=False, separators=(",", ":"))
    return text.encode("utf-8")


# --- JSON schemas: building blocks -------------------------------------------------------------

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_NN_INT = {"type": "integer", "minimum": 0}


def _vec(n: int, item=None) -> dict:
    return {"type": "array", "items": item or _NUM, "minItems": n, "maxItems": n}


def _obj(properties: dict, required=None, title=None, description=None, additional=True) -> dict:
    d = {"type": "object", "properties": properties, "required": list(required or properties)}
    if title:
        d["title"] = title
    if description:
        d["description"] = description
    if not additional:
        d["additionalProperties"] = False
    return d


POSE = _obj(
    {"translation_m": _vec(3), "rotation_vector": _vec(3), "quaternion_xyzw": _vec(4)},
    description="rigid transform T_parent_child: metres; rotation vector (radians, authoritative) and "
                "the same rotation as a unit quaternion x, y, z, w",
)
_NULLABLE_POSE = {"oneOf": [{"type": "null"}, POSE]}

# --- our own messages -------------------------------------------------------------------------

SAMPLE_SCHEMA = _obj(
    {
        "group": _NN_INT,
        "index": _NN_INT,
        "T_base_tcp": POSE,
        "joints_rad": {"type": "array", "items": _NUM},
        "controller_time_s": _NUM,
        "host_time_ns": _NN_INT,
        "cameras": {"type": "array", "items": {"type": "string"}},
    },
    title="handeye.Sample",
    description="one arm pose; written after its camera views, so it commits the sample",
)

DETECTION = _obj(
    {
        "corner_ids": {"type": "array", "items": _INT},
        "corners_px": {"type": "array", "items": _vec(2)},
        "marker_ids": {"type": "array", "items": _INT},
    },
    description="board corners found in the image (pixel coordinates, OpenCV's convention: the centre "
                "of the top-left pixel is (0, 0))",
)

VIEW_SCHEMA = _obj(
    {
        "camera": {"type": "string"},
        "group": _NN_INT,
        "sample": _NN_INT,
        "host_time_ns": _NN_INT,
        "image_format": {"enum": ["png", "jpeg"]},
        "has_image": {"type": "boolean"},
        "detection": {"oneOf": [{"type": "null"}, DETECTION]},
        "T_cam_board": _NULLABLE_POSE,
        "reprojection_rms_px": {"oneOf": [{"type": "null"}, {"type": "number", "minimum": 0}]},
        "accepted": {"type": "boolean"},
        "reject_reason": {"oneOf": [{"type": "null"}, {"type": "string"}]},
    },
    title="handeye.CameraView",
    description="one camera's view of one sample; its image is the message just before it on "
                "/<camera>/image",
)

EVENT_SCHEMA = _obj(
    {
        "kind": {"type": "string", "pattern": "^[a-z_]+$"},
        "host_time_ns": _NN_INT,
        "group": {"oneOf": [{"type": "null"}, _NN_INT]},
        "message": {"type": "string"},
        "data": {"type": "object"},
    },
    title="handeye.Event",
    description="group_start | group_end | skip | retry | fault | resume | note | static_transforms",
)

SESSION_SCHEMA = _obj(
    {
        "format_version": {"type": "integer", "minimum": 1},
        "software_version": {"type": "string"},
        "rig_yaml": {"type": "string"},
        "board": {"type": "object"},
        "cameras": {"type": "object", "additionalProperties": {"type": "object"}},
        "robot": {"type": "object"},
        "start_time_ns": _NN_INT,
        "extra": {"type": "object"},
    },
    title="handeye.Session",
    description="the session metadata (stored in the MCAP metadata record 'handeye.session')",
)

# --- Foxglove well-known schemas (JSON encoding) ------------------------------------------------

TIME = _obj(
    {"sec": _NN_INT, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    title="time",
)
_BYTES = {"type": "string", "contentEncoding": "base64"}
COLOR = _obj({"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}, title="foxglove.Color")
POINT2 = _obj({"x": _NUM, "y": _NUM}, title="foxglove.Point2")
VECTOR3 = _obj({"x": _NUM, "y": _NUM, "z": _NUM}, title="foxglove.Vector3")
QUATERNION = _obj({"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}, title="foxglove.Quaternion")

COMPRESSED_IMAGE_SCHEMA = _obj(
    {"timestamp": TIME, "frame_id": {"type": "string"}, "data": _BYTES, "format": {"type": "string"}},
    title="foxglove.CompressedImage",
    description="A compressed image",
)

CAMERA_CALIBRATION_SCHEMA = _obj(
    {
        "timestamp": TIME,
        "frame_id": {"type": "string"},
        "width": _NN_INT,
        "height": _NN_INT,
        "distortion_model": {"type": "string"},
        "D": {"type": "array", "items": _NUM},
        "K": _vec(9),
        "R": _vec(9),
        "P": _vec(12),
    },
    title="foxglove.CameraCalibration",
    description="Camera calibration parameters",
)

FRAME_TRANSFORM_SCHEMA = _obj(
    {
        "timestamp": TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": VECTOR3,
        "rotation": QUATERNION,
    },
    title="foxglove.FrameTransform",
    description="A transform between two reference frames in 3D space",
)

POINTS_ANNOTATION = _obj(
    {
        "timestamp": TIME,
        "type": {"title": "foxglove.PointsAnnotationType", "enum": [0, 1, 2, 3, 4],
                 "description": "0 unknown, 1 points, 2 line loop, 3 line strip, 4 line list"},
        "points": {"type": "array", "items": POINT2},
        "outline_color": COLOR,
        "outline_colors": {"type": "array", "items": COLOR},
        "fill_color": COLOR,
        "thickness": {"type": "number", "minimum": 0},
    },
    title="foxglove.PointsAnnotation",
)
CIRCLE_ANNOTATION = _obj(
    {"timestamp": TIME, "position": POINT2, "diameter": _NUM, "thickness": _NUM,
     "fill_color": COLOR, "outline_color": COLOR},
    title="foxglove.CircleAnnotation",
)
TEXT_ANNOTATION = _obj(
    {"timestamp": TIME, "position": POINT2, "text": {"type": "string"}, "font_size": _NUM,
     "text_color": COLOR, "background_color": COLOR},
    title="foxglove.TextAnnotation",
)
IMAGE_ANNOTATIONS_SCHEMA = _obj(
    {
        "circles": {"type": "array", "items": CIRCLE_ANNOTATION},
        "points": {"type": "array", "items": POINTS_ANNOTATION},
        "texts": {"type": "array", "items": TEXT_ANNOTATION},
    },
    title="foxglove.ImageAnnotations",
    description="Array of annotations for a 2D image",
)

# schema name -> JSON schema, for every channel a recording can hold
SCHEMAS = {
    "handeye.Sample": SAMPLE_SCHEMA,
    "handeye.CameraView": VIEW_SCHEMA,
    "handeye.Event": EVENT_SCHEMA,
    "foxglove.CompressedImage": COMPRESSED_IMAGE_SCHEMA,
    "foxglove.CameraCalibration": CAMERA_CALIBRATION_SCHEMA,
    "foxglove.ImageAnnotations": IMAGE_ANNOTATIONS_SCHEMA,
    "foxglove.FrameTransform": FRAME_TRANSFORM_SCHEMA,
}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], sort_keys=True).encode("utf-8")

"""Each recording message kind's encode and decode, side by side (format: recordings/README.md).

The writer turns the typed records of :mod:`recordings.model` into JSON messages with the
``encode_*`` functions here and the reader turns them back with the matching ``decode_*``: a
field added to one is added to the other in the same place. Messages are plain dicts (the writer
serialises them with :func:`schemas.dumps`, the reader parses them with ``json.loads``); the
Foxglove-schema parts are built by :mod:`recordings.foxglove`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hybrid_handeye.recordings import foxglove, schemas
from hybrid_handeye.recordings.model import CameraView, Detection, Event, Sample, StaticTransform

IMAGE_FORMATS = ("png", "jpeg")


# --- image (foxglove.CompressedImage on /<camera>/image) -------------------------------------------

def encode_image(camera: str, time_ns: int, image: bytes, image_format: str) -> dict:
    return foxglove.compressed_image(camera, time_ns, image, image_format)


def decode_image(d: dict) -> bytes:
    return foxglove.image_bytes(d)


# --- view (handeye.CameraView on /<camera>/view, with its corners on /<camera>/corners) ------------

@dataclass(frozen=True)
class EncodedView:
    """One camera's messages of a sample, encoded before any is written."""

    camera: str
    time_ns: int
    image: bytes | None
    image_format: str | None
    view: dict
    corners: dict  # foxglove.ImageAnnotations


def _detection_message(det: Detection | None, where: str) -> dict | None:
    if det is None:
        return None
    ids = np.asarray(det.corner_ids, dtype=np.int64).ravel()
    px = np.asarray(det.corners_px, dtype=float).reshape(-1, 2)
    if len(ids) != len(px):
        raise ValueError(f"{where}: {len(ids)} corner ids but {len(px)} corners")
    if not np.all(np.isfinite(px)):
        raise ValueError(f"{where}: corner coordinates must be finite")
    return {"corner_ids": ids.tolist(), "corners_px": px.tolist(),
            "marker_ids": np.asarray(det.marker_ids, dtype=np.int64).ravel().tolist()}


def _detection_from(d: dict | None) -> Detection | None:
    if d is None:
        return None
    return Detection(corner_ids=np.asarray(d["corner_ids"], dtype=np.int64).reshape(-1),
                     corners_px=np.asarray(d["corners_px"], dtype=float).reshape(-1, 2),
                     marker_ids=np.asarray(d["marker_ids"], dtype=np.int64).reshape(-1))


def _finite_or_none(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def _corners_label(sample: Sample, n: int, rms: float | None, view: CameraView) -> str:
    label = f"sample {sample.index} group {sample.group}: {n} corners"
    if rms is not None:
        label += f", rms {rms:.2f} px"
    label += ", accepted" if view.accepted else f", rejected ({view.reject_reason or 'no reason given'})"
    return label


def encode_view(view: CameraView, sample: Sample, image: bytes | None, image_format: str | None,
                default_format: str) -> EncodedView:
    """``view`` of ``sample`` with its ``image`` already encoded (PNG/JPEG bytes or None);
    ``default_format`` is the one recorded when the image's format is not known."""
    cam, t = view.camera, int(view.host_time_ns)
    det_msg = _detection_message(view.detection, f"sample {sample.index} camera {cam}")
    rms = _finite_or_none(view.reprojection_rms_px)
    msg = {
        "camera": cam,
        "group": int(sample.group),
        "sample": int(sample.index),
        "host_time_ns": t,
        "image_format": image_format if image_format in IMAGE_FORMATS else default_format,
        "has_image": image is not None,
        "detection": det_msg,
        "T_cam_board": None if view.T_cam_board is None else schemas.pose_to_dict(view.T_cam_board),
        "reprojection_rms_px": rms,
        "accepted": bool(view.accepted),
        "reject_reason": view.reject_reason,
    }
    label = _corners_label(sample, 0 if det_msg is None else len(det_msg["corner_ids"]), rms, view)
    corners = foxglove.corner_annotations(t, det_msg["corners_px"] if det_msg else [], view.accepted, label)
    return EncodedView(cam, t, image, image_format, msg, corners)


def decode_view(d: dict, image: bytes | None) -> tuple[int, CameraView]:
    """``(the sample's index, the view)`` of a view message; ``image`` is the bytes of the image
    message that came before it (ignored when the view says it has none)."""
    view = CameraView(
        camera=d["camera"],
        host_time_ns=int(d["host_time_ns"]),
        image=image if d["has_image"] else None,
        image_format=d["image_format"],
        detection=_detection_from(d["detection"]),
        T_cam_board=None if d["T_cam_board"] is None else schemas.pose_from_dict(d["T_cam_board"]),
        reprojection_rms_px=d["reprojection_rms_px"],
        accepted=bool(d["accepted"]),
        reject_reason=d["reject_reason"],
    )
    return int(d["sample"]), view


# --- sample (handeye.Sample on /handeye/sample, committing its views) -------------------------------

def encode_sample(sample: Sample, cameras: list[str]) -> dict:
    """The sample record; ``cameras`` names the views written before it."""
    pose = schemas.pose_to_dict(sample.T_base_tcp)
    joints = [float(v) for v in np.asarray(sample.joints, dtype=float).ravel()]
    if not all(np.isfinite(joints)) or not np.isfinite(sample.controller_time_s):
        raise ValueError(f"sample {int(sample.index)}: joints and controller time must be finite")
    return {
        "group": int(sample.group),
        "index": int(sample.index),
        "T_base_tcp": pose,
        "joints_rad": joints,
        "controller_time_s": float(sample.controller_time_s),
        "host_time_ns": int(sample.host_time_ns),
        "cameras": list(cameras),
    }


def decode_sample(d: dict, views: dict[str, CameraView]) -> Sample:
    """The sample of a sample record, with its ``views`` (read before it, by camera)."""
    index = int(d["index"])
    missing = [c for c in d["cameras"] if c not in views]
    if missing:
        raise ValueError(f"sample {index} lists views of {', '.join(missing)} that are not in the file")
    return Sample(
        group=int(d["group"]),
        index=index,
        T_base_tcp=schemas.pose_from_dict(d["T_base_tcp"]),
        joints=np.asarray(d["joints_rad"], dtype=float),
        controller_time_s=float(d["controller_time_s"]),
        host_time_ns=int(d["host_time_ns"]),
        views={c: views[c] for c in d["cameras"]},
    )


# --- event (handeye.Event on /handeye/event) ---------------------------------------------------------

def encode_event(event: Event) -> dict:
    return {
        "kind": event.kind,
        "host_time_ns": int(event.host_time_ns),
        "group": None if event.group is None else int(event.group),
        "message": str(event.message),
        "data": dict(event.data or {}),
    }


def decode_event(d: dict) -> Event:
    return Event(kind=d["kind"], host_time_ns=int(d["host_time_ns"]), group=d["group"],
                 message=d["message"], data=d["data"])


# --- static transform (foxglove.FrameTransform on /tf_static; /tf carries the same kind) -------------

def encode_transform(parent: str, child: str, T: np.ndarray, time_ns: int) -> dict:
    return foxglove.frame_transform(parent, child, T, time_ns)


def decode_static_transform(d: dict) -> StaticTransform:
    return StaticTransform(parent=d["parent_frame_id"], child=d["child_frame_id"],
                           T_parent_child=foxglove.transform_matrix(d),
                           host_time_ns=foxglove.timestamp_ns(d["timestamp"]))


# --- written for viewers only (the reader skips them: the session metadata and the sample hold them) --

def encode_camera_calibration(camera: str, time_ns: int, intrinsics: dict) -> dict:
    """foxglove.CameraCalibration on /<camera>/calibration."""
    return foxglove.camera_calibration(camera, time_ns, intrinsics)

"""The session as a live Foxglove stream (``--foxglove PORT``), through Foxglove's own SDK
(``foxglove-sdk``: its WebSocket server), on the recording's channels and schemas, so Foxglove
or Lichtblick shows the cell while it is calibrated.

Channels (JSON encoding, the JSON schemas of :mod:`recordings.schemas`, as in a recording):

    /<camera>/image        foxglove.CompressedImage (JPEG; every capture)
    /<camera>/corners      foxglove.ImageAnnotations (the detected corners, green/red, a label)
    /<camera>/calibration  foxglove.CameraCalibration (sent again with every image, for late viewers)
    /tf                    foxglove.FrameTransform: base -> tcp (the robot), <camera> -> <camera>_board,
                           the live estimate (tcp -> <wrist camera>, base -> <fixed camera>) and the
                           planned TCP poses (base -> plan_<k>)
    /handeye/event         handeye.Event (skips, retries, faults, notes)

Images are encoded and sent from the stream's own thread; when the viewer is slower than the
session, older captures are dropped (the latest is always sent), so the session never waits.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence

import numpy as np
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.acquire.live.observer import SessionObserver
from hybrid_handeye.acquire.live.subprotocols import ProtocolFront
from hybrid_handeye.recordings import foxglove as fx
from hybrid_handeye.recordings import schemas

JPEG_QUALITY = 85
QUEUE = 2  # captures waiting to be sent; older ones are dropped


class FoxgloveStream(SessionObserver):
    """Starts the SDK's WebSocket server on ``host:port`` (0: any free port; :attr:`port`).

    ``cameras``: the rig's camera names, whose channels are made before the server starts. A
    channel made while a viewer is connected races the SDK (0.x): the viewer may subscribe before
    the server has registered the channel, is refused ("unknown channel") and never gets that
    topic; on two cores the first channel lost its viewer in about one run in seven."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1", name: str = "handeye acquire",
                 cameras: Sequence[str] = ()):
        try:
            import foxglove
        except ImportError:
            raise SessionError("--foxglove needs Foxglove's SDK: pip install foxglove-sdk") from None
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise SessionError(f"--foxglove takes a port number 0..65535 (0: any free port), got {port!r}.")
        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._channels: dict[str, object] = {}
        for cam in cameras:
            self._camera_channels(cam)
        try:  # the SDK's server on loopback, behind a front that answers both protocol names
            self.server = foxglove.start_server(name=name, host="127.0.0.1", port=0, context=self._ctx)
            self._front = ProtocolFront(host, port, ("127.0.0.1", int(self.server.port)))
        except Exception as exc:
            if getattr(self, "server", None) is not None:
                self.server.stop()
            raise SessionError(f"the Foxglove stream cannot listen on {host}:{port} ({exc}). Choose another port "
                               "with --foxglove PORT (0 picks a free one).") from None
        self.host, self.port = host, self._front.port
        self._cameras: dict[str, dict] = {}
        self._estimate: list[tuple[str, str, np.ndarray]] = []  # (parent, child, T) of the live estimate
        self._queue: deque = deque(maxlen=QUEUE)
        self._wake = threading.Condition()
        self._closed = False
        self.sent = 0  # captures sent (for tests and the benchmark)
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="handeye-foxglove", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def watched(self, topic: str) -> bool:
        """Whether a viewer is subscribed to ``topic`` (as the server has registered it: a message
        logged before then reaches no one)."""
        ch = self._channels.get(topic)
        return ch is not None and bool(ch.has_sinks())

    def _channel(self, topic: str, schema_name: str, **metadata):
        ch = self._channels.get(topic)
        if ch is None:
            schema = self._fg.Schema(name=schema_name, encoding="jsonschema", data=schemas.schema_bytes(schema_name))
            ch = self._fg.Channel(topic, schema=schema, message_encoding="json", context=self._ctx,
                                  metadata={k: str(v) for k, v in metadata.items()})
            self._channels[topic] = ch
        return ch

    def _camera_channels(self, name: str) -> None:
        for kind, schema in (("image", "foxglove.CompressedImage"), ("corners", "foxglove.ImageAnnotations"),
                             ("calibration", "foxglove.CameraCalibration")):
            self._channel(schemas.camera_topic(name, kind), schema, camera=name, kind=kind)
        self._channel(schemas.TOPIC_TF, "foxglove.FrameTransform")
        self._channel(schemas.TOPIC_EVENT, "handeye.Event")

    def _log(self, topic: str, schema_name: str, msg: dict, t: int, **metadata) -> None:
        self._channel(topic, schema_name, **metadata).base.log(schemas.dumps(msg), int(t))

    def _tf(self, parent: str, child: str, T, t: int) -> None:
        self._log(schemas.TOPIC_TF, "foxglove.FrameTransform", fx.frame_transform(parent, child, T, t), t)

    # ------------------------------------------------------------------ observer
    def started(self, rig, intrinsics, T_base_tcp_start):
        self._cameras = {n: dict(intrinsics[n], mount=c.mount, parent=c.parent) for n, c in rig.cameras.items()}
        for name in self._cameras:  # advertise every channel at once (made already if given to the constructor)
            self._camera_channels(name)
        self._tf("base", "tcp", T_base_tcp_start, time.time_ns())

    def planned(self, group, targets):
        t = time.time_ns()
        for k, T in enumerate(targets, 1):
            self._tf("base", f"plan_{k}", T, t)

    def captured(self, group, index, capture):
        views = {n: (v.image, v.detection, v.accepted, v.reject_reason, v.T_cam_board)
                 for n, v in capture.sample.views.items() if isinstance(v.image, np.ndarray)}
        with self._wake:
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append((int(group), int(index), capture.sample.T_base_tcp.copy(), views))
            self._wake.notify()

    def event(self, kind, group, message, data):
        t = time.time_ns()
        self._log(schemas.TOPIC_EVENT, "handeye.Event", {"kind": str(kind), "host_time_ns": t, "group": group,
                                                         "message": str(message), "data": dict(data or {})}, t)

    def estimated(self, estimates, groups_completed):
        out = []
        for e in estimates:
            if e.problem is None and e.X is not None:
                out += [("tcp", e.wrist, np.asarray(e.X, float)), ("base", e.fixed, np.asarray(e.Y, float))]
        self._estimate = out
        t = time.time_ns()
        for parent, child, T in out:
            self._tf(parent, child, T, t)

    # ------------------------------------------------------------------ sending
    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._queue and not self._closed:
                    self._wake.wait(0.5)
                if self._closed and not self._queue:
                    return
                item = self._queue.popleft()
            try:
                self._send(*item)
            except Exception:  # a viewer's trouble never reaches the session
                self.dropped += 1

    def _send(self, group: int, index: int, T_base_tcp: np.ndarray, views: dict) -> None:
        import cv2

        t = time.time_ns()
        self._tf("base", "tcp", T_base_tcp, t)
        for parent, child, T in self._estimate:
            self._tf(parent, child, T, t)
        for name, (image, det, accepted, reason, T_cam_board) in views.items():
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                continue
            intr = self._cameras.get(name)
            if intr is not None:
                self._log(schemas.camera_topic(name, "calibration"), "foxglove.CameraCalibration",
                          fx.camera_calibration(name, t, intr), t)
            self._log(schemas.camera_topic(name, "image"), "foxglove.CompressedImage",
                      fx.compressed_image(name, t, buf.tobytes(), "jpeg"), t)
            corners = np.zeros((0, 2)) if det is None else det.corners_px
            n = 0 if det is None else det.count
            label = f"{name} g{group}/{index}: {n} corners, " + ("accepted" if accepted else (reason or "rejected"))
            self._log(schemas.camera_topic(name, "corners"), "foxglove.ImageAnnotations",
                      fx.corner_annotations(t, corners, accepted, label), t)
            if T_cam_board is not None:
                self._tf(name, f"{name}_board", T_cam_board, t)
        self.sent += 1

    def close(self, timeout: float = 5.0) -> None:
        """Sends what is queued (for at most ``timeout`` s), then stops the server."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout)
        self._front.close()
        self.server.stop()

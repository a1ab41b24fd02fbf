"""A Foxglove WebSocket viewer for the live stream's tests and benchmark:
:class:`FoxgloveClient` subscribes to every channel the stream advertises, the way the Foxglove
app does, and (unless told not to) keeps what arrives."""

from __future__ import annotations

import contextlib
import json
import threading
import time


class FoxgloveClient(threading.Thread):
    """Subscribes to every advertised channel. With ``keep_messages`` it keeps what arrives,
    ``{topic: [(log_time, msg)]}`` (``msg`` decoded from JSON); without, it only receives (a
    viewer's load, for a memory benchmark that must not measure the client's own store). Runs
    until the connection closes or ``run_for_s`` have passed; an unexpected error is kept in
    ``error`` for the caller."""

    def __init__(self, url: str, keep_messages: bool = True, run_for_s: float = 3600.0,
                 subprotocols: tuple[str, ...] = ("foxglove.sdk.v1", "foxglove.websocket.v1")):
        super().__init__(daemon=True)
        from websockets.sync.client import connect

        self.ws = contextlib.ExitStack().enter_context(
            connect(url, subprotocols=list(subprotocols), open_timeout=10,
                    max_size=64 * 2**20))
        self.keep_messages = keep_messages
        self.run_for_s = run_for_s
        self.channels: dict[int, dict] = {}
        self.subs: dict[int, int] = {}
        self.messages: dict[str, list] = {}
        self.subscribed = threading.Event()  # set once an image channel is subscribed to
        self.error: Exception | None = None
        self.closed_at: float | None = None  # time.monotonic() when the server closed the connection
        self.close_reason = ""

    def run(self):
        from websockets.exceptions import ConnectionClosed

        deadline = time.monotonic() + self.run_for_s
        try:
            while time.monotonic() < deadline:
                try:
                    raw = self.ws.recv(timeout=1.0)
                except TimeoutError:
                    continue
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "advertise":
                        self._subscribe(msg["channels"])
                elif raw[0] == 1 and self.keep_messages:  # message data: opcode, subscription id, log time, payload
                    sub = int.from_bytes(raw[1:5], "little")
                    t = int.from_bytes(raw[5:13], "little")
                    topic = self.channels[self.subs[sub]]["topic"]
                    self.messages.setdefault(topic, []).append((t, json.loads(raw[13:])))
        except ConnectionClosed as exc:
            self.closed_at = time.monotonic()
            self.close_reason = str(exc)
        except Exception as exc:  # handed to the caller
            self.error = exc

    def _subscribe(self, channels: list[dict]) -> None:
        new = []
        for ch in channels:
            self.channels[ch["id"]] = ch
            sub = len(self.subs) + 1
            self.subs[sub] = ch["id"]
            new.append({"id": sub, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
        if any(c["topic"].endswith("/image") for c in self.channels.values()):
            self.subscribed.set()

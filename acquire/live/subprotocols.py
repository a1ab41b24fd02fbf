"""Every Foxglove WebSocket client on the live stream, whichever name of the protocol it offers.

foxglove-sdk 0.30's server completes the WebSocket handshake only for ``foxglove.sdk.v1``; a
client offering only the older name ``foxglove.websocket.v1`` (Lichtblick before 1.22.1,
``@foxglove/ws-protocol`` clients, foxglove_bridge-era tools) gets HTTP 400. The two names are
the same protocol. :class:`ProtocolFront` listens where the user asked, hands each connection to
the SDK's server on a loopback port, renames the offered subprotocol in the upgrade request
and the chosen one back in the reply, then passes the bytes through unchanged.
"""

from __future__ import annotations

import contextlib
import re
import socket
import threading

SDK_PROTOCOL = "foxglove.sdk.v1"
OLD_PROTOCOL = "foxglove.websocket.v1"
PROTOCOLS = (SDK_PROTOCOL, OLD_PROTOCOL)  # the names the stream answers (docs/LIVE_VIEW.md)
HEAD_LIMIT = 64 * 1024  # an HTTP upgrade request or reply head is far smaller
HANDSHAKE_TIMEOUT_S = 15.0
_HEADER = re.compile(rb"^(sec-websocket-protocol[ \t]*:)([^\r\n]*)(?=\r?\n)", re.IGNORECASE | re.MULTILINE)


class ProtocolFront:
    """Listens on ``host:port`` (0: a free port, :attr:`port`) and relays each connection to
    ``upstream`` (the SDK server's ``(host, port)``)."""

    def __init__(self, host: str, port: int, upstream: tuple[str, int]):
        self.upstream = upstream
        self._sock = socket.create_server((host, port))
        self.port = int(self._sock.getsockname()[1])
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._accept, name="handeye-foxglove-front", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()
        with self._lock:
            for c in list(self._conns):
                _shut(c)
        self._thread.join(timeout=2)

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._relay, args=(client,), daemon=True, name="handeye-foxglove-relay").start()

    def _track(self, *socks) -> None:
        with self._lock:
            self._conns.update(socks)

    def _relay(self, client: socket.socket) -> None:
        server = None
        try:
            client.settimeout(HANDSHAKE_TIMEOUT_S)
            head, rest = _read_head(client)
            head, renamed = rename_offer(head)
            server = socket.create_connection(self.upstream, timeout=HANDSHAKE_TIMEOUT_S)
            self._track(client, server)
            server.sendall(head + rest)
            reply, rest = _read_head(server)
            if renamed:
                reply = _HEADER.sub(lambda m: m.group(1) + b" " + OLD_PROTOCOL.encode(), reply)
            client.sendall(reply + rest)
            client.settimeout(None)
            server.settimeout(None)
        except (OSError, ValueError):
            _shut(client)
            if server is not None:
                _shut(server)
            return
        threading.Thread(target=_pump, args=(server, client), daemon=True).start()
        _pump(client, server)
        with self._lock:
            self._conns.difference_update((client, server))


def rename_offer(head: bytes) -> tuple[bytes, bool]:
    """The upgrade request ``head`` with ``foxglove.websocket.v1`` offered as ``foxglove.sdk.v1``
    when the client does not offer the SDK's name itself; and whether it was renamed."""
    m = _HEADER.search(head)
    if m is None:
        return head, False
    offered = [p.strip() for p in m.group(2).decode("latin-1").split(",")]
    if SDK_PROTOCOL in offered or OLD_PROTOCOL not in offered:
        return head, False
    return head[:m.start(2)] + b" " + SDK_PROTOCOL.encode() + head[m.end(2):], True


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """An HTTP head (through the blank line) and whatever came after it."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk or len(data) > HEAD_LIMIT:
            raise ValueError("no HTTP head")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _pump(src: socket.socket, dst: socket.socket) -> None:
    try:
        while True:
            chunk = src.recv(65536)
            if not chunk:
                break
            dst.sendall(chunk)
    except OSError:
        pass
    finally:
        _shut(src)
        _shut(dst)


def _shut(s: socket.socket) -> None:
    with contextlib.suppress(OSError):
        s.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        s.close()

"""One RTDE client connection to the loopback controller: the handshake, output and input
recipes, start/pause, and data packages at the client's rate."""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from typing import TYPE_CHECKING

from hybrid_handeye.drivers.sim.controller.protocol import (
    CONTROL_PACKAGE_PAUSE,
    CONTROL_PACKAGE_SETUP_INPUTS,
    CONTROL_PACKAGE_SETUP_OUTPUTS,
    CONTROL_PACKAGE_START,
    DATA_PACKAGE,
    GET_URCONTROL_VERSION,
    INPUT_TYPES,
    OUTPUT_TYPES,
    REQUEST_PROTOCOL_VERSION,
    OutputRecipe,
    message,
    unpack_fields,
)

if TYPE_CHECKING:
    from hybrid_handeye.drivers.sim.controller.server import RTDEServer

MAX_LOOP_WAIT_S = 0.05  # every loop wakes at least this often to notice stop()


class RTDESession:
    """One RTDE client connection: handshake, recipes, streaming."""

    def __init__(self, server: RTDEServer, conn: socket.socket):
        self.server = server
        self.conn = conn
        self.buf = b""
        self.outputs: list[str] = []
        self.output_types: list[str] = []
        self.recipe: OutputRecipe | None = None  # the accepted output recipe's packing
        self.input_recipes: dict[int, tuple[list[str], list[str]]] = {}
        self.streaming = False
        self.period = 1.0 / server.max_frequency
        self.next_send = 0.0
        self.generation = server.generation  # drop_connections() ends connections of older generations
        self.owner = f"RTDE client {id(self):x}"  # what holds the input registers this client set up
        self.last_sent = -1.0  # the timestamp of the latest data package sent

    def run(self) -> None:
        try:
            while self.server.serving(self.generation):
                now = time.monotonic()
                wait = MAX_LOOP_WAIT_S
                if self.streaming and not self.server.paused:
                    wait = max(0.0, min(wait, self.next_send - now))
                readable, _, _ = select.select([self.conn], [], [], wait)
                if readable:
                    chunk = self.conn.recv(65536)
                    if not chunk:
                        return
                    self.buf += chunk
                    while self._handle_one():
                        pass
                if self.streaming and not self.server.paused and time.monotonic() >= self.next_send:
                    package, stamp = self._data_package()
                    if package is None:  # this connection is over (a drop)
                        continue
                    self.conn.sendall(package)
                    self.last_sent = stamp
                    self.server.count_sent()
                    self.next_send = _next_slot(self.next_send, self.period, time.monotonic())
        except OSError:
            return
        finally:
            self.server.add_stream(self, False)
            self.server.release_inputs(self.owner)
            try:
                self.conn.close()
            except OSError:
                pass

    def peer_closed(self) -> bool:
        """Whether the client has closed its end (its EOF is waiting, not yet read by this
        session's thread); any other data waiting is left in place."""
        try:
            readable, _, _ = select.select([self.conn], [], [], 0)
            return bool(readable) and self.conn.recv(1, socket.MSG_PEEK) == b""
        except (OSError, ValueError):
            return True

    def _handle_one(self) -> bool:
        if len(self.buf) < 3:
            return False
        size, msg_type = struct.unpack_from(">HB", self.buf)
        if size < 3:
            raise OSError("bad RTDE header")
        if len(self.buf) < size:
            return False
        body, self.buf = self.buf[3:size], self.buf[size:]
        self.server.log_message(msg_type, body)
        if msg_type == REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", body[:2])
            self.conn.sendall(message(msg_type, struct.pack(">B", 1 if version in (1, 2) else 0)))
        elif msg_type == GET_URCONTROL_VERSION:
            self.conn.sendall(message(msg_type, struct.pack(">IIII", *self.server.controller_version)))
        elif msg_type == CONTROL_PACKAGE_SETUP_OUTPUTS:
            (frequency,) = struct.unpack(">d", body[:8])
            names = [n for n in body[8:].decode("ascii", "replace").split(",") if n]
            types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            self.server.requested_frequency = frequency
            self.server.requested_outputs = list(names)
            # a controller refuses unknown names and rates above its own (125 Hz on a CB3)
            accepted = "NOT_FOUND" not in types and frequency <= self.server.max_frequency
            if accepted:
                self.outputs, self.output_types = names, types
                self.recipe = OutputRecipe(names, types)
                self.period = 1.0 / (frequency if frequency > 0 else self.server.max_frequency)
            recipe = 1 if accepted else 0
            self.conn.sendall(message(msg_type, struct.pack(">B", recipe) + ",".join(types).encode()))
        elif msg_type == CONTROL_PACKAGE_SETUP_INPUTS:
            names = [n for n in body.decode("ascii", "replace").split(",") if n]
            types = [INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            if "NOT_FOUND" not in types:  # a register another client or a fieldbus unit holds: IN_USE
                taken = set(self.server.claim_inputs(self.owner, names, holder=self))
                types = ["IN_USE" if n in taken else t for n, t in zip(names, types)]
                if taken:
                    import sys

                    print(f"loopback controller: input registers IN_USE: {', '.join(sorted(taken))}",
                          file=sys.stderr, flush=True)
            recipe = 0
            if "NOT_FOUND" not in types and "IN_USE" not in types:
                recipe = len(self.input_recipes) + 1
                self.input_recipes[recipe] = (names, types)
            self.conn.sendall(message(msg_type, struct.pack(">B", recipe) + ",".join(types).encode()))
        elif msg_type == CONTROL_PACKAGE_START:
            ok = bool(self.outputs) or bool(self.input_recipes)
            self.streaming = bool(self.outputs)
            # the slots on the controller's cycle grid: every stream sends at a cycle's start
            self.next_send = self.server.cycle_start(self.server.cycle() + 1)
            self.server.add_stream(self, self.streaming)
            self.conn.sendall(message(msg_type, struct.pack(">B", 1 if ok else 0)))
        elif msg_type == CONTROL_PACKAGE_PAUSE:
            self.streaming = False
            self.server.add_stream(self, False)
            self.conn.sendall(message(msg_type, struct.pack(">B", 1)))
        elif msg_type == DATA_PACKAGE and body:
            recipe = body[0]
            if recipe in self.input_recipes:
                names, types = self.input_recipes[recipe]
                try:
                    values = unpack_fields(types, body[1:])
                except struct.error:
                    return True
                self.server.store_inputs(dict(zip(names, values)))
        # TEXT_MESSAGE and anything else: nothing to answer.
        return True

    def _data_package(self) -> tuple[bytes | None, float]:
        """The next data package and its timestamp; no package once the connection's generation
        is over (a drop: not even one more package after it)."""
        package, stamp = self.server.cycle_package(self.recipe)
        if not self.server.serving(self.generation):
            return None, stamp
        return package, stamp



def _next_slot(slot: float, period: float, now: float) -> float:
    """The stream's next send time: the next slot of its fixed-rate grid after ``now``. Slots a
    late thread missed are skipped, never sent in a burst (a controller's stream never sends late
    packages in bulk: each is the state of its own cycle)."""
    slot += period
    if slot <= now:
        slot += period * (math.floor((now - slot) / period) + 1)
    return slot

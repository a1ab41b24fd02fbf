"""ur_rtde's control script as the loopback controller runs it: :class:`ControlProgram`.

The uploaded script (recognised by :mod:`.script`) loops on RTDE registers; the emulator does
what it does, on the simulated robot:

- ``input_int_register_0`` (plus the script's ``reg_offset_int``) is the command; 0 means idle.
  The script answers ``output_int_register_0`` = 1 when ready for a command and 2 once it has
  carried one out, and takes a new command only after the client has written 0 again;
- arguments come in ``input_double_register_0..`` (a pose in 0-5, speed 6, acceleration 7) and
  ``input_int_register_1`` (1 = asynchronous); answers go out in ``output_int_register_1`` and
  ``output_double_register_0-5``;
- ``output_int_register_2`` is the asynchronous operation's progress word as the script writes
  it: bits 24-30 an operation id (bumped when an operation starts), bits 16-23 a write counter,
  bit 15 "running", bits 0-14 the progress (0 for a move); a finished operation clears bit 15.

Carried out: ``movel`` (synchronous or asynchronous), ``stopl``, ``is_pose_within_safety_limits``
(the simulated arm's inverse kinematics within its joint limits), ``is_steady``,
``get_tcp_offset``, ``teach_mode``/``end_teach_mode`` and ``stop_script``. Any other command ends
the program with a message naming it (the emulator does not pretend to run what it does not
model), as does a refused move (the controller's runtime error). A protective or emergency
stop, power off or ``stop`` from the dashboard or pendant ends the program: the client must
upload it again (``reuploadScript``). A program that ends takes its motion and its teach mode
with it."""

from __future__ import annotations

import sys
import threading
import time
from typing import TYPE_CHECKING

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.sim.controller.script import ControlScript

if TYPE_CHECKING:
    from hybrid_handeye.drivers.sim.controller.server import RTDEServer

READY, DONE = 1, 2  # output_int_register_0 as the script writes it
MAX_SYNC_MOVE_S = 600.0  # a synchronous move the emulator waits for (wall clock) before giving up


class ControlProgram:
    """The control script running on the loopback controller, in its own thread."""

    def __init__(self, server: RTDEServer, script: ControlScript, robot):
        self.server = server
        self.script = script
        self.robot = robot
        self.period = 1.0 / server.max_frequency  # the script's sync(): one controller cycle
        self.ended = ""  # why the program ended ("" while it runs)
        self.commands: list[str] = []  # the commands carried out, in order (bounded)
        self._lock = threading.Lock()
        self._outputs: dict[str, float | int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wr_count = 0
        self._op_id = 0
        self._move_running = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> ControlProgram:
        self._write_async(-1)  # reset_async_progress()
        self._set_int(0, READY)
        self._thread = threading.Thread(target=self._run, name="control-program", daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self.ended

    def end(self, why: str, timeout_s: float = 2.0) -> None:
        """Stop the program (a fault, power off, the dashboard's ``stop``)."""
        if not self.ended:
            self.ended = why
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def outputs(self) -> dict:
        with self._lock:
            return dict(self._outputs)

    # -- registers ---------------------------------------------------------------------------
    def _in_int(self, i: int) -> int:
        return int(self.server.input_value(f"input_int_register_{i + self.script.int_offset}", 0))

    def _in_float(self, i: int) -> float:
        return float(self.server.input_value(f"input_double_register_{i + self.script.float_offset}", 0.0))

    def _pose_in(self) -> list[float]:
        return [self._in_float(i) for i in range(6)]

    def _set_int(self, i: int, value: int) -> None:
        with self._lock:
            self._outputs[f"output_int_register_{i + self.script.int_offset}"] = int(value)

    def _set_floats(self, values) -> None:
        with self._lock:
            for i, v in enumerate(values):
                self._outputs[f"output_double_register_{i + self.script.float_offset}"] = float(v)

    def _write_async(self, value: int) -> None:
        """The script's ``write_async_progress_register``: 0 = started, < 0 = finished."""
        self._wr_count = 0 if self._wr_count >= 127 else self._wr_count + 1
        if value == 0:
            self._op_id = 0 if self._op_id >= 127 else self._op_id + 1
        word = self._wr_count * 65536 + self._op_id * 16777216
        if value >= 0:
            word += min(value, 32767) + 32768
        self._set_int(2, word)

    # -- the script's main loop ----------------------------------------------------------------
    def _run(self) -> None:
        executing = False
        while not self._stop.is_set():
            why = self.server.program_blocker()
            if why:
                self.ended = why
                break
            cmd = self._in_int(0)
            if cmd == 0:
                self._set_int(0, READY)
                if executing:  # the client saw the command done and cleared it: the move is its
                    self.server.note_acknowledged(len(self.robot.commanded_targets))
                executing = False
            elif not executing:
                executing = True
                try:
                    keep_running = self._process(cmd)
                except DriverError as exc:  # what a controller stops a program with
                    self.ended = f"runtime error in {self.script.names.get(cmd, cmd)}: {exc}"
                    break
                if not keep_running:
                    break
                self._set_int(0, DONE)
            self._watch_async_move()
            self._stop.wait(self.period)
        if not self.ended:
            self.ended = "stopped"
        self._move_running = False
        self.robot.stop()  # a program that ends takes its motion with it ...
        if getattr(self.robot, "freedrive", False):  # ... and its teach mode: no hand moves the arm then
            try:
                self.robot.set_freedrive(False)
            except DriverError:
                pass
        print(f"loopback controller: the control program ended ({self.ended})", file=sys.stderr, flush=True)

    def _process(self, cmd: int) -> bool:
        name = self.script.names.get(cmd, f"command {cmd}")
        if len(self.commands) < 10000:
            self.commands.append(name)
        robot = self.robot
        if name == "movel":
            T = tf.T_from_pose6(self._pose_in())
            speed, acc, asynchronous = self._in_float(6), self._in_float(7), self._in_int(1) == 1
            self._stop_async_move()
            self._refuse_if_asked(T, speed, acc)
            # a controller reads v and a for the tool's turn too (rad/s, rad/s^2)
            turn = (speed, acc) if self.server.strict else None
            robot.move_to(T, speed, acc, asynchronous=True, rotation_limits=turn)
            if asynchronous:
                self._move_running = True
                self._write_async(0)
            else:
                self._wait_for_move()
        elif name == "stopl":
            asynchronous = self._in_int(1) == 1
            self._stop_async_move(self._in_float(0))
            if asynchronous:
                self._write_async(0)
            robot.stop(self._in_float(0) if self.server.strict else None)  # stopl(a) slows down at a
            if asynchronous:
                self._write_async(-1)
        elif name == "is_pose_within_safety_limits":
            self._set_int(1, int(robot.kin.reachable(tf.T_from_pose6(self._pose_in()))))
        elif name == "is_steady":
            self._set_int(1, int(not robot.is_moving()))
        elif name == "get_tcp_offset":
            self._set_floats(np.asarray(robot.kin.tcp_offset, dtype=float))
        elif name in ("teach_mode", "end_teach_mode"):
            robot.set_freedrive(name == "teach_mode")
        elif name == "stop_script":
            self._stop_async_move()
            self.ended = "stopScript"
            return False
        else:
            raise DriverError(f"the loopback controller does not emulate ur_rtde's {name} (command {cmd})")
        return True

    def _wait_for_move(self) -> None:
        """A synchronous move: the script blocks until it ends (or the program is stopped)."""
        deadline = time.monotonic() + MAX_SYNC_MOVE_S
        while self.robot.is_moving() and not self._stop.is_set() and time.monotonic() < deadline:
            if self.server.program_blocker():
                return
            self._stop.wait(self.period)

    def _watch_async_move(self) -> None:
        if self._move_running and not self.robot.is_moving():
            self._move_running = False
            self._write_async(-1)

    def _refuse_if_asked(self, T, speed: float, acc: float) -> None:
        """The test's ``refuse N``: the arm's N-th target ends the program with a runtime error, as
        a controller's does for a target it cannot reach."""
        robot = self.robot
        if self.server.refuse_at and len(robot.commanded_targets) + 1 == self.server.refuse_at:
            from hybrid_handeye.drivers.sim.robot import CommandedTarget

            robot.commanded_targets.append(CommandedTarget(T, speed, acc, robot.clock.now(), False, "refused"))
            raise DriverError("inverse kinematics failed for the target (refused as asked)")

    def _stop_async_move(self, deceleration: float | None = None) -> None:
        if self._move_running:
            self.robot.stop(deceleration if deceleration and self.server.strict else None)
            self._move_running = False
            self._write_async(-1)

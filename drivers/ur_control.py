"""ur_rtde's control interface in a child process: :class:`ControlProcess`.

Why a process of its own (measured with ur_rtde 1.6.5 against the emulated controller): when the
controller closes the RTDE connection while the controller is still reachable (a network blip,
the controller dropping clients), ``RTDEControlInterface``'s own receive thread reconnects by
itself, from inside that thread. Its reconnect never ends: the thread's "should reconnect" flag
is never cleared, so every pass closes the fresh connection and reconnects again, each time
starting one more receive thread and replacing the robot-state object the other threads read,
and each time stopping the control script it finds running and uploading it again. The process
dies of a segmentation fault within about a second, whether or not anything calls the interface;
``disconnect()`` joins only the newest of those threads, and the destructor of an interface whose
stray threads still run crashes at interpreter exit. When the controller stays unreachable the
reconnect fails, the thread ends and ``disconnect()`` is safe, but that cannot be told apart in
time. No call on the interface prevents this, so the tool must not host it.

The child (``python -m hybrid_handeye.drivers.ur_control``) holds one ``RTDEControlInterface``
and answers calls over a socket pair. Between calls it watches ``isConnected()`` every
millisecond and exits at once (without running ur_rtde's destructor) when the link is gone,
before ur_rtde's reconnect gets to stop the program; it also exits without destructors when the
parent goes away, and ignores Ctrl-C, SIGTERM and SIGHUP (the driver stops the arm after them). The parent sees a dead
child as a lost control link (:class:`ControlLinkLost`, a :class:`drivers.errors.RobotFault`); a
new connection is a new child. The UR driver never calls ``reconnect()`` on a control interface
for the same reason.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from multiprocessing.connection import Connection

from hybrid_handeye.drivers.errors import ControlLinkLost

# What the driver calls on the control interface (ur_rtde 1.6 names); anything else is refused.
METHODS = ("moveL", "stopL", "isSteady", "isProgramRunning", "reuploadScript", "getAsyncOperationProgressEx",
           "isPoseWithinSafetyLimits", "teachMode", "endTeachMode", "getTCPOffset", "stopScript",
           "isConnected", "disconnect")
CALL_TIMEOUT_S = 10.0  # every call the driver makes answers in milliseconds on a live link
START_TIMEOUT_S = 30.0  # ur_rtde's constructor: connect, upload, up to 5 s for the program to run
LINK_LOST = 3  # the child's exit status when the interface reported the link lost
# what ur_rtde 1.6.5 raises when the controller answers IN_USE for an input register it asks for
IN_USE_TEXT = "RTDE input registers are already in use"


def control_flags(rtde_control, upper_range_registers: bool) -> int:
    """``RTDEControlInterface``'s flags: its default (upload the control script), plus
    ``FLAG_UPPER_RANGE_REGISTERS`` (ur_rtde then uses input registers 24-47) when asked."""
    cls = rtde_control.RTDEControlInterface
    flags = int(cls.FLAGS_DEFAULT)
    return flags | int(cls.FLAG_UPPER_RANGE_REGISTERS) if upper_range_registers else flags


def in_use_message(error: str, host: str, upper_range_registers: bool) -> str:
    """The user's message when ur_rtde's error says the controller answered ``IN_USE`` for an
    RTDE input register (else "")."""
    if IN_USE_TEXT not in error:
        return ""
    which = "24-47 (robot.upper_range_registers: true)" if upper_range_registers else "0-23"
    fix = ("free them there, or set 'upper_range_registers: false' under robot to use the lower range"
           if upper_range_registers else "disable that unit or stop the other client, or set "
           "'upper_range_registers: true' under robot in the rig file so ur_rtde uses registers 24-47")
    return (f"the UR controller at {host} answered IN_USE for an RTDE input register ur_rtde's control "
            f"program needs (registers {which}): an EtherNet/IP, PROFINET or MODBUS unit configured on the "
            f"robot, or another RTDE client, holds it. On the pendant (Installation > Fieldbus) {fix}.")


class AsyncStatus:
    """``getAsyncOperationProgressEx()``'s answer as the driver reads it (sent as a tuple)."""

    def __init__(self, running: bool, progress: int, operation_id: int):
        self._running, self._progress, self._id = running, progress, operation_id

    def isAsyncOperationRunning(self) -> bool:  # noqa: N802 - ur_rtde's name
        return self._running

    def progress(self) -> int:
        return self._progress

    def operationId(self) -> int:  # noqa: N802 - ur_rtde's name
        return self._id


class ControlProcess:
    """``rtde_control.RTDEControlInterface(host, frequency)`` in a child process, with the
    methods in :data:`METHODS`. The constructor raises ``RuntimeError`` as ur_rtde's does (the
    message is ur_rtde's); a call raises ``RuntimeError`` when ur_rtde raises and
    :class:`ControlLinkLost` when the child is gone or does not answer in time."""

    def __init__(self, host: str, frequency: float = -1.0, start_timeout_s: float = START_TIMEOUT_S,
                 upper_range_registers: bool = False):
        self.host = host
        self._ended = ""  # why this side ended the child, if it did
        mine, theirs = socket.socketpair()
        try:
            # ur_rtde writes its diagnostics to stdout and stderr: both go to this process's stderr
            self.proc = subprocess.Popen([sys.executable, "-m", "hybrid_handeye.drivers.ur_control",
                                          str(theirs.fileno())], pass_fds=(theirs.fileno(),),
                                         stdin=subprocess.DEVNULL, stdout=2)
        finally:
            theirs.close()
        self._conn = Connection(mine.detach())
        try:
            self._conn.send(("connect", (host, float(frequency), bool(upper_range_registers))))
            self._answer("connect", start_timeout_s)
        except BaseException:
            self.kill("the connection failed")
            raise

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def gone(self) -> str:
        """Why the child ended ("" while it runs)."""
        return "" if self.alive else self._why_gone(0.0)

    def _answer(self, name: str, timeout_s: float):
        reply = None
        try:
            if self._conn.poll(timeout_s):
                reply = self._conn.recv()
        except (EOFError, OSError):
            pass
        if reply is None:
            why = self._why_gone(timeout_s)
            self.kill(why)
            if name == "connect":
                raise RuntimeError(why)
            raise ControlLinkLost(f"lost the control connection to the UR controller at {self.host} ({why}). "
                                  "Check the network and the controller, then reconnect.")
        status, value = reply
        if status == "err":
            raise RuntimeError(value)
        return value

    def _why_gone(self, timeout_s: float) -> str:
        if self._ended:
            return self._ended
        try:
            code = self.proc.wait(0.5)
        except subprocess.TimeoutExpired:  # alive but silent
            return f"the control interface did not answer within {timeout_s:g} s"
        if code == LINK_LOST:
            return "the RTDE link dropped"
        if code < 0:
            try:
                return f"ur_rtde's control interface crashed ({signal.Signals(-code).name})"
            except ValueError:
                pass
        return f"the control interface process ended with status {code}"

    def call(self, name: str, *args, timeout_s: float = CALL_TIMEOUT_S):
        if name not in METHODS:
            raise AttributeError(name)
        if not self.alive:
            self._answer(name, 0.0)  # raises ControlLinkLost, naming why the child ended
        try:
            self._conn.send((name, args))
        except OSError:
            pass  # the child is gone: _answer says why
        value = self._answer(name, timeout_s)
        return AsyncStatus(*value) if name == "getAsyncOperationProgressEx" else value

    def __getattr__(self, name: str):
        if name not in METHODS:
            raise AttributeError(name)
        return lambda *args: self.call(name, *args)

    def close(self, timeout_s: float = 2.0) -> None:
        """Disconnect (if the link is alive) and end the child; never raises."""
        if self.alive:
            try:
                self.call("disconnect", timeout_s=timeout_s)
            except Exception:  # noqa: BLE001 - closing must not raise
                pass
        self.kill("closed")

    def kill(self, why: str = "ended by the driver") -> None:
        """End the child at once (its sockets close with it; the controller sees a client leave)."""
        if self.proc is not None and self.proc.poll() is None:
            self._ended = self._ended or why
            self.proc.kill()
        if self.proc is not None:
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        try:
            self._conn.close()
        except (OSError, AttributeError):
            pass


# -- the child ------------------------------------------------------------------------------------

def _result(name: str, value):
    if name == "getAsyncOperationProgressEx":
        return bool(value.isAsyncOperationRunning()), int(value.progress()), int(value.operationId())
    if name == "getTCPOffset":
        return [float(v) for v in value]
    return value


def serve(conn: Connection) -> None:
    """Answer the parent's calls until it goes away or the link drops; ends the process with
    ``os._exit`` so that ur_rtde's destructors never run here. Ctrl-C, a closed terminal's SIGHUP and
    a service manager's SIGTERM reach the whole process group: the child ignores them, so the driver
    can still stop the arm (``stopL``) after them; it ends when the parent does."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    try:
        name, (host, frequency, upper) = conn.recv()
        import rtde_control

        iface = rtde_control.RTDEControlInterface(host, frequency, control_flags(rtde_control, upper))
    except (EOFError, OSError):
        os._exit(0)
    except Exception as exc:  # noqa: BLE001 - ur_rtde's error goes back to the parent
        conn.send(("err", str(exc).strip() or type(exc).__name__))
        os._exit(1)
    conn.send(("ok", None))
    while True:
        try:
            if not conn.poll(0.001):
                if not iface.isConnected():
                    os._exit(LINK_LOST)  # before ur_rtde's own reconnect stops the program
                continue
            name, args = conn.recv()
        except (EOFError, OSError):
            os._exit(0)
        try:
            reply = ("ok", _result(name, getattr(iface, name)(*args)))
        except Exception as exc:  # noqa: BLE001 - ur_rtde's error goes back to the parent
            reply = ("err", str(exc).strip() or type(exc).__name__)
        try:
            conn.send(reply)
        except OSError:
            os._exit(0)
        if name == "disconnect":
            os._exit(0)
        if not iface.isConnected():
            os._exit(LINK_LOST)


if __name__ == "__main__":
    serve(Connection(int(sys.argv[1])))

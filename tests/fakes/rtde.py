"""Test helpers for the UR driver: an inter-process lock on port 30004 (ur_rtde cannot use
another port, and several test runs may share this machine), a free-port finder, and a fake
``rtde_control`` module that records the calls :class:`drivers.ur.URRobot` makes."""

from __future__ import annotations

import contextlib
import fcntl
import random
import socket
import tempfile
import time
import types
from pathlib import Path

_held = {"depth": 0, "file": None}


@contextlib.contextmanager
def rtde_port_lock():
    """Hold an exclusive inter-process lock while a test serves or probes port 30004.
    Re-entrant within one process (a module fixture and a test may both take it)."""
    if _held["depth"] == 0:
        f = open(Path(tempfile.gettempdir()) / "hybrid-handeye-rtde-30004.lock", "w")
        fcntl.flock(f, fcntl.LOCK_EX)
        _held["file"] = f
    _held["depth"] += 1
    try:
        yield
    finally:
        _held["depth"] -= 1
        if _held["depth"] == 0:
            f = _held["file"]
            _held["file"] = None
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()


@contextlib.contextmanager
def emulated_controller(timeout_s: float = 60.0, **kwargs):
    """The emulated UR controller (:class:`drivers.sim.controller.ServerProcess` with the simulated
    UR5 and the script ports) on a loopback address whose fixed UR ports are free: tries random
    127.x.y.z addresses (Linux routes all of 127/8 to loopback) until one binds, for at most
    ``timeout_s``. Yields the running process; ``.host`` is its address."""
    from hybrid_handeye.drivers.sim.controller import ServerProcess

    kwargs.setdefault("sim", True)
    kwargs.setdefault("perfect_robot", True)  # tests compare reported poses with commanded ones exactly
    kwargs.setdefault("script_ports", True)
    kwargs.setdefault("delay_scale", 0.05)  # power on, brake release and the 5 s unlock delay, 20x faster
    # a bound, not a pace: the child's imports and its arm take over 15 s at a load of 30 on 2 cores (a
    # port in use ends an attempt at once, so this does not slow the search for a free address)
    kwargs.setdefault("startup_timeout_s", timeout_s)
    # a controller's priority where the OS allows it (as handeye sim-robot): at a load of 25-40 on 2
    # cores the emulator otherwise misses ur_rtde's own 5 s start of the control script (2 of 4 runs)
    kwargs.setdefault("priority", True)
    deadline = time.monotonic() + timeout_s
    rng = random.Random()
    while True:
        host = f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        try:
            sp = ServerProcess(host=host, bind_retry_s=0.2, **kwargs).start()
            break
        except RuntimeError:
            if time.monotonic() >= deadline:
                raise
    try:
        yield sp
    finally:
        sp.stop()


def wait_until(pred, timeout_s: float) -> bool:
    """Polls ``pred`` every 10 ms until it is true (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ControlLog:
    """What the fake control interface saw and how it should behave."""

    def __init__(self):
        self.calls: list[tuple] = []
        self.connect_error: str | None = None  # raise RuntimeError(this) in the constructor
        self.move_result = True
        self.on_move = None  # callable(pose, speed, acceleration) run inside moveL
        self.tcp_offset = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]
        self.steady = True
        self.program_running = True
        self.reupload_result = True
        self.tcp_offset_error: str | None = None  # getTCPOffset raises RuntimeError(this)
        self.async_running = True  # what getAsyncOperationProgressEx says of the move
        self.within_limits = lambda pose: True  # isPoseWithinSafetyLimits' answer for a pose

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]


def make_fake_rtde_control(log: ControlLog) -> types.ModuleType:
    """A module with ``RTDEControlInterface`` mirroring the ur_rtde 1.6 signatures URRobot uses."""

    class RTDEControlInterface:
        FLAGS_DEFAULT, FLAG_UPPER_RANGE_REGISTERS = 1, 8  # ur_rtde 1.6.5's values

        def __init__(self, hostname, frequency=-1.0, flags=1, ur_cap_port=50002, rt_priority=0):
            log.calls.append(("__init__", hostname, frequency))
            if log.connect_error:
                raise RuntimeError(log.connect_error)
            self._connected = True

        def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False):
            log.calls.append(("moveL", list(pose), speed, acceleration, asynchronous))
            if log.on_move is not None:
                log.on_move(pose, speed, acceleration)
            return log.move_result

        def isPoseWithinSafetyLimits(self, pose):
            log.calls.append(("isPoseWithinSafetyLimits", list(pose)))
            return log.within_limits(list(pose))

        def stopL(self, a=10.0, asynchronous=False):
            log.calls.append(("stopL", a))

        def teachMode(self):
            log.calls.append(("teachMode",))
            return True

        def endTeachMode(self):
            log.calls.append(("endTeachMode",))
            return True

        def getTCPOffset(self):
            log.calls.append(("getTCPOffset",))
            if log.tcp_offset_error:
                raise RuntimeError(log.tcp_offset_error)
            return list(log.tcp_offset)

        def isSteady(self):
            return log.steady

        def isProgramRunning(self):
            return log.program_running

        def reuploadScript(self):
            log.calls.append(("reuploadScript",))
            log.program_running = log.reupload_result
            return log.reupload_result

        def isConnected(self):
            return self._connected

        def stopScript(self):
            log.calls.append(("stopScript",))
            log.program_running = False

        def getAsyncOperationProgressEx(self):
            running = log.async_running

            class Status:
                def isAsyncOperationRunning(self):
                    return running
            return Status()

        def reconnect(self):
            log.calls.append(("reconnect",))
            self._connected = True
            return True

        def disconnect(self):
            log.calls.append(("disconnect",))
            self._connected = False

    mod = types.ModuleType("rtde_control")
    mod.RTDEControlInterface = RTDEControlInterface
    return mod


def use_fake_control(monkeypatch, log: ControlLog) -> None:
    """Make :class:`drivers.ur.URRobot` use the fake ``rtde_control`` (in this process, where the
    log is) instead of ur_rtde's control interface in a child process."""
    import sys

    from hybrid_handeye.drivers.ur import URRobot

    monkeypatch.setitem(sys.modules, "rtde_control", make_fake_rtde_control(log))
    monkeypatch.setattr(URRobot, "control_in_process", True)


def wave_source():
    """A state source for ``python -m hybrid_handeye.drivers.sim.controller --source tests.fakes.rtde:wave_source``:
    joints and pose are known functions of the streamed timestamp (see :func:`wave_at`)."""
    import time

    t0 = time.monotonic()

    def source():
        t = time.monotonic() - t0
        q, pose = wave_at(t)
        return {"timestamp": t, "actual_q": q, "actual_TCP_pose": pose}

    return source


def wave_at(t: float):
    import math

    q = [0.1 * i + 0.2 * math.sin(3 * t + i) for i in range(6)]
    pose = [0.3 + 0.05 * math.cos(2 * t), -0.2, 0.4 + 0.01 * t, 0.0, math.pi - 0.1, 0.05 * math.sin(t)]
    return q, pose

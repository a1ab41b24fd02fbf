"""Dropped RTDE links through the real ur_rtde clients, run in a process of its own by
tests/test_ur_dropped_link.py (``python -m tests.support.ur_drop_scenario``): a crash in ur_rtde
then fails that test instead of killing pytest. Prints one JSON line per step, then ``done``.

Steps, against the emulated controller (the simulated UR5): the link dropped while idle, then
mid-move under the session's fault guard, then the control interface's process killed by
SIGSEGV as ur_rtde would crash it (after a Ctrl-C, which it must survive); each time the driver
names the problem and carries on."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
from hybrid_handeye.acquire.faults import FaultGuard
from hybrid_handeye.drivers.errors import RobotFault
from hybrid_handeye.drivers.ur import URRobot

from tests.fakes.rtde import emulated_controller, wait_until

CRASH_WINDOW_S = 1.5  # ur_rtde 1.6.5 hosting a dropped control interface died within about 1 s


def say(step: str, **facts) -> None:
    print(json.dumps({"step": step, **facts}), flush=True)


def lost(robot) -> str:
    """The RobotFault state() raises once the drop is seen (bounded wait), or ""."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            robot.state()
        except RobotFault as exc:
            return str(exc)
        time.sleep(0.005)
    return ""


def nudge(robot, dx=0.0, dz=0.0):
    T = robot.state().T_base_tcp.copy()
    T[:3, 3] += [dx, 0.0, dz]
    return T


def idle_drop(sp, robot) -> None:
    old = robot._ctl
    sp.command("drop")
    message = lost(robot)
    time.sleep(CRASH_WINDOW_S)  # nothing calls the driver: ur_rtde's own threads would act now
    program = sp.command("program")
    robot.reconnect()
    T = nudge(robot, dz=0.02)
    robot.move_to(T, 0.25, 1.2)
    error = settled_error(robot, T)
    say("idle", host=sp.host, message=message, old_alive=old.alive, old_why=old.gone, program_after_drop=program,
        new_process=robot._ctl is not old, error_mm=1e3 * float(error))


def mid_move_drop(sp, robot) -> None:
    events, said = [], []
    guard = FaultGuard(robot, None, simulated=True, wait_s=0.3, progress=said.append,
                       event=lambda kind, *a: events.append(kind), sleep=time.sleep)

    class Limiter:
        move_to = staticmethod(lambda T: robot.move_to(T, 0.05, 0.5))

    def drop_once_moving():
        if wait_until(lambda: np.abs(robot._rx.getActualQd()).max() > 0.01, 10.0):
            time.sleep(0.2)
            sp.command("drop")

    T = nudge(robot, dx=-0.05)
    start = robot.state().T_base_tcp
    dropper = threading.Thread(target=drop_once_moving, daemon=True)
    dropper.start()
    made = guard.move(Limiter, T, 0)
    dropper.join(15)
    here = robot.state().T_base_tcp
    say("mid_move", made=made, events=events, said=said,
        error_mm=1e3 * float(np.abs(here[:3, 3] - T[:3, 3]).max()),
        travel_mm=1e3 * float(np.linalg.norm(T[:3, 3] - start[:3, 3])))


def settled_error(robot, T, timeout_s: float = 3.0) -> float:
    """How far (m) the reported position ends from ``T`` once the streamed state has caught up
    with the finished move (the receive interface's latest package can lag on a loaded machine)."""
    def error():
        return float(np.abs(robot.state().T_base_tcp[:3, 3] - T[:3, 3]).max())

    wait_until(lambda: error() < 1e-4, timeout_s)
    return error()


def crashed_interface(sp, robot) -> None:
    old = robot._ctl
    os.kill(old.proc.pid, signal.SIGINT)  # Ctrl-C reaches the process group: the driver must still stopL
    survived_ctrl_c = wait_until(lambda: old.isSteady() is not None, 1.0) and old.alive
    os.kill(old.proc.pid, signal.SIGSEGV)
    message = lost(robot)
    robot.reconnect()
    T = nudge(robot, dz=-0.02)
    robot.move_to(T, 0.25, 1.2)
    error = settled_error(robot, T)
    say("crash", survived_ctrl_c=survived_ctrl_c, message=message, error_mm=1e3 * float(error))


def main() -> None:
    with emulated_controller() as sp:
        # a drop is seen from isConnected() at once; the generous stale bound keeps a machine
        # too loaded to run the emulator in real time from looking like a stalled controller
        robot = URRobot({"driver": "ur", "host": sp.host, "stale_timeout_s": 3.0})
        robot.connect()
        try:
            idle_drop(sp, robot)
            mid_move_drop(sp, robot)
            crashed_interface(sp, robot)
        finally:
            robot.close()
        say("closed", program=sp.command("program"))
    time.sleep(CRASH_WINDOW_S)  # nothing of ur_rtde's may be left running to crash at exit
    print("done", flush=True)


if __name__ == "__main__":
    main()

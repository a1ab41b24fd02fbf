"""A UR controller's safety state and its dashboard server: the fault names the driver reports
(from ``safety_status_bits`` / ``safety_mode``), what the user should do about each, and the
dashboard's text protocol (model, serial, version; unlocking a protective stop)."""

from __future__ import annotations

import socket
import time

from hybrid_handeye.drivers.errors import DriverError, RobotFault
from hybrid_handeye.drivers.ur_settings import DASHBOARD_PORT

# safety_status_bits (UR's RTDE guide)
SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE_STOPPED = 1 << 2
SAFETY_BIT_RECOVERY_MODE = 1 << 3
SAFETY_BIT_SAFEGUARD_STOPPED = 1 << 4
SAFETY_BIT_SYSTEM_EMERGENCY_STOPPED = 1 << 5
SAFETY_BIT_ROBOT_EMERGENCY_STOPPED = 1 << 6
SAFETY_BIT_EMERGENCY_STOPPED = 1 << 7
SAFETY_BIT_VIOLATION = 1 << 8
SAFETY_BIT_FAULT = 1 << 9
# robot_mode values (UR's RTDE guide) and the names the dashboard's "robotmode" answers with
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF",
               4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE"}
ROBOT_MODE_CONFIRM_SAFETY = 1
ROBOT_MODE_BOOTING = 2
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_POWER_ON = 4  # powering on, on the way to IDLE
ROBOT_MODE_IDLE = 5  # powered on, brakes engaged
ROBOT_MODE_BACKDRIVE = 6  # brakes being released (or backdriven)
ROBOT_MODE_RUNNING = 7
ROBOT_MODE_UPDATING_FIRMWARE = 8
# modes the arm passes through by itself on its way to RUNNING (or that a person settles on the
# pendant without the tool's help): a move waits for them to end instead of being skipped
PASSING_MODES = (ROBOT_MODE_CONFIRM_SAFETY, ROBOT_MODE_BOOTING, ROBOT_MODE_POWER_ON, ROBOT_MODE_BACKDRIVE,
                 ROBOT_MODE_UPDATING_FIRMWARE)
# runtime_state (UR's RTDE guide)
RUNTIME_STATE_STOPPING = 0
RUNTIME_STATE_STOPPED = 1
RUNTIME_STATE_PLAYING = 2
RUNTIME_STATE_PAUSING = 3
RUNTIME_STATE_PAUSED = 4
RUNTIME_STATE_RESUMING = 5
# robot_status_bits
ROBOT_STATUS_POWER_ON = 1 << 0
ROBOT_STATUS_PROGRAM_RUNNING = 1 << 1
# safety_mode values
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
SAFETY_MODE_RECOVERY = 4
SAFETY_MODE_ROBOT_EMERGENCY_STOP = 7
_SAFETY_MODES = {
    3: "protective_stop",
    4: "recovery",
    5: "safeguard_stop",
    6: "emergency_stop",  # system emergency stop
    7: "emergency_stop",  # robot emergency stop
    8: "safety_violation",
    9: "safety_fault",
    12: "safeguard_stop",  # automatic mode safeguard stop
    13: "safeguard_stop",  # three-position enabling stop
}

FAULT_HELP = {
    "protective_stop": "The robot is in a protective stop (a collision or a limit was hit). "
                       "Check the cell, then unlock the protective stop on the teach pendant "
                       "(or call clear_fault()) and retry.",
    "emergency_stop": "The robot is emergency-stopped. Make the cell safe, release the "
                      "emergency stop button and re-enable the arm on the teach pendant.",
    "recovery": "The robot is in recovery mode (a joint is outside its safety limits). On the teach "
                "pendant, move the arm back inside its limits and leave recovery mode, then retry.",
    "program_stopped": "The control program was stopped mid-move (from the teach pendant or the "
                       "dashboard). Check the cell; it is uploaded again when you continue.",
    "power_off": "The arm is powered off. Power it on and release the brakes on the teach pendant "
                 "(or the dashboard's 'power on' and 'brake release'), then retry.",
    "brakes_engaged": "The arm is powered on but its brakes are engaged (robot mode IDLE). Release the "
                      "brakes on the teach pendant (or the dashboard's 'brake release'), then retry.",
    "safeguard_stop": "The robot is safeguard-stopped (a safety input, e.g. a light curtain "
                      "or door switch, is open). Close it and resume on the teach pendant.",
    "safety_violation": "The controller reports a safety violation. See the teach pendant's "
                        "log, fix the cause and restart the safety system.",
    "safety_fault": "The controller reports a safety fault. See the teach pendant's log and "
                    "restart the robot.",
}


def fault_from_bits(safety_status_bits: int, safety_mode: int) -> str | None:
    """The fault name for the controller's safety words, or None when it is fine."""
    bits = int(safety_status_bits)
    if bits & (SAFETY_BIT_SYSTEM_EMERGENCY_STOPPED | SAFETY_BIT_ROBOT_EMERGENCY_STOPPED | SAFETY_BIT_EMERGENCY_STOPPED):
        return "emergency_stop"
    if bits & SAFETY_BIT_PROTECTIVE_STOPPED:
        return "protective_stop"
    if bits & SAFETY_BIT_RECOVERY_MODE:
        return "recovery"
    if bits & SAFETY_BIT_SAFEGUARD_STOPPED:
        return "safeguard_stop"
    if bits & SAFETY_BIT_VIOLATION:
        return "safety_violation"
    if bits & SAFETY_BIT_FAULT:
        return "safety_fault"
    return _SAFETY_MODES.get(int(safety_mode))



def fault_from_robot_mode(robot_mode: int) -> str | None:
    """``"power_off"`` or ``"brakes_engaged"`` when the arm cannot move for its robot mode and
    waits for a person, else None (a passing mode, :data:`PASSING_MODES`, is waited for)."""
    return {ROBOT_MODE_POWER_OFF: "power_off", ROBOT_MODE_IDLE: "brakes_engaged"}.get(int(robot_mode))


def dashboard_query(host: str, commands: list[str], port: int = DASHBOARD_PORT,
                    timeout_s: float = 2.0) -> dict[str, str]:
    """Ask UR's dashboard server (text, one line per command). Raises ``OSError`` if it does
    not answer; returns ``{command: reply}``."""
    out = {}
    with socket.create_connection((host, port), timeout=timeout_s) as s:
        s.settimeout(timeout_s)
        f = s.makefile("rwb")
        f.readline()  # greeting
        for cmd in commands:
            f.write(cmd.encode() + b"\n")
            f.flush()
            out[cmd] = f.readline().decode("utf-8", "replace").strip()
        try:
            f.write(b"quit\n")
            f.flush()
        except OSError:
            pass
    return out




def fault_text(fault: str) -> str:
    """``"protective stop. The robot is in ..."``: the fault and what to do about it."""
    return f"{fault.replace('_', ' ')}. {FAULT_HELP.get(fault, '')}".strip()


def unlock_protective_stop(host: str, port: int, timeout_s: float, wait_s: float) -> None:
    """Ask the dashboard server to close the safety popup and unlock a protective stop, retrying
    for up to ``wait_s`` while the controller refuses within 5 s of the stop."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            reply = dashboard_query(host, ["close safety popup", "unlock protective stop"], int(port),
                                    timeout_s)["unlock protective stop"]
        except OSError as exc:
            raise DriverError(f"could not reach the dashboard server at {host}:{port} to unlock "
                              f"the protective stop ({exc}); unlock it on the teach pendant.") from None
        if "releasing" in reply.lower():
            return
        if "5s" not in reply or time.monotonic() >= deadline:
            raise RobotFault(f"the controller at {host} refused to unlock the protective stop: {reply}")
        time.sleep(0.25)  # the controller refuses within 5 s of the stop: wait and retry

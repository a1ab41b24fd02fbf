"""The UR driver's rig-file settings (the ``robot`` section of a ``driver: ur`` rig), parsed once
into :class:`URSettings` with the settings kit (a wrong key, type or range is a
:class:`drivers.errors.DriverError` naming the field)::

    robot:
      driver: ur
      host: 192.168.1.10        # controller IP or host name (required)
      frequency: -1             # RTDE rate in Hz; -1 = 125 (CB3) / 500 (e-Series)
      control: true             # false = read-only (no program upload, no moves)
      stale_timeout_s: 0.5      # a controller clock that does not advance within this is a stall:
                                # the driver then waits for fresh data (stall_timeout_s) ...
      stall_timeout_s: 10.0     # ... and only then reports a stall fault (a dropped link, which
                                # ur_rtde sees after 2.5 s without data, is reported at once)
      mode_wait_s: 120.0        # a move waits this long for the arm to leave a passing robot mode
                                # (BOOTING, POWER_ON, BACKDRIVE, CONFIRM_SAFETY, UPDATING_FIRMWARE)
      upper_range_registers: false  # ur_rtde's upper RTDE register range (input registers 24-47)
                                # for its control script, when the lower ones are IN_USE by an
                                # EtherNet/IP, PROFINET or MODBUS unit or another RTDE client
      connect_timeout_s: 2.0    # TCP probe of port 30004 before ur_rtde is asked to connect
      dashboard_port: 29999     # model / serial / PolyscopeVersion (best effort; null = skip)
      moving_threshold: 0.002   # rad/s: any joint faster than this counts as moving
      tcp_offset: [0, 0, 0, 0, 0, 0]   # used in info() when read-only (the controller's
                                       # TCP offset is read through the control interface)
      unlock_wait_s: 6.0        # clear_fault() retries the dashboard unlock this long (the
                                # controller refuses it within 5 s of a protective stop)
      move_timeout_margin_s: 5  # a move taking longer than twice its planned time (at the speed
                                # slider's setting, in the controller's time) plus this is stopped
                                # and reported
      model: UR5e               # the arm, when the recording's model and controller version do
                                # not tell it (ur_arms.ARMS; the driver itself ignores it)
      sim: {...}                # only for an emulated controller on a loopback host: the emulated
                                # arm (drivers.sim.emulated); the driver itself ignores it
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.settings import parse_section, setting
from hybrid_handeye.ur_arms import known_arm

DASHBOARD_PORT = 29999
MAX_RTDE_FREQUENCY_HZ = 500.0


def host_problem(host: str) -> str | None:
    """Why ``host`` cannot be a UR controller's address as given, or None."""
    if host != host.strip() or not host:
        return "has leading or trailing blanks (or is empty); give the bare IP address or host name."
    if re.fullmatch(r"[^:]+:\d+", host):
        return ("includes a port; give the IP address or host name alone (ur_rtde always uses port 30004, the "
                "dashboard 29999).")
    return None


def _host(host: str) -> str:
    problem = host_problem(host)
    if problem:
        raise ValueError(f"{host!r} {problem}")
    return host


def _frequency(hz: float) -> float:
    if hz != -1.0 and not 0 < hz <= MAX_RTDE_FREQUENCY_HZ:
        raise ValueError(f"must be -1 (the controller's rate) or a rate in (0, {MAX_RTDE_FREQUENCY_HZ:g}] Hz, "
                         f"got {hz:g}.")
    return hz


def _tcp_offset(pose: tuple[float, ...]) -> tuple[float, ...]:
    if len(pose) != 6:
        raise ValueError(f"must be [x, y, z, rx, ry, rz] (metres, rotation vector), got {list(pose)!r}.")
    return pose


@dataclass(frozen=True)
class URSettings:
    """The ``robot`` section of a rig with a UR arm (see the module docstring)."""

    host: str = setting(convert=_host, help="the UR controller's IP address or host name, e.g. "
                                            "'robot: {driver: ur, host: 192.168.1.10}'")
    driver: str = setting("ur", choices=("ur",))
    frequency: float = setting(-1.0, convert=_frequency)
    control: bool = setting(True)
    stale_timeout_s: float = setting(0.5, lo=0, lo_open=True)
    stall_timeout_s: float = setting(10.0, lo=0, lo_open=True)
    mode_wait_s: float = setting(120.0, lo=0)
    upper_range_registers: bool = setting(False)
    connect_timeout_s: float = setting(2.0, lo=0, lo_open=True)
    dashboard_port: int | None = setting(DASHBOARD_PORT, lo=1, hi=65535)
    moving_threshold: float = setting(0.002, lo=0, lo_open=True)
    tcp_offset: tuple[float, ...] | None = setting(None, convert=_tcp_offset)
    unlock_wait_s: float = setting(6.0, lo=0)
    move_timeout_margin_s: float = setting(5.0, lo=0)
    sim: dict | None = setting(None, help="the emulated arm behind a loopback host (drivers.sim.emulated)")
    # the arm's stated kinematic accuracy {link_mm, twist_deg, joint_zero_deg} and its model (which
    # DH table): read by the solve (calibrate/bundle/kinematic.py), not by the driver
    kinematic_accuracy: dict | None = setting(None)
    model: str | None = setting(None, convert=known_arm)

    @classmethod
    def parse(cls, section) -> URSettings:
        """``section`` (a mapping, or already a :class:`URSettings`), raising :class:`DriverError`."""
        if isinstance(section, cls):
            return section
        return parse_section(cls, section, "rig file", error=DriverError, prefix="robot.")

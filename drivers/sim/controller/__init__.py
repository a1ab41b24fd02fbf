"""A loopback UR controller (the simulated device behind the UR driver) for tests and manual
play: RTDE (port 30004) and a small dashboard server (port 29999), bound to 127.0.0.1 only.

It speaks enough of UR's RTDE protocol (version 2) for the real
``rtde_receive.RTDEReceiveInterface("127.0.0.1")`` to connect with its default variable list
and stream: protocol version (``V``), controller version (``v``), output and input setup
(``O``/``I``), start/pause (``S``/``P``), data packages (``U``) in both directions and text
messages (``M``). Every output variable is answered in the type UR's RTDE guide documents
for it (:data:`OUTPUT_TYPES`); an unknown name is answered ``NOT_FOUND`` as a real
controller does. Packages stream at the rate the client asks for, capped at 125 Hz for a
controller major version <= 3 (CB3) and 500 Hz above (e-Series).

The robot's state comes from ``state_source() -> dict`` (RTDE variable name -> value), e.g.
a function reading a simulated robot; names the source leaves out get a neutral value of
their type, and ``timestamp`` defaults to the seconds since the server started. Without a
source the server streams a :class:`StaticState` that tests and the command line can set.

Controls (for fault tests): :meth:`RTDEServer.pause_streaming` (the connection stays open but
no data flows: the client sees stale values, then drops after its own timeout),
:meth:`RTDEServer.drop_connections`, :meth:`RTDEServer.set_fault` (``"protective_stop"`` or
``"emergency_stop"``: sets ``safety_mode`` and ``safety_status_bits`` as the controller does)
and :meth:`RTDEServer.stop`. Servers run in background threads with bounded loops.

``ur_rtde``'s constructors hold Python's GIL while they wait for the server, so the real
client cannot talk to a server running in the same Python process; run the server in its
own process: ``python -m hybrid_handeye.drivers.sim.controller`` (see ``--help``), which reads commands from
stdin (``pause``, ``resume``, ``drop``, ``fault protective_stop``, ``fault emergency_stop``,
``clear``, ``pose x y z rx ry rz``, ``q q1 .. q6``, ``move x y z rx ry rz [v a]``, ``targets``
(every move the arm was sent), ``after N COMMAND`` (COMMAND once the arm is on its way to its
N-th target), ``stats``, ``quit``) and prints ``ready`` once it listens.
``--sim`` streams the simulated UR5 (real time; ``move`` drives it), ``--rig RIG`` the emulated
arm of a rig with simulated cameras (:mod:`drivers.sim.emulated`), ``--source MODULE:CALLABLE``
any state source or Robot (:func:`robot_state_source` adapts a Robot). :class:`ServerProcess` wraps that for tests.

Modules, along the controller's seams:

- :mod:`.protocol`: the RTDE wire format (message types, variable types, packing);
- :mod:`.rtde_session`: one RTDE client connection (:class:`RTDESession`);
- :mod:`.dashboard`: the dashboard server's text protocol;
- :mod:`.sources`: what is streamed (:class:`StaticState`, :func:`robot_state_source`);
- :mod:`.server`: :class:`RTDEServer`, the listeners, lifecycle and fault/link controls;
- :mod:`.process`: :class:`ServerProcess`, the server in a child process;
- ``__main__``: the command line.

The fault vocabulary and the safety words are the simulated robot's
(:mod:`drivers.sim.faults`). The UR driver (:mod:`drivers.ur`) imports nothing from here.
"""

from __future__ import annotations

import importlib

# Loaded on first use (PEP 562), so that ``handeye --help``, which imports this package's
# ``command`` module for the sim-robot parser, does not start the whole emulator.
_EXPORTS = {"ServerProcess": "process", "DASHBOARD_PORT": "protocol", "RTDE_PORT": "protocol", "HOST": "server",
            "RTDEServer": "server", "StaticState": "sources", "robot_state_source": "sources"}


def __getattr__(name: str):
    if name == "FAULTS":
        from hybrid_handeye.drivers.sim.faults import FAULTS

        return FAULTS
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DASHBOARD_PORT", "FAULTS", "HOST", "RTDE_PORT", "RTDEServer", "ServerProcess", "StaticState",
           "robot_state_source"]

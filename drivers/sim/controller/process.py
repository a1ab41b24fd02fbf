"""The loopback controller in a child process (:class:`ServerProcess`), driven through its stdin.

``ur_rtde``'s constructors hold Python's GIL while they wait for the server, so the real client
cannot talk to a server running in the same Python process."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import tempfile
from pathlib import Path

from hybrid_handeye.drivers.sim.controller.protocol import DASHBOARD_PORT, RTDE_PORT

CONTROLLER_NICENESS = -10  # the emulated controller's scheduling priority when the OS allows it


def controller_priority(niceness: int = CONTROLLER_NICENESS) -> str:
    """Ask the OS to schedule this process (and the threads it starts afterwards) ahead of
    ordinary ones, as a controller's real-time loop is: its stream then keeps its rate on a
    loaded machine. Returns what happened, for the start-up line (a user without the right to
    raise priority gets the ordinary one: the stream may then pause under load)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
    except (PermissionError, OSError, AttributeError) as exc:
        return f"at the ordinary priority (raising it was refused: {exc}); under load its stream may pause"
    return f"at priority nice {niceness}"


class ServerProcess:
    """``python -m hybrid_handeye.drivers.sim.controller`` in a child process, driven through its stdin.

    Use this to test the real ``ur_rtde`` client (whose constructors hold the GIL) against
    the loopback server. ``start()`` returns once the child listens; ``command("pause")`` etc.
    send a control line and wait for its ``ok``.
    """

    def __init__(self, port: int = RTDE_PORT, dashboard_port: int | None = DASHBOARD_PORT,
                 controller_version: str = "5.11.1.108318", startup_timeout_s: float = 15.0,
                 bind_retry_s: float = 10.0, source: str | None = None, sim: bool = False,
                 unlock_delay_s: float = 5.0, host: str = "127.0.0.1", script_ports: bool = False,
                 perfect_robot: bool = False, rig: str | None = None, delay_scale: float = 1.0,
                 strict: bool = True, priority: bool = False):
        self.priority = priority  # the child asks for a controller's priority (controller_priority)
        self.delay_scale = delay_scale  # the controller's delays (power on, brakes, unlock) times this
        self.strict = strict
        self.host = host
        self.rig = None if rig is None else str(rig)  # a rig file: its emulated arm (drivers.sim.emulated)
        self.perfect_robot = perfect_robot  # with sim: no kinematic error, no reading noise
        self.script_ports = script_ports
        self.source = source
        self.sim = sim
        self.unlock_delay_s = unlock_delay_s
        self.port = port
        self.dashboard_port = dashboard_port
        self.controller_version = controller_version
        self.startup_timeout_s = startup_timeout_s
        self.bind_retry_s = bind_retry_s
        self.proc: subprocess.Popen | None = None

    def start(self) -> ServerProcess:
        cmd = [sys.executable, "-m", "hybrid_handeye.drivers.sim.controller", "--host", self.host,
               "--port", str(self.port),
               "--controller-version", self.controller_version, "--stdin-control",
               "--bind-retry", str(self.bind_retry_s), "--unlock-delay", str(self.unlock_delay_s),
               "--delay-scale", str(self.delay_scale)]
        cmd += [] if self.strict else ["--lenient"]
        cmd += ["--priority"] if self.priority else []
        cmd += ["--source", self.source] if self.source else []
        cmd += ["--sim"] if self.sim else []
        cmd += ["--rig", self.rig] if self.rig else []
        cmd += ["--perfect-robot"] if self.perfect_robot else []
        cmd += ["--script-ports"] if self.script_ports else []
        cmd += ["--dashboard-port", str(self.dashboard_port)] if self.dashboard_port else ["--no-dashboard"]
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[3])  # the checkout: --source may name tests.*
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        # the child's stderr goes to a file, not a pipe: a pipe nobody reads would stall a chatty child
        self._stderr = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self._stderr, text=True, bufsize=1, env=env)
        line = self._readline(self.startup_timeout_s + self.bind_retry_s)
        if line != "ready":
            err = self.stderr_text() if self.proc.poll() is not None else ""
            self.stop()
            raise RuntimeError(f"loopback RTDE server did not start: {line!r} {err.strip()}")
        return self

    def command(self, line: str, timeout_s: float = 5.0) -> str:
        if self.proc is None or self.proc.poll() is not None:
            raise RuntimeError("loopback RTDE server process is not running")
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        reply = self._readline(timeout_s)
        if not reply.startswith("ok"):
            raise RuntimeError(f"loopback RTDE server refused {line!r}: {reply}")
        return reply[2:].strip()

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
            except (BrokenPipeError, ValueError, OSError):
                pass
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        for f in (self.proc.stdin, self.proc.stdout, self._stderr):
            try:
                f.close()
            except (OSError, ValueError):
                pass
        self.proc = None

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def stderr_text(self) -> str:
        """What the child has written to stderr so far."""
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read()

    def _readline(self, timeout_s: float) -> str:
        readable, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        if not readable:
            return "<timeout>"
        return self.proc.stdout.readline().strip()

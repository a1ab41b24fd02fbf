"""The loopback UR controller: :class:`RTDEServer`, RTDE (port 30004), the dashboard (port
29999) and the script ports (30001-30003, which take a program) on a loopback address in
background threads with bounded loops; the robot and runtime modes, the control program
(:mod:`.program`), fault and link controls for tests."""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from hybrid_handeye.drivers.sim.controller import dashboard
from hybrid_handeye.drivers.sim.controller.modes import RobotModes
from hybrid_handeye.drivers.sim.controller.program import ControlProgram
from hybrid_handeye.drivers.sim.controller.protocol import DASHBOARD_PORT, RTDE_PORT, OutputRecipe
from hybrid_handeye.drivers.sim.controller.rtde_session import MAX_LOOP_WAIT_S, RTDESession
from hybrid_handeye.drivers.sim.controller.script import recognise
from hybrid_handeye.drivers.sim.controller.sources import StaticState
from hybrid_handeye.drivers.sim.faults import (
    FAULTS,
    ROBOT_MODE_IDLE,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_RUNNING,
    ROBOT_MODES,
    ROBOT_STATUS_POWER_ON,
    ROBOT_STATUS_PROGRAM_RUNNING,
    RUNTIME_STATE_PLAYING,
    RUNTIME_STATE_STOPPED,
    SAFETY_BIT_NORMAL,
    SAFETY_MODE_NORMAL,
)

HOST = "127.0.0.1"
SCRIPT_PORTS = (30001, 30002, 30003)  # primary, secondary and real-time interfaces: each takes a program


@dataclass
class ArmedCommand:
    """A test's ``after N COMMAND`` (:meth:`RTDEServer.ready`): the arm's ``n``-th move stands
    still ``delay_s`` into it until ``line`` is carried out."""

    n: int
    line: str
    delay_s: float


class RTDEServer:
    """Loopback RTDE server (and optional dashboard server) in background threads.

    ``controller_version`` is ``(major, minor, bugfix, build)``; ``dashboard_port=None``
    disables the dashboard, ``script_ports=()`` the program upload. ``host`` must be a loopback
    address (any 127.x.y.z). ``start()`` binds (SO_REUSEADDR) and returns once listening.
    """

    def __init__(
        self,
        state_source: Callable[[], dict] | None = None,
        port: int = RTDE_PORT,
        controller_version: tuple[int, int, int, int] = (5, 11, 1, 108318),
        dashboard_port: int | None = DASHBOARD_PORT,
        robot_model: str = "UR5",
        serial_number: str = "20185500000",
        host: str = HOST,
        script_ports: tuple[int, ...] = (),
        delay_scale: float = 1.0,
        strict: bool = True,
    ):
        if not host.startswith("127."):
            raise ValueError(f"the loopback controller listens on a loopback address (127.x.y.z), not {host!r}")
        self.host = host
        self.script_ports = tuple(script_ports)
        self.modes = RobotModes(ROBOT_MODE_RUNNING, delay_scale)
        # strict: moveL's v and a bound the tool's turn too and stopL decelerates, as on a controller;
        # else the simulated arm's own turn limits and a dead stop
        self.strict = strict
        self.speed_fraction = 1.0  # the pendant's speed slider (target_speed_fraction)
        self.refuse_at = 0  # the arm's target number whose movel the controller refuses (0: none)
        self.held_registers: dict[str, str] = {}  # input register -> who holds it ("EtherNet/IP", a client)
        self._holders: dict[str, object] = {}  # a client owner -> its session (peer_closed())
        self.program: ControlProgram | None = None
        self.program_log: list[str] = []  # what became of each uploaded program (bounded)
        self.acknowledged: dict[int, float] = {}  # arm's target count -> when the client acknowledged that move
        self.streams: set = set()  # the RTDE sessions streaming now (their last_sent stamps)
        self.static_state = StaticState()
        self.state_source = state_source or self.static_state
        self.port = port
        self.controller_version = tuple(int(v) for v in controller_version)
        self.max_frequency = 125.0 if self.controller_version[0] <= 3 else 500.0
        self.dashboard_port = dashboard_port
        self.robot_model = robot_model
        self.serial_number = serial_number
        self.paused = False
        self.fault: str | None = None
        self.fault_since = 0.0
        self.unlock_delay_s = 5.0  # a real controller refuses to unlock within 5 s of the stop (x delay_scale)
        self.requested_frequency: float | None = None
        self.requested_outputs: list[str] = []
        self.inputs: dict = {}
        self.messages: list[int] = []  # message types received, in order (bounded)
        self.dashboard_commands: list[str] = []
        self.packages_sent = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        # Bumped by drop_connections(): a connection ends once the generation it was opened in is
        # over. (A flag set and cleared again could be missed by a thread the machine did not
        # schedule in time.)
        self._generation = 0
        self._threads: list[threading.Thread] = []
        self._listeners: list[socket.socket] = []
        self._t0 = time.monotonic()
        self._cycle_lock = threading.Lock()
        self._cycle: tuple[int, dict, float, dict] = (-1, {}, 0.0, {})  # cycle, values, stamp, packages

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self, bind_retry_s: float = 0.0) -> RTDEServer:
        """Listen and serve. ``bind_retry_s``: keep retrying a port that is in use (another
        test's server going down) for up to this long before raising ``OSError``."""
        self._stop.clear()
        self._listeners = []
        deadline = time.monotonic() + bind_retry_s
        handlers = [(self.port, self._serve_rtde)]
        if self.dashboard_port is not None:
            handlers.append((self.dashboard_port, self._serve_dashboard))
        handlers += [(p, self._serve_script) for p in self.script_ports]
        while True:
            try:
                for port, _ in handlers:
                    self._listeners.append(self._listen(port))
                break
            except OSError:
                self._listeners = []
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.05)
        for listener, (_, handler) in zip(self._listeners, handlers):
            self._spawn(self._accept_loop, listener, handler)
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self.stop_program("the controller shut down")
        self._stop.set()
        for s in self._listeners:
            try:
                s.close()
            except OSError:
                pass
        deadline = time.monotonic() + timeout_s
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        self._threads = [t for t in self._threads if t.is_alive()]
        self._listeners = []

    def __enter__(self) -> RTDEServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- controls ----------------------------------------------------------------------------
    def pause_streaming(self) -> None:
        self.paused = True

    def resume_streaming(self) -> None:
        self.paused = False

    def drop_connections(self, timeout_s: float = 1.0) -> None:
        """Close every client connection (the listener stays up for reconnects)."""
        with self._lock:
            self._generation += 1
        deadline = time.monotonic() + timeout_s
        for t in [t for t in self._threads if t.name.startswith(("rtde-client", "dashboard-client"))]:
            t.join(max(0.0, deadline - time.monotonic()))

    def set_fault(self, fault: str | None) -> None:
        if fault is not None and fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; use one of {sorted(FAULTS)} or None")
        robot = self.robot
        if robot is not None and hasattr(robot, "inject_fault"):
            if fault is None:
                robot.clear_fault()
            else:
                robot.inject_fault(fault)  # the arm halts where it is
        released_estop = fault is None and self.fault == "emergency_stop"
        self.fault = fault
        self.fault_since = time.monotonic()
        if released_estop:  # an emergency stop cuts the arm's power: once released it is powered off
            self.set_robot_mode(ROBOT_MODE_POWER_OFF)

    @property
    def robot_mode(self) -> int:
        return self.modes.mode

    @property
    def delay_scale(self) -> float:
        return self.modes.delay_scale

    def set_speed_fraction(self, fraction: float) -> None:
        """The pendant's speed slider: the arm moves at that share of each move's speed."""
        self.speed_fraction = min(1.0, max(0.01, float(fraction)))
        if self.robot is not None and hasattr(self.robot, "set_speed_fraction"):
            self.robot.set_speed_fraction(self.speed_fraction)

    def claim_inputs(self, owner: str, names: list[str], holder=None) -> list[str]:
        """Give ``owner`` (an RTDE session, ``holder``) the input registers ``names``; returns those
        another owner holds (then nothing is claimed: the controller answers IN_USE for them). A
        client whose peer has closed its connection holds nothing, however late its own thread
        notices: a controller frees a closed connection's registers at once, so a client's
        reconnect (ur_rtde's own, after a timeout) is not answered IN_USE by its former self."""
        with self._lock:
            gone = {o for o, h in self._holders.items() if o != owner and h.peer_closed()}
            if gone:
                self.held_registers = {n: o for n, o in self.held_registers.items() if o not in gone}
                self._holders = {o: h for o, h in self._holders.items() if o not in gone}
            taken = [n for n in names if self.held_registers.get(n, owner) != owner]
            if not taken:
                self.held_registers.update({n: owner for n in names})
                if holder is not None:
                    self._holders[owner] = holder
            return taken

    def release_inputs(self, owner: str) -> None:
        with self._lock:
            self.held_registers = {n: o for n, o in self.held_registers.items() if o != owner}
            self._holders.pop(owner, None)

    @property
    def robot(self):
        """The robot the controller drives (a state source's ``.robot``), or None."""
        return getattr(self.state_source, "robot", None)

    def set_robot_mode(self, mode: int) -> None:
        """Power off (the arm halts, the program ends), power on (IDLE: brakes on), brake
        release (RUNNING); the dashboard's ``power on`` etc. go through here."""
        if mode not in (ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING):
            raise ValueError(f"robot mode {mode} is not one the loopback controller models")
        if mode != ROBOT_MODE_RUNNING and self.robot is not None:
            self.robot.stop()
        self.modes.set(mode)
        if mode != ROBOT_MODE_RUNNING:
            self.stop_program(f"robot mode {ROBOT_MODES[mode]}")

    def program_blocker(self) -> str:
        """Why no program can run now ("" when it can): a robot mode other than RUNNING or a fault."""
        if self.robot_mode != ROBOT_MODE_RUNNING:
            return f"robot mode {ROBOT_MODES.get(self.robot_mode, self.robot_mode)}"
        fault = self.fault or self.source_fault()
        return fault.replace("_", " ") if fault else ""

    def program_running(self) -> bool:
        program = self.program
        return program is not None and program.running

    def submit_program(self, text: str) -> None:
        """A program arrived on a script port: run it if it is ur_rtde's control script and the
        robot can run a program; otherwise log why not (the client then times out)."""
        self.stop_program("replaced by a new program")
        script, why = recognise(text)
        robot = self.robot
        if script is not None:
            why = self.program_blocker() or ("" if robot is not None else
                                              "no robot to drive (start the controller with --sim)")
        if script is None or why:
            self._log_program(f"refused: {why}")
            return
        self.program = ControlProgram(self, script, robot).start()
        self._log_program("running ur_rtde's control script")

    def stop_program(self, why: str) -> None:
        """End the running program (the pendant's or dashboard's stop, a fault, power off)."""
        program = self.program
        if program is not None and program.running:
            program.end(why)

    def _log_program(self, line: str) -> None:
        import sys

        with self._lock:
            if len(self.program_log) < 1000:
                self.program_log.append(line)
        print(f"loopback controller: program {line}", file=sys.stderr, flush=True)

    def source_fault(self) -> str | None:
        robot = getattr(self.state_source, "robot", None)
        if robot is None:
            return None
        if hasattr(robot, "current_fault"):  # the simulated arm: without computing its pose
            return robot.current_fault()
        snap = getattr(robot, "snapshot", None) or robot.state
        return snap().fault

    def current_values(self) -> dict:
        """The variables the next data package carries."""
        values = {
            "timestamp": time.monotonic() - self._t0,
            "target_speed_fraction": self.speed_fraction,
            "robot_mode": ROBOT_MODE_RUNNING,
            "safety_mode": SAFETY_MODE_NORMAL,
            "safety_status": SAFETY_MODE_NORMAL,
            "safety_status_bits": SAFETY_BIT_NORMAL,
            "robot_status_bits": ROBOT_STATUS_POWER_ON,
            "runtime_state": RUNTIME_STATE_STOPPED,
            "speed_scaling": 1.0,
            "joint_mode": [255] * 6,  # JOINT_RUNNING_MODE
        }
        program = self.program
        # the program's answers first: a package saying a command is done shows the state after it
        registers = program.outputs() if program is not None else {}
        values.update(self.state_source() or {})
        if "actual_q" in values and "target_q" not in values:
            values["target_q"] = values["actual_q"]
        if "actual_TCP_pose" in values and "target_TCP_pose" not in values:
            values["target_TCP_pose"] = values["actual_TCP_pose"]
        if self.fault is not None:
            values.update(FAULTS[self.fault])
            values["safety_status"] = FAULTS[self.fault]["safety_mode"]
        mode = self.robot_mode
        if program is not None or mode != ROBOT_MODE_RUNNING:  # else the source's words stand
            running = self.program_running()
            values["robot_mode"] = mode
            values["runtime_state"] = RUNTIME_STATE_PLAYING if running else RUNTIME_STATE_STOPPED
            values["robot_status_bits"] = ((ROBOT_STATUS_POWER_ON if mode != ROBOT_MODE_POWER_OFF else 0)
                                           | (ROBOT_STATUS_PROGRAM_RUNNING if running else 0))
        values.update(registers)
        return values

    def cycle(self, now: float | None = None) -> int:
        """The controller cycle (1 / max_frequency long, counted from the start) ``now`` falls in."""
        return math.floor(((time.monotonic() if now is None else now) - self._t0) * self.max_frequency + 1e-9)

    def cycle_start(self, k: int) -> float:
        """When cycle ``k`` begins (host monotonic seconds): every stream's slots are on this grid."""
        return self._t0 + k / self.max_frequency

    def cycle_package(self, recipe: OutputRecipe) -> tuple[bytes, float]:
        """This cycle's data package for ``recipe`` and its timestamp: the values read once per
        controller cycle (:meth:`current_values`) and each recipe packed once, however many
        clients stream (both clients of a session ask for the same cycle)."""
        k = self.cycle()
        with self._cycle_lock:
            if self._cycle[0] != k:
                values = self.current_values()
                self._cycle = (k, values, float(values.get("timestamp", 0.0)), {})
            _, values, stamp, packed = self._cycle
            package = packed.get(recipe.names)
            if package is None:
                package = packed[recipe.names] = recipe.pack(values)
        return package, stamp

    # -- internals ---------------------------------------------------------------------------
    def _listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, port))
        except OSError:
            s.close()
            for other in self._listeners:
                other.close()
            self._listeners = []
            raise
        s.listen(4)
        s.settimeout(MAX_LOOP_WAIT_S)
        return s

    def _spawn(self, target, *args, name: str = "rtde-server") -> None:
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def _accept_loop(self, listener: socket.socket, handler) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(2.0)  # a client that stops reading cannot block the server forever
            self._threads = [t for t in self._threads if t.is_alive()]
            prefix = {self._serve_rtde: "rtde-client", self._serve_dashboard: "dashboard-client"}.get(
                handler, "script-client")
            self._spawn(handler, conn, name=prefix)

    def _serve_rtde(self, conn: socket.socket) -> None:
        RTDESession(self, conn).run()

    def _serve_dashboard(self, conn: socket.socket) -> None:
        dashboard.serve(self, conn)

    def _serve_script(self, conn: socket.socket) -> None:
        """A script port: every complete program (``def name(): ... end``) received is run; what
        is left when the client closes is taken as a program too."""
        buf, generation = b"", self._generation
        try:
            while self.serving(generation):
                readable, _, _ = select.select([conn], [], [], MAX_LOOP_WAIT_S)
                if not readable:
                    continue
                chunk = conn.recv(65536)
                if not chunk:
                    break
                buf += chunk
                text = buf.decode("utf-8", "replace")
                if text.lstrip().startswith("def ") and text.rstrip().endswith("\nend"):
                    self.submit_program(text)
                    buf = b""
            if buf.strip():
                self.submit_program(buf.decode("utf-8", "replace"))
        except OSError:
            return
        finally:
            conn.close()

    # -- armed commands ----------------------------------------------------------------------
    def arm(self, n: int, line: str, delay_s: float) -> ArmedCommand:
        """Arm ``line`` for ``delay_s`` into the arm's ``n``-th move: the arm stands still there
        (:meth:`SimRobot.freeze_move`) until the caller carries it out once :meth:`ready`."""
        self.robot.freeze_move(n, delay_s)
        return ArmedCommand(n, line, float(delay_s))

    def add_stream(self, session, streaming: bool) -> None:
        with self._lock:
            (self.streams.add if streaming else self.streams.discard)(session)

    def note_acknowledged(self, count: int) -> None:
        """The control client cleared a command it saw done while the arm had ``count`` targets
        (the first such for a count is its move's: ur_rtde's moveL has returned)."""
        robot = self.robot
        if robot is not None and count and count not in self.acknowledged:
            self.acknowledged[count] = robot.clock.now()

    def ready(self, armed: ArmedCommand) -> bool:
        """Whether ``armed`` can be carried out as a fault in the middle of its move, whatever the
        threads' timing on a loaded machine: the arm stands ``delay_s`` into the move, the control
        client acknowledged the move (its moveL returned) and every streaming client was sent a
        package from after the arm stopped there (the client saw it under way)."""
        sent = getattr(self.robot, "commanded_targets", ())
        if len(sent) < armed.n or armed.n not in self.acknowledged:
            return False
        frozen = sent[armed.n - 1].controller_time_s + armed.delay_s
        with self._lock:
            streams = list(self.streams)
        return self.robot.clock.now() >= frozen and bool(streams) and min(s.last_sent for s in streams) >= frozen

    # -- for the sessions ----------------------------------------------------------------------
    @property
    def generation(self) -> int:
        """Bumped by :meth:`drop_connections`: a session ends once its generation is over."""
        return self._generation

    def serving(self, generation: int) -> bool:
        """Whether a session opened in ``generation`` should go on."""
        return not self._stop.is_set() and self._generation == generation

    def record_dashboard_command(self, cmd: str) -> None:
        with self._lock:
            if len(self.dashboard_commands) < 1000:
                self.dashboard_commands.append(cmd)

    def log_message(self, msg_type: int, body: bytes) -> None:
        with self._lock:
            if len(self.messages) < 10000:
                self.messages.append(msg_type)

    def store_inputs(self, values: dict) -> None:
        with self._lock:
            self.inputs.update(values)

    def input_value(self, name: str, default):
        """The latest value a client wrote to an input variable."""
        with self._lock:
            return self.inputs.get(name, default)

    def count_sent(self) -> None:
        with self._lock:
            self.packages_sent += 1

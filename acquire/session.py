"""The guided acquisition session: board poses x arm moves, checked live, recorded to MCAP.

Flow (:func:`run_session`): connect the rig's drivers, lock focus and exposure, write the session
metadata; then for each board pose the operator places the board (simulated: SimOperator; real:
a prompt, or watching the fixed camera), the wrist camera's view of the board is planned around
(:mod:`acquire.planner`), and the arm visits the planned poses through the one motion gate
(:mod:`acquire.limiter`), each followed by a capture (:mod:`acquire.capture`). After each group
the calibration so far is shown (:mod:`acquire.live_estimate`).

Robustness: every sample is flushed to disk as it is taken (the writer's guarantee); Ctrl-C and
errors close the file cleanly; ``resume=`` continues a recording, skipping its completed
groups; a protective stop or a lost connection pauses the session until the fault is cleared
(simulated: by itself after ``robot_fault_wait_s``; real: the operator confirms) and the move is
retried; a camera timeout is retried.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.capture import (
    Capture,
    ViewJudge,
    board_pose,
    camera_models,
    capture_sample,
)
from hybrid_handeye.acquire.errors import RigSettingError, SessionError, SessionGaveUp
from hybrid_handeye.acquire.faults import FaultGuard
from hybrid_handeye.acquire.freedrive import freedrive_gave_up, freedrive_group
from hybrid_handeye.acquire.group_moves import GroupMoves
from hybrid_handeye.acquire.limiter import MotionLimiter, check_motion_enabled, robot_reachable
from hybrid_handeye.acquire.live.observer import SessionObserver
from hybrid_handeye.acquire.live_estimate import (
    camera_pairs,
    estimate,
    estimate_lines,
    group_title,
    placements_left,
    plan_lines,
    target_reached,
)
from hybrid_handeye.acquire.operator import place_board
from hybrid_handeye.acquire.path_check import PathChecker
from hybrid_handeye.acquire.resume import Resumed, check_output, read_resume, resume_hint, stopped
from hybrid_handeye.acquire.settings import acquire_settings, rig_where
from hybrid_handeye.acquire.signals import as_interrupt
from hybrid_handeye.acquire.summary import SessionSummary
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.recordings.meta import session_meta
from hybrid_handeye.recordings.model import Event, Sample, group_number, plain
from hybrid_handeye.recordings.rig import Rig

PLACEMENT_ATTEMPTS = 3  # board placements tried before giving up on a group
MAX_INCOMPLETE_GROUPS = 3  # consecutive incomplete groups before the session gives up


class Session(GroupMoves):
    def __init__(self, rig: Rig, out_path, *, move: bool | None = None, dry_run: bool = False,
                 resume=None, groups: int | None = None, progress: Callable[[str], None] = print,
                 target_sigma_mm: float | None = None, freedrive: bool | None = None,
                 operator=None, sleep: Callable[[float], None] = time.sleep, observer: SessionObserver | None = None,
                 continue_hint=resume_hint, target_sigma_deg: float | None = None):
        self.rig = rig
        self.observer = observer if observer is not None else SessionObserver()  # live view hooks
        self.continue_hint = continue_hint  # path -> how to go on after a stop (the demo has no --resume)
        self.where = where = rig_where(rig)
        self.simulated = rig.is_simulated
        settings = acquire_settings(rig, freedrive)  # parsed once, here at the edge (a misspelt key refused)
        self.plan_settings, self.capture_settings = settings.plan, settings.capture
        self.limits, self.session_settings = settings.motion, settings.session
        self.kinematic_accuracy = settings.kinematic_accuracy  # the live 1-sigma's share of the arm
        self.mode = "freedrive" if freedrive else ("auto" if freedrive is False else self.plan_settings.mode)
        self.allowed = bool(self.simulated or move or (move is None and self.limits.allow))
        if move is False and not self.simulated:
            self.allowed = False
        self.dry_run = bool(dry_run)
        self.out_path = None if out_path is None else Path(out_path)
        self.resume = None if resume is None else Path(resume)
        if not self.dry_run and self.out_path is None and self.resume is None:
            raise SessionError("give --out REC.mcap for a new recording (or --resume REC.mcap to continue one).")
        if groups is not None and (isinstance(groups, bool) or int(groups) < 1):
            raise SessionError(f"--groups must be a positive number of board poses, got {groups!r}.")
        self.n_groups = int(groups) if groups is not None else self.plan_settings.groups
        self.n_moves = self.plan_settings.moves_per_group
        if target_sigma_mm is not None and not (np.isfinite(target_sigma_mm) and target_sigma_mm > 0):
            raise SessionError(f"--target-sigma-mm must be a positive number of millimetres, got {target_sigma_mm}.")
        if target_sigma_deg is not None and not (np.isfinite(target_sigma_deg) and target_sigma_deg > 0):
            raise SessionError(f"--target-sigma-deg must be a positive number of degrees, got {target_sigma_deg}.")
        self.target_sigma_mm, self.target_sigma_deg = target_sigma_mm, target_sigma_deg
        self.target_reached = False  # set after the move that reached the target
        self.group_moves = self.n_moves  # the moves the current group needs (the information plan may end it early)
        self.progress = progress
        self.operator = operator
        self.sleep = sleep
        self.wrist = rig.wrist_cameras()
        self.fixed = rig.fixed_cameras()
        if not self.wrist and self.mode == "auto":
            raise SessionError(f"{where}: the motion plan follows a wrist camera's view of the board, but no camera "
                               "has 'mount: wrist'. Add one, or use --freedrive and move the arm by hand.")
        if not self.wrist and self.mode == "freedrive" and self.simulated and not self.dry_run:
            raise SessionError(f"{where}: the simulated board stands where the simulated operator put it, so with no "
                               "wrist camera moving the arm by hand shows the cameras nothing new (on a real rig the "
                               "board would be held by the arm). Add a camera with 'mount: wrist' to the simulated "
                               "rig, or run --freedrive on the real rig.")
        self.samples: list[Sample] = []  # everything recorded (before and in this run), images dropped
        self.validation: list[Sample] = []  # validation moves: recorded, never solved with
        self.last_home: tuple | None = None  # (group, T_home, home capture) of the last automatic group
        self.summary = SessionSummary(path=self.resume or self.out_path, groups_planned=self.n_groups)
        for name, cam in rig.cameras.items():
            if cam.true_pose is not None and cam.driver == "sim":  # also on an emulated UR
                self.summary.truth[name] = np.asarray(cam.true_pose, dtype=float).copy()
        self.writer = None
        self.prefill = None  # acquire.detection_prefill.DetectionPrefill while recording
        self.limiter: MotionLimiter | None = None
        self.paths: PathChecker | None = None  # every move's whole path (None: the arm has no model here)
        self.reachable: Callable[[np.ndarray], bool | None] | None = None
        self.X_guess: dict[str, np.ndarray] = {}
        self.Y_guess: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ set-up
    def _raw_for_drivers(self) -> dict:
        raw = dict(self.rig.raw)
        robot = dict(raw.get("robot") or {})
        if robot.get("driver") == "ur" and (self.dry_run or (not self.allowed and self.mode != "freedrive")):
            robot["control"] = False  # read-only: no program is uploaded, nothing can move the arm
        raw["robot"] = robot
        return raw

    def _meta(self, robot, cameras, locked: dict, intrinsics: dict, T_start: np.ndarray):
        extra = {
            "T_base_tcp_start": tf.pose6_from_T(T_start).tolist(),
            "motion_limits": self.limits.to_dict(),
            "plan": {"groups": self.n_groups, "moves_per_group": self.n_moves, "mode": self.mode,
                     "seed": self.plan_settings.seed},
            "capture": {k: v for k, v in vars(self.capture_settings).items() if k != "detector"},
        }
        if self.summary.truth:
            extra["sim_truth"] = {n: {"parent": self.rig.cameras[n].parent, "matrix": T.tolist()}
                                  for n, T in self.summary.truth.items()}
        cams = {name: {"device_id": cam.device_id(), "intrinsics": intrinsics[name], "locked": locked.get(name, {})}
                for name, cam in cameras.items()}
        return session_meta(self.rig, robot.info(), cams, extra)

    # ------------------------------------------------------------------ run
    def run(self) -> SessionSummary:
        from hybrid_handeye.drivers.factory import build_rig_drivers

        if not self.dry_run:
            check_motion_enabled(self.rig.robot, self.mode, self.allowed, self.where)
        if not self.dry_run and self.resume is None and self.out_path is not None:
            check_output(self.out_path)
        resumed = self._read_resume()  # a bad or foreign --resume file fails before anything connects
        try:
            drivers = build_rig_drivers(self._raw_for_drivers())
        except DriverError as exc:
            if str(exc).startswith("rig file:") and self.rig.path is not None:  # name the file
                raise RigSettingError(self.where, str(exc)[len("rig file:"):].lstrip()) from exc
            raise
        robot, cameras = drivers.robot, dict(drivers.cameras)
        missing = sorted(set(self.rig.cameras) - set(cameras))
        if missing:
            raise SessionError(f"{self.where}: no driver was built for camera '{missing[0]}'.")
        operator = self.operator or getattr(drivers, "operator", None)
        with contextlib.ExitStack() as stack:
            stack.enter_context(as_interrupt())  # SIGTERM / SIGHUP: as Ctrl-C (stop, finish, --resume)
            stack.enter_context(robot)
            for cam in cameras.values():
                stack.enter_context(cam)
            locked = {name: cam.lock_focus_and_exposure() for name, cam in cameras.items()}
            self.robot, self.cameras = robot, cameras
            if operator is None:
                operator = self._real_operator()
            self.operator = operator
            self.models, intrinsics = camera_models(self.rig, cameras)
            self.intrinsics = intrinsics
            self.judge = ViewJudge(self.rig.board, self.capture_settings)
            self.faults = FaultGuard(robot, operator, simulated=self.simulated,
                                     wait_s=self.session_settings.robot_fault_wait_s, progress=self.progress,
                                     event=self.event, sleep=self.sleep)
            T_start = resumed.T_start
            if T_start is None:
                T_start = self.faults.state().T_base_tcp
            self.limiter = MotionLimiter(robot, self.limits, T_start, self.allowed)
            self.reachable = robot_reachable(robot)
            self.observer.started(self.rig, intrinsics, T_start)
            self._init_guesses()
            self.paths = self._path_checker(robot)
            if self.dry_run:
                return self._dry_run()
            try:
                self._record(locked, intrinsics, T_start, resumed.done, resumed.next_group)
            except BaseException as exc:
                self._stop_robot()
                where = self.writer.path if self.writer is not None else self.out_path
                instead = stopped(exc, self.summary.samples, where, self.progress, self.continue_hint)
                if instead is None:
                    raise
                raise instead from exc
        return self.summary

    def _stop_robot(self) -> None:
        if self.allowed:
            with contextlib.suppress(Exception):
                self.robot.stop()

    def _real_operator(self):
        from hybrid_handeye.acquire.operator import PromptOperator, WatchingOperator

        if self.session_settings.watch_board and self.fixed:
            name = self.fixed[0]
            return WatchingOperator(lambda: board_pose(self.cameras[name], self.models[name], self.judge,
                                                       self.capture_settings), self.progress)
        return PromptOperator(self.progress)

    def _init_guesses(self) -> None:
        for name in self.fixed:
            if self.rig.cameras[name].true_pose is not None and self.simulated:
                self.Y_guess[name] = np.asarray(self.rig.cameras[name].true_pose, float)
        for name in self.wrist:
            if self.plan_settings.wrist_guess is not None:
                self.X_guess[name] = self.plan_settings.wrist_guess
            elif self.rig.cameras[name].true_pose is not None:
                self.X_guess[name] = np.asarray(self.rig.cameras[name].true_pose, float)
            else:
                self.X_guess[name] = np.eye(4)  # camera looking along the tool's z axis, at the tcp

    def _read_resume(self) -> Resumed:
        if self.resume is None:
            return Resumed()
        resumed = read_resume(self.resume, self.rig, self.where)
        for sample in resumed.samples:
            self._keep(sample)
        self.summary.resumed = True
        return resumed

    def _keep(self, sample: Sample) -> None:
        for name, view in sample.views.items():
            view.image = None
            bucket = self.summary.accepted if view.accepted else self.summary.rejected
            bucket[name] = bucket.get(name, 0) + 1
        self.samples.append(sample)
        self.summary.samples += 1
        self.summary.groups_in_file.add(int(sample.group))

    # ------------------------------------------------------------------ recording
    def _record(self, locked, intrinsics, T_start, done_groups: set, next_group: int) -> None:
        from hybrid_handeye.recordings.writer import RecordingWriter

        cs = self.capture_settings
        if self.resume is not None:
            self.writer = RecordingWriter.resume(self.resume, cs.image_format, cs.jpeg_quality)
        else:
            meta = self._meta(self.robot, self.cameras, locked, intrinsics, T_start)
            self.writer = RecordingWriter(self.out_path, meta, cs.image_format, cs.jpeg_quality)
        with self.writer, self._prefilled():
            self.summary.groups_completed = len(done_groups)
            if done_groups:
                partial = len(self.summary.groups_in_file - done_groups)
                note = f" (and {partial} incomplete group{'s' if partial > 1 else ''})" if partial else ""
                self.progress(f"resuming {self.writer.path}: {len(done_groups)} of {self.n_groups} groups "
                              f"complete{note}, {self.summary.samples} samples kept")
                self._report_estimate()
            gid = next_group
            failed = 0
            while self.summary.groups_completed < self.n_groups:
                complete = self._group(gid, self.summary.groups_completed + 1)
                gid += 1
                if complete:
                    self.summary.groups_completed += 1
                    failed = 0
                else:
                    failed += 1
                    if failed >= MAX_INCOMPLETE_GROUPS and self.mode == "freedrive":
                        raise freedrive_gave_up(failed, self.n_moves, self.session_settings.freedrive_timeout_s,
                                                self.writer.path)
                    if failed >= MAX_INCOMPLETE_GROUPS:
                        raise SessionGaveUp(
                            f"{failed} board poses in a row gave fewer than {self.n_moves} good samples (see the "
                            "skip events: poses out of reach, refused by the envelope, or views rejected). Place "
                            "the board nearer the middle of the cameras' views, widen the motion section of the "
                            f"{self.where} or lower plan.moves_per_group, then --resume {self.writer.path}.")
                if complete and (self._report_estimate() or self.target_reached):
                    self.summary.stopped_early = True
                    self.summary.target_sigma_mm = self.target_sigma_mm
                    self.summary.target_sigma_deg = self.target_sigma_deg
                    self.progress(f"target uncertainty reached (every camera's {self.summary.target_text()}); "
                                  "stopping.")
                    self.event("note", None, "target uncertainty reached",
                                {"target_sigma_mm": self.target_sigma_mm, "target_sigma_deg": self.target_sigma_deg})
                    break
            if self.plan_settings.validation_moves and self.last_home is not None:
                self._validate()
            self.summary.path = self.writer.path

    def _validate(self) -> None:
        from hybrid_handeye.acquire.validation_moves import validation_lines, validation_moves

        gid, T_home, home = self.last_home
        self.progress(f"validation: {self.plan_settings.validation_moves} fresh moves the solve will not use")
        if validation_moves(self, gid, T_home, home):
            for line in validation_lines(self):
                self.progress(line)

    def event(self, kind: str, group: int | None, message: str, data: dict | None = None) -> None:
        self.summary.events[kind] = self.summary.events.get(kind, 0) + 1
        self.observer.event(kind, group, message, data or {})
        if self.writer is not None and not self.writer.closed:
            self.writer.write_event(Event(kind, time.time_ns(), group=group, message=message,
                                          data=plain(data or {})))

    def _state(self):
        return self.faults.state()

    def _move(self, T: np.ndarray, group: int) -> bool:
        """Move through the limiter, recovering from faults; False when the move was given up."""
        return self.faults.move(self.limiter, T, group)

    def capture(self, group: int, index: int, reference: dict[str, float] | None = None) -> Capture:
        def on_retry(name, why):
            self.event("retry", group, f"{name}: {why}"[:500], {"camera": name})

        # a simulated arm on a virtual clock is waited for in its time: the steady wait then ends on
        # the same reading in every run (on the host's clock, which one depends on scheduling)
        own = getattr(self.robot, "wait_clock", lambda: None)()
        sleep, clock = (own.sleep, own.now) if own is not None else (self.sleep, time.monotonic)

        def grab() -> Capture:
            cap = capture_sample(self.robot, self.cameras, self.models, self.judge, self.capture_settings,
                                 group, index, on_retry=on_retry, sleep=sleep, reference=reference, clock=clock)
            self.observer.captured(group, index, cap)
            return cap

        return self.faults.retry(grab, group, "the robot kept faulting while capturing; check the cell and --resume.")

    def _home_view(self, group: int, pos: int) -> Capture:
        """Board placement, then a capture at the home pose that every camera must accept (the
        wrist camera is first turned to the board when only the fixed cameras see it)."""
        hint, suggested = "", self._suggest(group)
        for attempt in range(PLACEMENT_ATTEMPTS):
            place_board(self.operator, group, self.n_groups, "; ".join(h for h in (suggested[1], hint) if h),
                        suggested[0], attempt)
            cap = self.capture(group, -1)
            if not cap.complete and self.mode == "auto" and self.allowed and not self.dry_run \
                    and self._aim(group, cap):
                cap = self.capture(group, -1)
            if cap.complete:
                return cap
            hint = "; ".join(f"{n}: {r.replace('_', ' ')}" for n, r in cap.reasons().items())
            self.event("retry", group, f"board placement {attempt + 1} not seen well: {hint}", cap.reasons())
            self.progress(f"  the board is not seen well ({hint}); place it again")
        raise SessionError(f"after {PLACEMENT_ATTEMPTS} placements the cameras still do not all see the board "
                           f"({hint}). Place it closer to the middle of every camera's view, check the lighting "
                           "and the rig file's board section, then --resume.")

    def _suggest(self, group: int) -> tuple[np.ndarray | None, str]:
        """``(T_base_board, text)`` of the suggested placement (acquire/placement.py), or (None, "")."""
        if not self.plan_settings.suggest_board or self.dry_run or self.writer is None:
            return None, ""
        from hybrid_handeye.acquire.placement import suggest

        sug = suggest(self, group, rng=self.plan_settings.seed * 7919 + group)
        if sug is None:
            return None, ""
        self.progress(f"  suggested board pose: {sug.text} (expected 1-sigma after its group "
                      f"{sug.expected.worst_mm:.2f} mm / {sug.expected.worst_deg:.3f} deg)")
        self.event("note", group, f"suggested board pose: {sug.text}",
                   {"T_base_board": sug.T_base_board.tolist()})
        return sug.T_base_board, sug.text

    def _group(self, gid: int, pos: int) -> bool:
        """One board pose; True when it got all its moves."""
        self.progress(f"{group_title(gid, pos, self.n_groups)}: placing the board")
        self.observer.group_started(gid, pos, self.n_groups, self.n_moves)
        home = self._home_view(gid, pos)
        self.writer.begin_group(gid, message=f"board pose {pos} of {self.n_groups}")
        T_home = home.sample.T_base_tcp
        if self.mode == "freedrive":
            got = freedrive_group(self, gid, pos, self._simulated_hand(gid, T_home, home))
        else:
            got = self._auto_group(gid, pos, T_home, home)
            self.last_home = (gid, T_home, home)
        complete = got >= self.group_moves or self.target_reached
        told = f"{got} of {self.group_moves} moves" + ("" if complete else " (incomplete)")
        self.writer.write_event(Event("group_end", time.time_ns(), group=gid, message=told,
                                      data={"complete": complete, "samples": got}))
        if not complete:
            self.progress(f"group {group_number(gid)}: only {got} of {self.n_moves} good samples; this board pose "
                          "is repeated")
        return complete

    def write(self, cap: Capture) -> None:
        stored = self.writer.write_sample(cap.sample)
        if self.prefill is not None:
            self.prefill.written(cap.sample, stored)
        self._keep(cap.sample)

    @contextlib.contextmanager
    def _prefilled(self):
        """The capture's detections into the recording's detection cache (acquire.detection_prefill),
        saved when the recording ends, however it ends."""
        from hybrid_handeye.acquire.detection_prefill import DetectionPrefill

        self.prefill = DetectionPrefill(self.writer.path, self.rig.board, self.capture_settings.detector)
        self.judge.on_detected = self.prefill.seen
        try:
            yield
        finally:
            self.judge.on_detected = None
            self.prefill.save()

    def _report_estimate(self) -> bool:
        """Shows the live calibration; True when the target uncertainty is reached."""
        ests = [estimate(self.samples, w, f, robot=self.writer.meta.robot, accuracy=self.kinematic_accuracy)
                for w, f in camera_pairs(self.wrist, self.fixed)]
        self.summary.estimates = ests
        self.observer.estimated(ests, self.summary.groups_completed)
        if not ests:
            return False
        self.progress(f"calibration after {self.summary.groups_completed} groups:")
        for line in estimate_lines(ests, self.summary.truth, self.target_sigma_mm):
            self.progress(line)
        for e in ests:
            if e.problem is None and e.X is not None and e.groups >= 2:
                self.X_guess[e.wrist] = e.X  # plan and aim with the measured mounts from now on
                self.Y_guess[e.fixed] = e.Y
        reached = target_reached(ests, self.target_sigma_mm, self.target_sigma_deg)
        if self.target_sigma_mm is not None and not reached:
            left = placements_left(ests, self.target_sigma_mm)
            if left is not None:
                n = max(left, 1)
                self.progress(f"  expected: about {n} more board placement{'s' if n > 1 else ''} to reach "
                              f"{self.target_sigma_mm:g} mm")
        return reached

    def _target_after_move(self) -> bool:
        """With a target: True (and ``target_reached`` set) once the live estimate after this move reaches it."""
        if self.target_sigma_mm is None and self.target_sigma_deg is None:
            return False
        ests = [estimate(self.samples, w, f, robot=self.writer.meta.robot, accuracy=self.kinematic_accuracy)
                for w, f in camera_pairs(self.wrist, self.fixed)]
        self.target_reached = target_reached(ests, self.target_sigma_mm, self.target_sigma_deg)
        return self.target_reached

    def _dry_run(self) -> SessionSummary:
        gid = 0
        self.progress("dry run: nothing is moved or recorded")
        home = self._home_view(gid, 1)
        if self.mode == "freedrive":
            self.progress("freedrive mode: the operator moves the arm; there is no plan to show")
            return self.summary
        plan = self._plan(gid, home.sample.T_base_tcp, home, self.n_moves, 0)
        self.summary.planned = [T.copy() for T in plan.targets]
        for line in plan_lines(plan):
            self.progress(line)
        if self.paths is not None:
            self.progress(f"path check: {len(plan.rejected)} planned move(s) refused and replaced or dropped (above); "
                          f"every move listed passes along its whole path ({self.paths.describe()})")
        return self.summary


def run_session(rig: Rig, out_path, *, move: bool | None = None, dry_run: bool = False, resume=None,
                groups: int | None = None, progress: Callable[[str], None] = print,
                target_sigma_mm: float | None = None, freedrive: bool | None = None,
                operator=None, observer: SessionObserver | None = None, continue_hint=resume_hint,
                target_sigma_deg: float | None = None) -> SessionSummary:
    """Runs a guided acquisition on ``rig`` into ``out_path`` (a new .mcap) or continues
    ``resume=REC.mcap``. A real robot moves only with ``move=True`` or ``motion.allow: true``;
    ``dry_run`` plans the first group without moving or recording; ``groups`` overrides
    ``plan.groups``; ``target_sigma_mm`` stops once every camera's 1-sigma translation is at most
    that (``target_sigma_deg``: and every rotation 1-sigma at most that), checked after every move;
    ``freedrive`` overrides ``plan.mode``; ``operator`` (``place_board(group, n_groups,
    hint=...)``) replaces the rig's or the terminal's; ``observer`` (the live view) is told;
    ``continue_hint(path)`` says how to go on after a stop."""
    session = Session(rig, out_path, move=move, dry_run=dry_run, resume=resume, groups=groups, progress=progress,
                      target_sigma_mm=target_sigma_mm, freedrive=freedrive, operator=operator, observer=observer,
                      continue_hint=continue_hint, target_sigma_deg=target_sigma_deg)
    return session.run()

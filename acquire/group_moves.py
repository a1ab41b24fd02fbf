"""A session's arm moves within one board pose (the mixin :class:`GroupMoves` of
:class:`acquire.session.Session`): the path checker and where a path starts, what the motion
gate admits, aiming the wrist camera at the board, planning the group (geometric, or the
information planner's choice) and visiting it, and the simulated hand's views in freedrive."""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.capture import Capture
from hybrid_handeye.acquire.live_estimate import group_title, move_line
from hybrid_handeye.acquire.path_check import PathChecker, arm_model_of, board_capsules, camera_capsule
from hybrid_handeye.acquire.planner import (
    BoardView,
    PathStart,
    Plan,
    aim_at_board,
    axis_spread,
    plan_group,
    probe_turns,
)

REPLACEMENT_ROUNDS = 2  # extra planning rounds for poses whose views failed


class GroupMoves:
    """The arm's part of a group; ``self`` is the :class:`acquire.session.Session`."""

    def _path_checker(self, robot) -> PathChecker | None:
        """The path checker of the connected arm (the wrist cameras as capsules on the tool), which
        the limiter applies to every move; None, with a warning, when the arm has no model here."""
        model = arm_model_of(robot, self._state())
        if model is None:
            self.progress(f"  warning: no DH table here reproduces the robot's pose at its joints (model "
                          f"{robot.info().model!r}): moves are checked at their ends only, not along their paths")
            return None
        checker = PathChecker(model, self.limiter.capped(None, None)[0], envelope=self.limiter.violation,
                              tool=[camera_capsule(self.X_guess[w]) for w in self.wrist])
        self.limiter.paths = checker.gate()
        return checker

    def _path_start(self, T_base_board: np.ndarray) -> PathStart | None:
        """Where the arm is now and the checker with the board (at ``T_base_board``) as an obstacle,
        which the limiter then applies too."""
        if self.paths is None:
            return None
        checker = self.paths.with_obstacles(board_capsules(T_base_board, self.rig.board.size_m))
        self.limiter.paths = checker.gate()
        st = self._state()
        return PathStart(st.T_base_tcp, st.joints, checker)

    def _admissible(self, T: np.ndarray) -> str | None:
        why = self.limiter.violation(T)
        if why is None and self.reachable is not None:
            ok = self.faults.reachable(self.reachable, T)  # None: the robot cannot tell (e.g. read-only)
            if ok is not None and not ok:
                why = "not reachable (joint limits / inverse kinematics / the controller's safety limits)"
        return why

    def _aim(self, group: int, cap: Capture) -> bool:
        """Turn the first wrist camera towards the board a fixed camera sees (needs a guess of that
        fixed camera's pose: its simulated true_pose or the live estimate). True when it moved."""
        wrist = self.wrist[0]
        fixed = next((f for f in self.fixed if cap.sample.views[f].accepted and f in self.Y_guess), None)
        if fixed is None:
            return False
        K = self.models[wrist].K
        intr = self.rig.cameras[wrist].intrinsics
        width = intr.size[0] if intr else 2 * K[0, 2]
        W = self.Y_guess[fixed] @ cap.sample.views[fixed].T_cam_board
        start = self._path_start(W)

        ends: dict[bytes, np.ndarray] = {}  # the joints each passing aim ends at, for its room

        def admissible(T: np.ndarray) -> str | None:
            why = self._admissible(T)
            if why or start is None:
                return why
            v = start.checker.check(start.joints, T, start.T_base_tcp)
            if v.ok:
                ends[T.tobytes()] = v.q_end
            return v.reason

        def room(T: np.ndarray, pivot: np.ndarray) -> float:
            probes = probe_turns(T, self.X_guess[wrist], pivot, self.plan_settings.min_angle_deg)
            return float(np.mean([start.checker.check(ends[T.tobytes()], P, T).ok for P in probes]))

        best = aim_at_board(W, self.rig.board, self.X_guess[wrist], cap.sample.T_base_tcp, K, width, admissible,
                            room=None if start is None else room)
        if best is None:
            self.event("note", group, "cannot turn the wrist camera to the board inside the motion envelope")
            return False
        self.progress("  turning the wrist camera to the board")
        return self._move(best, group)

    def _plan(self, gid: int, T_home, home: Capture, n: int, round_: int, wanted: int | None = None) -> Plan:
        """``n`` targets (``wanted`` of them needed: the rest are spares)."""
        cam = self.wrist[0]
        view = home.sample.views[cam]
        from hybrid_handeye.calibrate.board import object_points

        spec = self.rig.board
        intr = self.models[cam]
        img = view.image if isinstance(view.image, np.ndarray) else None
        image_size = None if img is None else (img.shape[1], img.shape[0])
        bv = BoardView(view.T_cam_board, spec.size_m, object_points(spec)[1], intr.K, image_size)

        seed = self.plan_settings.seed * 1000003 + gid * 101 + round_
        start = self._path_start(T_home @ self.X_guess[cam] @ view.T_cam_board)
        plan = plan_group(T_home, self.X_guess[cam], bv, self.plan_settings, self._admissible, rng=seed, n=n,
                          path=start)
        self.observer.planned(gid, plan.targets)
        self.summary.path_rejected.extend(plan.rejected)
        for line in plan.rejected:
            self.event("note", gid, f"path check: {line}")
            self.progress(f"  path check refused {line}")
        for note in plan.notes:
            self.event("note", gid, f"plan: {note}")
            self.progress(f"  plan: {note}")
        if round_ == 0 and plan.targets:
            d = float(np.linalg.norm(tf.transform_points(bv.T_cam_board, bv.centre[None])[0]))
            spread = axis_spread(np.array([T_home] + plan.targets))
            spare = 0 if wanted is None else len(plan.targets) - wanted
            what = (f"{len(plan.targets)} moves" if spare <= 0 else
                    f"{wanted} views for the simulated hand (and {spare} spare in case one is rejected)")
            self.progress(f"  planned {what} about the board centre {d:.2f} m from the wrist "
                          f"camera, axis spread {spread:.2f}")
        return plan

    def _targets(self, gid: int, T_home, home: Capture, need: int, round_: int) -> tuple[list[np.ndarray], bool]:
        """The next targets and whether the path back home passed the path check."""
        if self.plan_settings.strategy == "information":
            from hybrid_handeye.acquire.info_planner import session_plan

            return session_plan(self, gid, T_home, home, need, round_)
        plan = self._plan(gid, T_home, home, need, round_)
        return plan.targets, plan.returns_home

    def _auto_group(self, gid: int, pos: int, T_home, home: Capture) -> int:
        got, returns_home = 0, True
        self.group_moves = self.n_moves
        for round_ in range(REPLACEMENT_ROUNDS + 1):
            need = self.group_moves - got
            if need <= 0 or self.target_reached:
                break
            if round_ and returns_home:  # the replacements are turns from the home pose: planned from there
                self._move(T_home, gid)
            targets, returns_home = self._targets(gid, T_home, home, need, round_)
            if round_:
                self.progress(f"  planning {need} replacement poses")
            for T in targets:
                if not self._move(T, gid):
                    continue
                cap = None
                for attempt in range(self.capture_settings.pose_retries + 1):
                    cap = self.capture(gid, self.writer.next_sample_index, home.sharpness)
                    if cap.complete:
                        break
                    self.event("retry", gid, f"views rejected: {cap.reasons()}",
                                {"reasons": cap.reasons(), "corners": cap.corners(), "attempt": attempt + 1})
                if cap.any_accepted:
                    self.write(cap)
                if cap.complete:
                    got += 1
                    self.progress(move_line(group_title(gid, pos, self.n_groups), got, self.group_moves, cap))
                    if self._target_after_move():
                        break
                else:
                    self.event("skip", gid, f"pose dropped: {cap.reasons()}",
                                {"reasons": cap.reasons(), "corners": cap.corners()})
                    self.progress(move_line(group_title(gid, pos, self.n_groups), got, self.n_moves, cap,
                                            " -- rejected, will be replaced"))
                if got >= self.group_moves:
                    break
        if returns_home:
            self._move(T_home, gid)
        else:
            self.event("note", gid, "the path back to the group's home pose is refused: the arm stays at its last pose")
        return got

    def _simulated_hand(self, gid: int, T_home, home: Capture):
        """On the simulated rig nobody's hand is on the arm: the operator model drags it (in
        freedrive, no motion command) through planned views, so ``--freedrive`` runs unattended
        there too. None on a real rig: a person moves the arm."""
        guide = getattr(self.operator, "hand_guide", None)
        if guide is None:
            return None
        plan = self._plan(gid, T_home, home, self.n_moves + REPLACEMENT_ROUNDS, 0, wanted=self.n_moves)
        return iter(plan.targets)

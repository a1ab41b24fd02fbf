"""The information planner (``plan.strategy: information``): a group's arm moves chosen, among the
geometric planner's candidates, by how much each shrinks the 1-sigma that matters.

Candidates: :func:`acquire.planner.plan_group` asked for ``plan.candidates`` poses (each one
already passed the motion envelope, the robot's reachability and the board-in-view checks, as
every geometric move does; the session's motion gate checks each again when it moves). The
geometric plan checked their paths in its own order; the moves chosen are visited in the order
chosen, so each pick is the best candidate whose path from the move before it passes the path
checker (before this, the motion gate refused 4-33 chosen moves per session on the way there in
5 of benchmarks/bench_planner.py's sessions, and its example cell's seed 2 session failed); the way
from the last pick back to the group's home pose is checked too (``returns_home``: when it is
refused the session leaves the arm there, as with a geometric plan). Score:
the expected 1-sigma of X and Y (:mod:`calibrate.design`: the image-level model's information at
the current estimate, the arm's reading noise and its kinematic accuracy as the solve takes
them) after adding the candidate to everything recorded so far and the moves already chosen;
the number minimised is the worst of the cameras' translation 1-sigma and rotation 1-sigma, each
over its target where the session has one, else over :data:`REFERENCE` (1 mm, 0.1 deg). (A
variant that scored each against its value before the group, to shrink the rotation too while
the translation sits on the arm's kinematic floor, measured worse on the benchmark's example
cell: 0.84 mm against 0.71 mm after 5 x 10 moves, the rotation 1-sigma the same.)
Greedy: the best candidate first, then the best given it, and so on; the group ends early when
the best next move shrinks the score by less than ``plan.min_gain`` of it (never before
``MIN_MOVES``).

Cost per decision: per candidate, once per group, its joints (the table's inverse kinematics)
for the kinematic sensitivity and its PnP information; then per pick one (12 + 6G)-square
eigen-decomposition per candidate left (G board poses so far). benchmarks/bench_planner.py
measured a median of 0.1-0.9 s per chosen move (max 3.8 s) for 40 candidates on the loaded 2-core
test machine (by its load), most of it the inverse kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf

if TYPE_CHECKING:
    from hybrid_handeye.acquire.session import Session

REFERENCE = (1.0, 0.1)  # mm, deg: 0.1 deg of rotation 1-sigma weighs as 1 mm (its lever at 0.57 m)
MIN_MOVES = 3  # a group keeps at least this many moves (its board pose needs them)


@dataclass
class InfoPlan:
    targets: list[np.ndarray]  # T_base_tcp in the order chosen (most informative first)
    predicted: list  # calibrate.design.Sigma after each chosen move
    before: object | None  # the Sigma before the group (None: X and Y not determined yet)
    notes: list[str] = field(default_factory=list)
    returns_home: bool = True  # the path from the last move back to the home pose passes (or is not checked)


class ArmSensitivity:
    """The tool-frame sensitivity of a pose to the kinematic parameters: the recorded samples'
    from their joints, a candidate's from the joints the arm's table reaches it with."""

    def __init__(self, model, q_near: np.ndarray):
        self.model = model  # calibrate.bundle.kinematic.ArmModel
        self.arm = kinematics.ArmKinematics(params=model.params)
        self.T_flange_tcp = model.T_flange_tcp
        self.q_near = np.asarray(q_near, dtype=float)

    @property
    def prior(self) -> np.ndarray:
        return self.model.sigma

    def at_joints(self, q: np.ndarray) -> np.ndarray:
        from dataclasses import replace

        m = replace(self.model, joints={0: np.asarray(q, dtype=float)})
        return m.sensitivities([0])[0]

    def at_pose(self, T_base_tcp: np.ndarray) -> np.ndarray | None:
        q = self.arm.ik(T_base_tcp @ tf.inv_T(self.T_flange_tcp), near=self.q_near)
        return None if q is None else self.at_joints(q)


def arm_sensitivity(samples, robot: dict | None, accuracy) -> tuple[ArmSensitivity | None, str]:
    """The arm's kinematic model as the live estimate's 1-sigma has it (calibrate.solvers.arm_share),
    or None and why not."""
    from hybrid_handeye.calibrate.bundle.kinematic import arm_model
    from hybrid_handeye.calibrate.solvers.arm_share import _Arm

    used = [s for s in samples if getattr(s, "joints", None) is not None and np.shape(s.joints) == (6,)]
    if not used:
        return None, "no joint angles recorded yet"
    arm = _Arm(samples={i: (int(s.group), s.T_base_tcp) for i, s in enumerate(used)},
               joints={i: np.asarray(s.joints, dtype=float) for i, s in enumerate(used)}, robot=dict(robot or {}))
    model, why = arm_model(arm, accuracy)
    if model is None:
        return None, why
    return ArmSensitivity(model, used[-1].joints), ""


def recorded_design(samples, wrist: str, fixed: str, X, Y, points, cameras: dict, arm: ArmSensitivity | None,
                    pixel_sigma_px: float = 0.3, kin_estimate: bool = False):
    """A :class:`calibrate.design.Design` of the samples both cameras accepted, at ``X``, ``Y``
    (each group's board pose from the fixed camera's first view of it); ``kin_estimate``: the
    arm's kinematic error estimated, not considered (``plan.kinematics``)."""
    from hybrid_handeye.calibrate.design import Design

    d = Design(np.asarray(X, float), np.asarray(Y, float), points, cameras[wrist], cameras[fixed],
               pixel_sigma_px=pixel_sigma_px, kin_prior=None if arm is None else arm.prior,
               kin_estimate=kin_estimate)
    boards: dict[int, np.ndarray] = {}
    for s in samples:
        vw, vf = s.views.get(wrist), s.views.get(fixed)
        if vw is None or vf is None or not (vw.accepted and vf.accepted) or vf.T_cam_board is None:
            continue
        W = boards.setdefault(int(s.group), d.Y @ vf.T_cam_board)
        L = None if arm is None or s.joints is None else arm.at_joints(s.joints)
        d.add(s.T_base_tcp, W, L)
    return d


def choose_moves(design, W: np.ndarray, candidates: list[np.ndarray], n: int, arm: ArmSensitivity | None,
                 min_gain: float = 0.0, target: tuple[float | None, float | None] = (None, None),
                 path=None, home: np.ndarray | None = None) -> InfoPlan:
    """Up to ``n`` of ``candidates`` (T_base_tcp, all in the group whose board pose is ``W``),
    greedily by the expected 1-sigma; ``design`` (a :class:`calibrate.design.Design`) is extended
    with the chosen moves. ``target``: the session's (mm, deg) targets, the score's references.
    ``path`` (an :class:`acquire.planner.PathStart`: where the arm is and the path checker): each
    pick is the best candidate whose path from the move before it (in the order chosen, which is
    the order visited) passes the checker, so no move is proposed that the motion gate refuses;
    then ``returns_home`` says whether the way from the last one back to ``home`` (T_base_tcp,
    default ``path``'s start) passes."""
    j = design.group(W)
    terms = []
    for T in candidates:
        L = None if arm is None else arm.at_pose(T)
        terms.append(None if arm is not None and L is None else design.terms(T, j, L))
    left = [i for i, t in enumerate(terms) if t is not None]
    before = design.sigma()
    ref = _references(target)
    plan = InfoPlan(targets=[], predicted=[], before=before)
    if len(left) < len(candidates):
        plan.notes.append(f"{len(candidates) - len(left)} candidates dropped: the arm's table does not reach them")
    current = None if before is None else before.score(*ref)
    here = None if path is None else (np.asarray(path.T_base_tcp, float), np.asarray(path.joints, float))
    refused = 0
    while left and len(plan.targets) < n:
        sig = [design.sigma_with(terms[i]) for i in left]
        scores = [np.inf if s is None else s.score(*ref) for s in sig]
        k, q_end, tried = _passing(scores, [candidates[i] for i in left], path, here)
        refused += tried
        if k is None:
            plan.notes.append(f"the path check refused the way to each of the {len(left)} candidates left "
                              f"after {len(plan.targets)} moves")
            break
        if min_gain > 0 and np.isfinite(scores[k]) and current is not None and len(plan.targets) >= MIN_MOVES \
                and current - scores[k] < min_gain * current:
            plan.notes.append(f"group ended after {len(plan.targets)} moves: one more would shrink the 1-sigma by "
                              f"{100 * (current - scores[k]) / current:.1f}% (< plan.min_gain {100 * min_gain:g}%)")
            break
        i = left.pop(k)
        design.add_terms(terms[i])
        plan.targets.append(candidates[i])
        plan.predicted.append(sig[k])
        current = scores[k] if np.isfinite(scores[k]) else None
        if path is not None:
            here = (candidates[i], q_end)
    if refused:
        plan.notes.append(f"{refused} better-scored candidates passed over: the path check refused the way "
                          "there from the move before")
    if path is not None and plan.targets:
        T_home = np.asarray(path.T_base_tcp if home is None else home, dtype=float)
        plan.returns_home = bool(path.checker.check(here[1], T_home, here[0]).ok)
    return plan


def _passing(scores: list[float], poses: list[np.ndarray], path, here) -> tuple[int | None, np.ndarray | None, int]:
    """``(index, joints there, candidates refused before it)``: the best-scored of ``poses`` whose
    path from ``here`` (T_base_tcp, joints) the checker passes; the best one without a ``path``."""
    order = np.argsort(scores, kind="stable")
    if path is None:
        return int(order[0]), None, 0
    for tried, k in enumerate(order):
        v = path.checker.check(here[1], poses[k], here[0])
        if v.ok:
            return int(k), v.q_end, tried
    return None, None, len(order)



def _references(target) -> tuple[float, float]:
    """The score's (mm, deg): the session's targets, each where given, else :data:`REFERENCE`."""
    mm, deg = target
    return (mm or REFERENCE[0], deg or REFERENCE[1])


def session_plan(session: Session, gid: int, T_home: np.ndarray, home, need: int,
                 round_: int) -> tuple[list[np.ndarray], bool]:
    """The next ``need`` moves of group ``gid`` for the session (``home`` its home capture):
    chosen by information among ``plan.candidates`` geometric ones, or the geometric plan itself
    when there is no fixed camera or no guess of its pose yet. The session's ``group_moves``
    becomes the number of moves the group needs (fewer when ``plan.min_gain`` ended it early)."""
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.calibrate.design import CameraModel

    ps = session.plan_settings
    wrist = session.wrist[0]
    fixed = next((f for f in session.fixed if f in session.Y_guess and home.sample.views[f].accepted), None)
    pool = session._plan(gid, T_home, home, max(need, ps.candidates) if fixed else need, round_, wanted=need)
    if fixed is None:
        return pool.targets, pool.returns_home
    cams = {}
    for name in (wrist, fixed):
        size = session.intrinsics[name]["size"]
        cams[name] = CameraModel(session.models[name].K, (int(size[0]), int(size[1])))
    arm, why = arm_sensitivity(session.samples + [home.sample], session.writer.meta.robot, session.kinematic_accuracy)
    X, Y = session.X_guess[wrist], session.Y_guess[fixed]
    points = object_points(session.rig.board)[1]
    design = recorded_design(session.samples, wrist, fixed, X, Y, points, cams, arm,
                             kin_estimate=ps.kinematics == "estimate")
    W = Y @ home.sample.views[fixed].T_cam_board
    min_gain = ps.min_gain if round_ == 0 else 0.0  # replacements fill the group the plan asked for
    plan = choose_moves(design, W, pool.targets, need, arm, min_gain,
                        (session.target_sigma_mm, session.target_sigma_deg), path=session._path_start(W),
                        home=T_home)
    if round_ == 0:
        session.group_moves = len(plan.targets) if len(plan.targets) < need and min_gain > 0 else session.n_moves
        last = plan.predicted[-1] if plan.predicted else None
        arm_note = "" if arm is not None else f"; the arm's kinematics taken as exact ({why})"
        if last is not None:
            session.progress(f"  information plan: {len(plan.targets)} of {len(pool.targets)} candidates, expected "
                             f"1-sigma after them {last.worst_mm:.2f} mm / {last.worst_deg:.3f} deg{arm_note}")
    for note in plan.notes:
        session.event("note", gid, f"plan: {note}")
        session.progress(f"  plan: {note}")
    return plan.targets, plan.returns_home

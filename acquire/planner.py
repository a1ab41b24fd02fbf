"""Motion planning: the arm poses of one group, around the wrist camera's current view of the board.

Every pose is the group's home pose turned about an axis through the *pivot*, the board centre
as the wrist camera sees it: ``T = Rot_p(axis, angle) @ T_home``. A rotation about a point keeps
that point fixed, so (with a good guess of ``T_tcp_wrist``) the board centre stays at the same
pixel and the same distance while the viewing angle changes: the board stays in view at the
distance the operator chose, and the rotation axes (the screw axes AXB = YC needs to be
non-parallel) are spread over a hemisphere of directions around the view, alternating in sign.

A pose the envelope or the robot refuses is tried again with a smaller angle, the other sign,
and then a fresh axis; a plan that cannot find enough poses says so in ``notes``. Given a path
checker (:mod:`acquire.path_check`) and the joints the arm is at, every move of the plan, in the
order it is visited, and from its end back to the home pose, is then checked along its whole
path; a move the checker refuses is replaced by one with the same information (the same axis or
one within :data:`NEARBY_AXIS_DEG` of it, an angle in the plan's range) whose path passes, or
visited after the others when its own path passes from there, or (none passing) by one of
:data:`PATH_SPARES` fresh turns; never sent; what was refused and why is in ``rejected``. The
wrist camera is aimed at a board (:func:`aim_at_board`) from a pose that leaves such turns room.

Rig file section ``plan:`` (all optional)::

    plan:
      groups: 5                  # board poses per session
      moves_per_group: 10
      min_angle_deg: 15          # rotation about the pivot
      max_angle_deg: 30
      floor_angle_deg: 6         # smallest angle tried before a fresh axis
      max_view_angle_deg: 60     # board normal vs. wrist camera axis
      mode: auto                 # auto (the tool moves the arm) | freedrive (moved by hand)
      seed: 0
      wrist_guess: [x, y, z, rx, ry, rz]   # rough T_tcp_wrist for the pivot (default: the
                                          # camera's true_pose on a simulated rig, else the tcp)
      strategy: geometric        # geometric (these poses) | information (acquire/info_planner.py:
                                 # the moves chosen among `candidates` such poses by what they teach)
      candidates: 40             # poses the information planner chooses each group's moves from
      min_gain: 0.0              # information: end a group early when one more move would shrink
                                 # the worst 1-sigma by less than this fraction (0: never)
      kinematics: consider       # information: the arm's kinematic error in the expected 1-sigma as the
                                 # live estimate has it (consider: its stated accuracy, a floor) or as
                                 # the offline solve does (estimate: the data narrow it)
      suggest_board: false       # tell the operator where to put the board next (acquire/placement.py;
                                 # the simulated operator follows it)
      validation_moves: 0        # moves after the last group that the solve does not use, their
                                 # views predicted from the result (acquire/validation_moves.py)
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import SessionError
from hybrid_handeye.settings import parse_section, setting

MODES = ("auto", "freedrive")
STRATEGIES = ("geometric", "information")
DESIGN_KINEMATICS = ("consider", "estimate")
ANGLE = dict(lo=0, hi=90, lo_open=True)  # degrees in (0, 90]


def _wrist_guess(v) -> np.ndarray:
    """[x, y, z, rx, ry, rz] or a 4x4 as the 4x4 T_tcp_wrist."""
    try:
        g = np.asarray(v, dtype=float)
        guess = tf.T_from_pose6(g.reshape(6)) if g.size == 6 else g.reshape(4, 4)
    except (TypeError, ValueError):
        guess = None
    if guess is None or not tf.is_rigid(guess, 1e-6):
        raise ValueError("must be [x, y, z, rx, ry, rz] (metres, rotation vector) or a 4x4 rigid transform: "
                         "a rough T_tcp_wrist.")
    return guess


MAX_MOVES_PER_GROUP = 100  # beyond ~30 a group adds little; 1000 took 90 s to plan without a word


@dataclass(frozen=True)
class PlanSettings:
    groups: int = setting(5, lo=1)
    moves_per_group: int = setting(10, lo=1, hi=MAX_MOVES_PER_GROUP)
    min_angle_deg: float = setting(15.0, **ANGLE)
    max_angle_deg: float = setting(30.0, **ANGLE)
    floor_angle_deg: float = setting(6.0, **ANGLE)
    max_view_angle_deg: float = setting(60.0, **ANGLE)
    mode: str = setting("auto", choices=MODES)
    seed: int = setting(0, lo=0)
    wrist_guess: Any | None = setting(None, convert=_wrist_guess)  # 4x4 T_tcp_wrist (ndarray) or None
    strategy: str = setting("geometric", choices=STRATEGIES)
    candidates: int = setting(40, lo=1)
    min_gain: float = setting(0.0, lo=0, hi=1)
    validation_moves: int = setting(0, lo=0)
    kinematics: str = setting("consider", choices=DESIGN_KINEMATICS)
    suggest_board: bool = False

    @classmethod
    def from_section(cls, section: dict | None, where: str = "rig file") -> PlanSettings:
        """The rig file's ``plan:`` mapping; raises :class:`SessionError` naming the key."""
        s = parse_section(cls, section, where, error=SessionError, prefix="plan.")
        if not s.floor_angle_deg <= s.min_angle_deg <= s.max_angle_deg:
            raise SessionError(f"{where}: plan angles must satisfy floor_angle_deg <= min_angle_deg <= "
                               f"max_angle_deg (got {s.floor_angle_deg}, {s.min_angle_deg}, {s.max_angle_deg}).")
        return s


@dataclass(frozen=True)
class BoardView:
    """What the planner needs to keep the board in the wrist camera's view."""

    T_cam_board: np.ndarray  # the wrist camera's PnP board pose at the home pose
    board_size_m: tuple[float, float]  # width (x), height (y) of the chessboard area
    points: np.ndarray  # (N, 3) board points to keep in the image (e.g. the inner corners)
    K: np.ndarray | None = None  # wrist camera intrinsics; None skips the image check
    image_size: tuple[int, int] | None = None  # width, height
    margin_px: float = 8.0

    @property
    def centre(self) -> np.ndarray:
        return np.array([self.board_size_m[0] / 2, self.board_size_m[1] / 2, 0.0])


@dataclass
class Plan:
    targets: list[np.ndarray]  # T_base_tcp per move, in the order to visit them
    axes_base: list[np.ndarray]  # unit rotation axis (base frame) per target
    angles_deg: list[float]  # signed rotation angle per target
    pivot_base: np.ndarray  # the point the rotations turn about
    notes: list[str] = field(default_factory=list)  # why candidates were dropped / too few poses
    rejected: list[str] = field(default_factory=list)  # moves the path checker refused, why, and what replaced them
    joints: list[np.ndarray] = field(default_factory=list)  # the joints at each target, from the path check
    returns_home: bool = True  # the path from the last target back to the home pose passes


def spread_axes(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` unit axes spread evenly over a hemisphere (a Fibonacci lattice, randomly turned about
    its pole) in the frame the caller gives them meaning in; the pole is +z."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n  # uniform in (0, 1]: equal areas on the hemisphere
    phi = i * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(0, 2 * np.pi)
    r = np.sqrt(np.maximum(0.0, 1.0 - z**2))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def rotate_about_point(T: np.ndarray, axis: np.ndarray, angle_rad: float, p: np.ndarray) -> np.ndarray:
    """``Rot_p(axis, angle) @ T``: the pose ``T`` turned about the line through ``p`` along ``axis``."""
    R = tf.exp_so3(np.asarray(axis, dtype=float) * angle_rad)
    M = tf.make_T(R, p - R @ p)
    return M @ T


def view_problem(T_base_cam: np.ndarray, T_base_board: np.ndarray, view: BoardView, max_view_angle_deg: float,
                 home_visible: float) -> str | None:
    """Why the board would be badly seen from camera pose ``T_base_cam``, or None."""
    T_cam_board = tf.inv_T(T_base_cam) @ T_base_board
    n_cam = T_cam_board[:3, 2]  # board z (into the board) in the camera frame
    tilt = float(np.degrees(np.arccos(np.clip(n_cam[2], -1.0, 1.0))))
    if tilt > max_view_angle_deg:
        return f"board seen {tilt:.0f} deg off its normal (plan.max_view_angle_deg {max_view_angle_deg:.0f})"
    P = tf.transform_points(T_cam_board, view.points)
    if np.any(P[:, 2] <= 0.05):
        return "board behind or too close to the camera"
    if view.K is not None and view.image_size is not None:
        frac = _visible_fraction(P, view)
        if frac < min(0.98, home_visible) * 0.9:
            return f"only {100 * frac:.0f}% of the board corners would be in the image"
    return None


def _visible_fraction(P_cam: np.ndarray, view: BoardView) -> float:
    uv = P_cam[:, :2] / P_cam[:, 2:3]
    uv = uv @ view.K[:2, :2].T + view.K[:2, 2]
    w, h = view.image_size
    m = view.margin_px
    inside = (uv[:, 0] >= m) & (uv[:, 0] <= w - m) & (uv[:, 1] >= m) & (uv[:, 1] <= h - m) & (P_cam[:, 2] > 0)
    return float(np.mean(inside))


@dataclass(frozen=True)
class PathStart:
    """Where the arm is when a plan starts (its TCP pose and joints) and the path checker its
    moves must pass (:class:`acquire.path_check.PathChecker`)."""

    T_base_tcp: np.ndarray
    joints: np.ndarray
    checker: Any


def plan_group(T_home: np.ndarray, T_tcp_cam: np.ndarray, view: BoardView, settings: PlanSettings,
               admissible: Callable[[np.ndarray], str | None], rng: np.random.Generator | int | None = None,
               n: int | None = None, path: PathStart | None = None) -> Plan:
    """The arm poses (T_base_tcp) of one group.

    ``T_home``: the TCP pose the group starts from and returns to; ``T_tcp_cam``: the best guess
    of the wrist camera's mount; ``view``: the board as the wrist camera sees it at ``T_home``;
    ``admissible(T)``: None when the robot may go to ``T`` (the limiter's envelope and the
    robot's reachability), else the reason. ``n`` defaults to ``settings.moves_per_group``.
    ``path``: where the arm is and the checker every move's path must pass (module docstring)."""
    rng = np.random.default_rng(rng)
    n = settings.moves_per_group if n is None else int(n)
    T_home = np.asarray(T_home, dtype=float)
    T_base_cam = T_home @ T_tcp_cam
    T_base_board = T_base_cam @ view.T_cam_board
    pivot = tf.transform_points(T_base_board, view.centre[None])[0]
    home_visible = 1.0
    if view.K is not None and view.image_size is not None:
        home_visible = _visible_fraction(tf.transform_points(view.T_cam_board, view.points), view)

    def check(T: np.ndarray) -> str | None:
        why = admissible(T)
        if why:
            return why
        return view_problem(T @ T_tcp_cam, T_base_board, view, settings.max_view_angle_deg, home_visible)

    R_cam = T_base_cam[:3, :3]
    # Axes in the camera frame, the pole along the view direction; 3n spares for refused axes.
    axes_cam = np.vstack([spread_axes(n, rng), spread_axes(3 * n, rng)])
    plan = Plan(targets=[], axes_base=[], angles_deg=[], pivot_base=pivot)
    reasons: dict[str, int] = {}
    want = n + (PATH_SPARES if path is not None else 0)  # spares for moves the path check drops
    for k, a_cam in enumerate(axes_cam):
        if len(plan.targets) >= want:
            break
        axis = R_cam @ a_cam
        sign = 1.0 if k % 2 == 0 else -1.0
        angle = rng.uniform(settings.min_angle_deg, settings.max_angle_deg)
        found = None
        while angle >= settings.floor_angle_deg - 1e-9 and found is None:
            for s in (sign, -sign):
                T = rotate_about_point(T_home, axis, np.radians(s * angle), pivot)
                why = check(T)
                if why is None:
                    found = (T, s * angle)
                    break
                m = re.search(r"(motion|plan)\.\w+", why)
                key = m.group(0) if m else why
                reasons[key] = reasons.get(key, 0) + 1
            angle *= 0.8
        if found is not None:
            plan.targets.append(found[0])
            plan.axes_base.append(axis)
            plan.angles_deg.append(float(found[1]))
    if len(plan.targets) < n:
        worst = sorted(reasons.items(), key=lambda kv: -kv[1])[:3]
        plan.notes.append(f"found {len(plan.targets)} of {n} poses; refused candidates: "
                          + "; ".join(f"{r} (x{c})" for r, c in worst))
    spares = list(zip(plan.targets[n:], plan.axes_base[n:], plan.angles_deg[n:]))
    del plan.targets[n:], plan.axes_base[n:], plan.angles_deg[n:]
    _order_by_travel(plan, T_home)
    if path is not None:
        _check_paths(plan, T_home, path, check, settings, rng, spares)
    return plan


PATH_SPARES = 3  # fresh turns planned beside a group's moves, for those no path and no replacement is found for
NEARBY_AXIS_DEG = (10.0, 20.0)  # how far a replacement's axis may turn from the refused move's
NEARBY_TRIES = 6  # directions tried at each of those angles


def _replacements(axis: np.ndarray, angle_deg: float, settings: PlanSettings, rng: np.random.Generator):
    """(axis, signed angle) pairs with the information of a refused move, nearest first: its own
    axis at the other sign and at smaller angles down to the floor, then axes turned by
    :data:`NEARBY_AXIS_DEG` from it at its angle and the other sign."""
    sign = 1.0 if angle_deg >= 0 else -1.0
    a = abs(angle_deg)
    yield axis, -sign * a
    while a * 0.8 >= settings.floor_angle_deg - 1e-9:
        a *= 0.8
        yield axis, sign * a
        yield axis, -sign * a
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    for dev in NEARBY_AXIS_DEG:
        for phi in rng.uniform(0, 2 * np.pi) + np.arange(NEARBY_TRIES) * 2 * np.pi / NEARBY_TRIES:
            d = np.radians(dev)
            turned = np.cos(d) * axis + np.sin(d) * (np.cos(phi) * e1 + np.sin(phi) * e2)
            yield turned, sign * abs(angle_deg)
            yield turned, -sign * abs(angle_deg)


def _check_paths(plan: Plan, T_home: np.ndarray, path: PathStart, check: Callable[[np.ndarray], str | None],
                 settings: PlanSettings, rng: np.random.Generator, spares: list | None = None) -> None:
    """Walk the plan from ``path``'s start, each move checked along its path and on its way back
    home from its end (any move may end the group: dropped or deferred moves after it). A refused
    move is replaced (:func:`_replacements`); one with no passing replacement from where it comes
    is deferred: tried again, itself first, after the others (from another pose its path may
    pass: the same information, visited later); dropped only when it fails there too, and then a
    spare (``spares``: fresh turns of the plan's kind, ``(T, axis, angle)``) whose path passes
    takes its place."""
    checker, spares = path.checker, list(spares or [])
    here = [np.asarray(path.T_base_tcp, float), np.asarray(path.joints, float)]
    kept: list[tuple[np.ndarray, np.ndarray, float, np.ndarray]] = []
    moves = list(zip(plan.targets, plan.axes_base, plan.angles_deg))
    total, deferred = len(moves), []

    def leg(T_to):
        v = checker.check(here[1], T_to, here[0])
        if v.ok:
            back = checker.check(v.q_end, T_home, T_to)
            if not back.ok:
                return None, f"on the way back to the home pose: {back.reason}"
        return v.q_end, v.reason

    def visit(k, T, axis, ang, why=None):
        """Keep move ``k`` (or a replacement) when a path passes from here; else why not (``why``:
        why it was refused the first time)."""
        q_end, why_now = leg(T)
        if why_now is None:
            kept.append((T, axis, ang, q_end))
            return None
        why = why or why_now
        for ax2, ang2 in _replacements(axis, ang, settings, rng):
            T2 = rotate_about_point(T_home, ax2, np.radians(ang2), plan.pivot_base)
            if check(T2) is not None:
                continue
            q2, why2 = leg(T2)
            if why2 is None:
                dev = float(np.degrees(np.arccos(np.clip(np.dot(ax2, axis), -1.0, 1.0))))
                plan.rejected.append(f"move {k + 1} (turn {ang:+.1f} deg): {why}; replaced by a turn of "
                                     f"{ang2:+.1f} deg about an axis {dev:.0f} deg from its own")
                kept.append((T2, ax2, ang2, q2))
                return None
        return why

    def moved_on():
        if kept:
            here[0], here[1] = kept[-1][0], kept[-1][3]

    for k, (T, axis, ang) in enumerate(moves):
        why = visit(k, T, axis, ang)
        if why is not None:
            deferred.append((k, T, axis, ang, why))
        moved_on()
    for k, T, axis, ang, why in deferred:
        label = f"move {k + 1} (turn {ang:+.1f} deg)"
        n_before = len(plan.rejected)
        again = visit(k, T, axis, ang, why)
        if again is None and len(plan.rejected) == n_before:
            plan.rejected.append(f"{label}: {why}; visited after the others instead, where its path passes")
        moved_on()
        if again is None:
            continue
        spare = _first_passing(spares, leg)
        if spare is None:
            plan.rejected.append(f"{label}: {why}; no replacement passes, dropped")
            continue
        plan.rejected.append(f"{label}: {why}; no replacement passes, a spare turn of {spare[2]:+.1f} deg about "
                             "a fresh axis planned instead")
        kept.append(spare)
        moved_on()
    plan.returns_home = checker.check(here[1], T_home, here[0]).ok
    plan.targets = [x[0] for x in kept]
    plan.axes_base = [x[1] for x in kept]
    plan.angles_deg = [float(x[2]) for x in kept]
    plan.joints = [x[3] for x in kept]
    if len(kept) < total:
        plan.notes.append(f"the path check dropped {total - len(kept)} of {total} moves (no replacement passes)")


def _first_passing(spares: list, leg: Callable) -> tuple | None:
    """The first of ``spares`` ``(T, axis, angle)`` (taken off the list) whose ``leg(T)`` passes,
    with the joints it ends at; None when none does."""
    while spares:
        T, axis, ang = spares.pop(0)
        q_end, why = leg(T)
        if why is None:
            return T, axis, ang, q_end
    return None


def _order_by_travel(plan: Plan, T_home: np.ndarray) -> None:
    """Visit the targets nearest-neighbour first (position in m + 0.3 m per radian of turn)."""
    left = list(range(len(plan.targets)))
    order = []
    here = T_home
    while left:
        cost = [np.linalg.norm(plan.targets[i][:3, 3] - here[:3, 3])
                + 0.3 * tf.rotation_angle(plan.targets[i][:3, :3] @ here[:3, :3].T) for i in left]
        i = left.pop(int(np.argmin(cost)))
        order.append(i)
        here = plan.targets[i]
    plan.targets = [plan.targets[i] for i in order]
    plan.axes_base = [plan.axes_base[i] for i in order]
    plan.angles_deg = [plan.angles_deg[i] for i in order]


def axis_spread(T_base_tcp: np.ndarray) -> float:
    """Observability of a group's motions: the smallest singular value of the unit rotation axes of
    the relative motions between consecutive poses (inverse A_i A_i+1), sqrt of the smallest
    eigenvalue of their mean outer product, in [0, 1/sqrt(3)]. 0 means all screw axes are
    parallel (AXB = YC is then degenerate); higher is better."""
    T = np.asarray(T_base_tcp, dtype=float)
    if len(T) < 3:
        return 0.0
    rel = tf.inv_T(T[:-1]) @ T[1:]
    w = tf.log_so3(rel[:, :3, :3])
    norm = np.linalg.norm(w, axis=1)
    w = w[norm > np.radians(0.5)] / norm[norm > np.radians(0.5), None]
    if len(w) < 2:
        return 0.0
    ev = np.linalg.eigvalsh(w.T @ w / len(w))
    return float(np.sqrt(max(ev[0], 0.0)))


def look_rotation(z_axis: np.ndarray, roll: float) -> np.ndarray:
    """A rotation whose z column is ``z_axis``, turned by ``roll`` about it."""
    z = z_axis / np.linalg.norm(z_axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    return R @ tf.exp_so3(np.array([0.0, 0.0, roll]))


AIM_ROOM = 0.75  # an aimed pose from which this share of probe turns pass leaves the group room
AIM_NEARER = 0.85  # the camera may also come this much nearer the board (it then spans ~65% of the image)
AIM_PROBES = 8  # probe turns of plan.min_angle_deg about the board centre, axes spread around the view


def probe_turns(T_base_tcp: np.ndarray, T_tcp_cam: np.ndarray, pivot: np.ndarray, angle_deg: float,
                n: int = AIM_PROBES) -> list[np.ndarray]:
    """``n`` turns of ``angle_deg`` about ``pivot`` from ``T_base_tcp``, of alternating sign, about
    axes spread over the hemisphere around the wrist camera's view (a fixed lattice): the kind
    of moves a group makes from there (:func:`plan_group`)."""
    R_cam = (T_base_tcp @ T_tcp_cam)[:3, :3]
    axes = spread_axes(n, np.random.default_rng(0))
    return [rotate_about_point(T_base_tcp, R_cam @ a, np.radians(angle_deg if k % 2 == 0 else -angle_deg), pivot)
            for k, a in enumerate(axes)]


def aim_at_board(T_base_board: np.ndarray, board, T_tcp_cam: np.ndarray, T_base_tcp: np.ndarray, K: np.ndarray,
                 width: float, check: Callable[[np.ndarray], str | None],
                 room: Callable[[np.ndarray, np.ndarray], float] | None = None) -> np.ndarray | None:
    """A TCP pose from which the wrist camera (``T_tcp_cam``, intrinsics ``K``, image ``width``)
    faces the board (a :class:`BoardSpec` at ``T_base_board``, e.g. as a fixed camera sees it) from
    the distance at which it spans about 55% of the image: the line of sight between the board
    normal and the line from the camera now, the roll and blend turning least from
    ``T_base_tcp``. None when ``check`` (the reason a pose is refused, or None) refuses them all.

    ``room(T, pivot)``: the share (0..1) of the group's kind of turns about ``pivot`` (the board
    centre) whose paths pass from ``T`` (:func:`probe_turns`). The group's moves are such turns,
    so an aim at the edge of the arm's reach (the elbow nearly straight, where most turns stretch
    it through its singularity margin) leaves its plan few moves: the candidates are then taken
    in order of turn from ``T_base_tcp``, also from :data:`AIM_NEARER` of the distance, the first
    with :data:`AIM_ROOM` chosen, else the one with the most room."""
    W = T_base_board
    size = board.size_m
    centre = tf.transform_points(W, board.centre()[None])[0]
    normal = W[:3, 2]  # into the board: a camera facing the print looks along it
    cam_now = (T_base_tcp @ T_tcp_cam)[:3, 3]
    to_board = centre - cam_now
    to_board /= np.linalg.norm(to_board)
    d = float(np.clip(K[0, 0] * (size[0] + board.square_length_m) / (0.55 * width), 0.15, 1.5))
    best, most = None, -1.0
    for nearer in (1.0, AIM_NEARER) if room is not None else (1.0,):
        passing: list[tuple[float, np.ndarray]] = []
        for frac in (0.0, 0.35, 0.7):
            sight = (1 - frac) * normal + frac * to_board
            if np.dot(sight, normal) <= 0.3:
                continue
            sight /= np.linalg.norm(sight)
            for roll in np.linspace(0, 2 * np.pi, 24, endpoint=False):
                T = tf.make_T(look_rotation(sight, roll), centre - nearer * d * sight) @ tf.inv_T(T_tcp_cam)
                if check(T) is None:
                    passing.append((float(tf.rotation_angle(T[:3, :3] @ T_base_tcp[:3, :3].T)) + frac, T))
        passing.sort(key=lambda c: c[0])
        if room is None:
            return passing[0][1] if passing else None
        for _, T in passing:  # the nearer distance only when no candidate at the first has room
            r = room(T, centre)
            if r >= AIM_ROOM:
                return T
            if r > most:
                best, most = T, r
    return best

"""Every planned move checked along its whole path, in joint space, before it is sent.

A UR's ``moveL`` (what the UR driver sends) moves the TCP on a straight line with the rotation
interpolated along the shortest arc (slerp), both on one time law; the controller follows it by
solving the inverse kinematics continuously from the joints it is at, so the joints stay on one
branch of the closed form until a singularity. :meth:`PathChecker.check` does the same: it samples
the tool path densely (every :data:`STEP_M` of travel and :data:`STEP_RAD` of turn), takes the
branch of the arm's closed form that holds the current joints, follows it along the samples (each
joint unwrapped from where it is now) and refuses the move when, anywhere on the path,

- a joint would leave its limits (``+-2 pi`` on a UR, less by :data:`JOINT_LIMIT_MARGIN_RAD`): a
  wrap past the end stop, which ``moveL`` does not take the other way round;
- the arm comes near one of the UR's singularities, with margins (:class:`Margins`): the
  **wrist** (``|sin q5|`` below ``wrist_sin``: joints 4 and 6 line up), the **elbow**
  (``|sin q3|`` below ``elbow_sin``: the arm stretched or folded), the **shoulder** (the wrist
  centre, frame 5's origin, within ``shoulder_m`` of the line where the two shoulder solutions
  meet: ``sqrt(r^2 - d4^2)`` in the arm's plane, ``r`` its distance from joint 1's axis); an arm
  that starts inside a margin may move out of it, never further in;
- a joint would turn faster than ``joint_speed_fraction`` of the arm's joint speed limit at the
  commanded tool speed: the joint rates come from the path's joint-space derivative
  ``dq/ds = J(q)^-1 [dp/ds; dphi/ds]`` (the closed-form Jacobian at the TCP) times the fastest
  path rate the move reaches, ``min(v / L, w / theta)`` (``w``: the rotation rate, at least
  1 rad/s, and at least ``v`` read as rad/s), acceleration ignored: an upper bound;
- the branch cannot be followed (the path leaves the arm's reach, or a joint jumps by more than
  :data:`MAX_STEP_RAD` between samples);
- a capsule of the arm (the DH chain's links: shoulder column, upper arm, forearm, wrist links)
  or of the wrist camera comes within ``clearance_m`` of a capsule it is not joined to, or of the
  board (a few thin capsules covering its rectangle);
- an end of the move is outside the rig's envelope (:meth:`acquire.limiter.MotionLimiter.violation`;
  the envelope is convex, so a straight move between two poses inside it stays inside).

The model is the arm's nominal UR table (or the UR-structure part of a calibrated one): its
poses are within millimetres of the controller's (a factory calibration's deltas), far inside the
margins; the path is followed from the model's pose at the current joints, the reported path moved
onto it. The checker
answers a typed :class:`PathVerdict` (the reason in words, the joints at the end, the closest
approach to each limit). Ground floor and acquire only: no driver is asked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import kinematics as kin
from hybrid_handeye import transforms as tf
from hybrid_handeye import ur_arms

STEP_M = 0.005  # tool travel between path samples
STEP_RAD = math.radians(1.0)  # tool turn between path samples
MAX_STEP_RAD = 0.1  # a joint moving more between two samples is a branch jump (a singularity)
JOINT_LIMIT_MARGIN_RAD = math.radians(5.0)
START_MATCH_RAD = 0.05  # the model's branch must hold the current joints this closely
UR_JOINT_SPEED_RAD_S = math.pi  # a UR5's (and every CB3's) joint speed limit, 180 deg/s
MIN_ROTATION_RATE_RAD_S = 1.0  # the slowest tool rotation rate assumed for the speed bound
UR5_RADII_M = (0.06, 0.05, 0.04, 0.035, 0.035, 0.035)  # the link capsules of a UR5
GATE_SLACK = 0.1  # the limiter's gate is this much looser than the planner (Margins.relaxed)


@dataclass(frozen=True)
class Margins:
    """How far from a singularity, a joint speed limit and a collision a path must stay."""

    wrist_sin: float = 0.1  # |sin q5| >= 0.1: q5 at least 5.7 deg from 0 and 180 deg
    elbow_sin: float = 0.1  # |sin q3| >= 0.1: the elbow at least 5.7 deg from straight or folded
    shoulder_m: float = 0.05  # the wrist centre at least 5 cm from the shoulder singularity's line
    joint_speed_fraction: float = 0.5  # of the arm's joint speed limit
    clearance_m: float = 0.02  # between capsules

    def relaxed(self, k: float = GATE_SLACK) -> Margins:
        """These margins loosened by ``k`` (the limiter's gate: a move the planner passed with the
        arm's planned joints still passes from the joints it reports, a hair away)."""
        return Margins(self.wrist_sin * (1 - k), self.elbow_sin * (1 - k), self.shoulder_m * (1 - k),
                       self.joint_speed_fraction * (1 + k), self.clearance_m * (1 - k))


@dataclass(frozen=True)
class Capsule:
    """A segment ``a``-``b`` (metres) swept by a ball of ``radius``."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class ArmModel:
    """What the checker knows of the arm: a UR-structure DH table, the TCP in the flange frame,
    the joint limits and speed limit, and the link radii of its capsules (metres; scaled from a
    UR5's by the arm's reach when not given)."""

    params: kin.DHParameters
    T_flange_tcp: np.ndarray
    joint_limits: np.ndarray  # (6, 2)
    max_joint_speed_rad_s: float = UR_JOINT_SPEED_RAD_S
    radii: tuple[float, ...] = UR5_RADII_M  # shoulder column, upper arm, forearm, wrist 1, wrist 2, wrist 3

    @classmethod
    def of(cls, params: kin.DHParameters, tcp_offset=None, joint_limits=None) -> ArmModel:
        ur = params if params.ur_structure else kin.ur_structure_part(params)
        lim = kin.UR5_JOINT_LIMITS if joint_limits is None else np.asarray(joint_limits, float)
        scale = (abs(ur.a[1]) + abs(ur.a[2])) / (abs(kin.UR5.a[1]) + abs(kin.UR5.a[2]))
        radii = tuple(scale * r for r in UR5_RADII_M)
        T = tf.T_from_pose6(np.zeros(6) if tcp_offset is None else np.asarray(tcp_offset, float))
        return cls(ur, T, lim, UR_JOINT_SPEED_RAD_S, radii)


@dataclass(frozen=True)
class PathVerdict:
    """The answer for one move: ``reason`` None when it may be sent."""

    reason: str | None
    q_end: np.ndarray | None = None  # the joints at the end of the path (None when not followed)
    peak_joint_speed_rad_s: float = 0.0
    min_wrist_sin: float = 1.0
    min_elbow_sin: float = 1.0
    min_shoulder_m: float = math.inf
    min_clearance_m: float = math.inf
    samples: int = 0

    @property
    def ok(self) -> bool:
        return self.reason is None


@dataclass
class PathChecker:
    """Checks moveL paths of ``arm`` at ``speed_m_s``. ``tool`` are capsules fixed to the TCP
    (TCP frame: the wrist cameras), ``obstacles`` capsules fixed in the base frame (the board),
    ``envelope(T)`` the rig's envelope check (None: no envelope)."""

    arm: ArmModel
    speed_m_s: float
    margins: Margins = field(default_factory=Margins)
    tool: list[Capsule] = field(default_factory=list)
    obstacles: list[Capsule] = field(default_factory=list)
    envelope: Callable[[np.ndarray], str | None] | None = None

    def with_obstacles(self, obstacles: list[Capsule]) -> PathChecker:
        return PathChecker(self.arm, self.speed_m_s, self.margins, list(self.tool), list(obstacles), self.envelope)

    def describe(self) -> str:
        """The speed and margins in words (the dry run's last line)."""
        m = self.margins
        return (f"at {self.speed_m_s:g} m/s: joint limits, |sin q5| >= {m.wrist_sin:g}, |sin q3| >= {m.elbow_sin:g}, "
                f"wrist centre >= {m.shoulder_m:g} m from the shoulder singularity, joint speed <= "
                f"{m.joint_speed_fraction * self.arm.max_joint_speed_rad_s:.2f} rad/s, "
                f"{1e3 * m.clearance_m:.0f} mm clearance")

    def gate(self) -> PathChecker:
        """The checker with :meth:`Margins.relaxed` margins, for the limiter."""
        return PathChecker(self.arm, self.speed_m_s, self.margins.relaxed(), self.tool, self.obstacles, self.envelope)

    # ------------------------------------------------------------------ the check
    def check(self, q_from, T_to: np.ndarray, T_from: np.ndarray | None = None,
              speed_m_s: float | None = None) -> PathVerdict:
        """The move from joints ``q_from`` (reported TCP pose ``T_from``, default the model's) to
        the TCP pose ``T_to`` at ``speed_m_s`` (default the checker's)."""
        if speed_m_s is not None and speed_m_s != self.speed_m_s:
            return PathChecker(self.arm, float(speed_m_s), self.margins, self.tool, self.obstacles,
                               self.envelope).check(q_from, T_to, T_from)
        q_from = np.asarray(q_from, dtype=float).ravel()
        T_to = np.asarray(T_to, dtype=float)
        T_from = self.tcp(q_from) if T_from is None else np.asarray(T_from, dtype=float)
        if self.envelope is not None:
            why = self.envelope(T_to)
            if why:
                return PathVerdict(f"outside the envelope: {why}")
        s, poses = sample_path(T_from, T_to)
        # the controller's table and the model's differ by millimetres: the path is followed in the
        # model's frame, from the model's pose at the current joints (the same move relative to it)
        q, why = self.follow(q_from, self.tcp(q_from) @ tf.inv_T(T_from) @ poses)
        if q is None:
            return PathVerdict(why, samples=len(s))
        return self._judge(q, s, T_from, T_to, why)

    def tcp(self, q) -> np.ndarray:
        return kin.fk(q, self.arm.params) @ self.arm.T_flange_tcp

    def follow(self, q_from: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray | None, str | None]:
        """The joints along ``poses`` (N, 4, 4) on the branch holding ``q_from``, unwrapped from
        it, and None; or the part of the path that branch follows and why it goes no further (out
        of reach, a jump); ``(None, why)`` when no branch holds ``q_from``."""
        flange = poses @ tf.inv_T(self.arm.T_flange_tcp)
        q, valid = kin.ik_branches(flange, self.arm.params, q6_hint=float(q_from[5]))
        # the branch holding the current joints: the closest at the first sample
        gap = np.max(np.abs(_wrap(q[0] - q_from)), axis=1) + np.where(valid[0], 0.0, np.inf)
        b = int(np.argmin(gap))
        if not np.isfinite(gap[b]) or gap[b] > START_MATCH_RAD:
            return None, (f"the arm's model does not hold the current joints (closest branch "
                          f"{gap[b]:.3f} rad away): no path check possible")
        path = q[:, b]
        steps = _wrap(np.diff(np.vstack([q_from, path]), axis=0))
        jumps = np.max(np.abs(steps), axis=1) > MAX_STEP_RAD
        bad = ~valid[:, b] | jumps
        followed = q_from + np.cumsum(steps, axis=0)
        if not bad.any():
            return followed, None
        k = int(np.argmax(bad))
        if not valid[k, b]:
            return followed[:max(k, 1)], f"the path leaves the arm's reach at {_mm(poses[k, :3, 3])}"
        j = int(np.argmax(np.abs(steps[k])))
        return followed[:max(k, 1)], (f"joint {j + 1} jumps {abs(steps[k, j]):.2f} rad at {_mm(poses[k, :3, 3])} "
                                      "(the path crosses a singularity)")

    def _judge(self, q: np.ndarray, s: np.ndarray, T_from: np.ndarray, T_to: np.ndarray,
               broken: str | None) -> PathVerdict:
        """The verdict on joints ``q`` along the path; ``broken``: why the branch ends early."""
        m, arm = self.margins, self.arm
        th = q + np.asarray(arm.params.theta0)
        wrist, elbow = np.abs(np.sin(th[:, 4])), np.abs(np.sin(th[:, 2]))
        F = kin.joint_frames(q, arm.params)
        shoulder = _shoulder_distance(F, arm.params)
        common = dict(min_wrist_sin=float(wrist.min()), min_elbow_sin=float(elbow.min()),
                      min_shoulder_m=float(shoulder.min()), samples=len(s))
        for what, value, limit, unit in (("wrist", wrist, m.wrist_sin, "|sin q5|"),
                                         ("elbow", elbow, m.elbow_sin, "|sin q3|"),
                                         ("shoulder", shoulder, m.shoulder_m, "m from its line")):
            if value.min() < min(limit, value[0]) - 1e-9:  # an arm already inside may move out
                k = int(np.argmin(value))
                return PathVerdict(f"passes near the {what} singularity ({unit} {value[k]:.3f}, margin "
                                   f"{limit:g}) at {_mm(F[k, 6, :3, 3])}", **common)
        if broken:
            return PathVerdict(broken, **common)
        lo, hi = arm.joint_limits[:, 0] + JOINT_LIMIT_MARGIN_RAD, arm.joint_limits[:, 1] - JOINT_LIMIT_MARGIN_RAD
        out = (q < lo) | (q > hi)
        if out.any():
            k, j = np.argwhere(out)[0]
            return PathVerdict(f"joint {j + 1} would pass its limit ({math.degrees(q[k, j]):+.0f} deg, limits "
                               f"{math.degrees(lo[j]):+.0f}..{math.degrees(hi[j]):+.0f} deg with a "
                               f"{math.degrees(JOINT_LIMIT_MARGIN_RAD):.0f} deg margin)", **common)
        speed, joint = self._peak_speed(q, F, T_from, T_to)
        common["peak_joint_speed_rad_s"] = speed
        allowed = m.joint_speed_fraction * arm.max_joint_speed_rad_s
        if speed > allowed:
            return PathVerdict(f"joint {joint + 1} would turn at {speed:.2f} rad/s at {self.speed_m_s:g} m/s "
                               f"(allowed {allowed:.2f}: {m.joint_speed_fraction:g} of the arm's "
                               f"{arm.max_joint_speed_rad_s:.2f})", **common)
        clearance, pair = self._clearance(F, q)
        common["min_clearance_m"] = clearance
        if clearance < m.clearance_m:
            return PathVerdict(f"{pair} come within {1e3 * clearance:.0f} mm (clearance {1e3 * m.clearance_m:.0f} mm)",
                               **common)
        return PathVerdict(None, q_end=q[-1].copy(), **common)

    def _peak_speed(self, q: np.ndarray, F: np.ndarray, T_from: np.ndarray, T_to: np.ndarray) -> tuple[float, int]:
        """The fastest joint rate on the path (rad/s) and its joint (0-based)."""
        dp = T_to[:3, 3] - T_from[:3, 3]
        dphi = tf.log_so3(T_to[:3, :3] @ T_from[:3, :3].T)
        L, theta = float(np.linalg.norm(dp)), float(np.linalg.norm(dphi))
        if L < 1e-9 and theta < 1e-9:
            return 0.0, 0
        w = max(MIN_ROTATION_RATE_RAD_S, self.speed_m_s)
        rate = min(self.speed_m_s / L if L > 1e-9 else np.inf, w / theta if theta > 1e-9 else np.inf)
        J, _ = kin.jacobian(q, self.arm.params, self.arm.T_flange_tcp[:3, 3], frames=F)
        twist = np.concatenate([dp, dphi])  # d[p, phi]/ds of the straight line and the slerp
        try:
            dq_ds = np.linalg.solve(J, np.broadcast_to(twist, (len(q), 6))[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return math.inf, 0
        k, j = np.unravel_index(int(np.argmax(np.abs(dq_ds))), dq_ds.shape)
        return float(abs(dq_ds[k, j]) * rate), int(j)

    def _clearance(self, F: np.ndarray, q: np.ndarray) -> tuple[float, str]:
        """The smallest gap (m) between capsules that are not joined, and which ones."""
        links = _arm_capsules(F, self.arm)  # name -> (a (N, 3), b (N, 3), radius)
        T_tcp = F[:, 6] @ self.arm.T_flange_tcp
        cameras = []
        for i, c in enumerate(self.tool):
            a = T_tcp[:, :3, :3] @ np.asarray(c.a, float) + T_tcp[:, :3, 3]
            b = T_tcp[:, :3, :3] @ np.asarray(c.b, float) + T_tcp[:, :3, 3]
            name = f"wrist camera {i + 1}" if len(self.tool) > 1 else "the wrist camera"
            links[name] = (a, b, c.radius)
            cameras.append(name)
        pairs = list(_APART) + [(c, y) for c in cameras for y in _CAMERA_APART]
        names, A0, A1, B0, B1, R = [], [], [], [], [], []
        for x, y in pairs:
            names.append(f"{x} and {y}")
            A0.append(links[x][0]), A1.append(links[x][1]), B0.append(links[y][0]), B1.append(links[y][1])
            R.append(links[x][2] + links[y][2])
        n = len(q)
        for ob in self.obstacles:
            for x, (ax, bx, rx) in links.items():
                if x != "the shoulder column":
                    names.append(f"{x} and the board")
                    A0.append(ax), A1.append(bx), R.append(rx + ob.radius)
                    B0.append(np.broadcast_to(np.asarray(ob.a, float), (n, 3)))
                    B1.append(np.broadcast_to(np.asarray(ob.b, float), (n, 3)))
        gaps = np.min(segment_distance(np.stack(A0), np.stack(A1), np.stack(B0), np.stack(B1)), axis=1) - R
        k = int(np.argmin(gaps))
        return float(gaps[k]), names[k]


# capsules not joined to each other (the others touch at a joint): the wrist folded back onto
# the shoulder, the forearm folded down onto the base, the wrist camera against the arm
_APART = (("the wrist 2 link", "the upper arm"), ("the wrist 3 link", "the upper arm"),
          ("the wrist 2 link", "the shoulder column"), ("the wrist 3 link", "the shoulder column"),
          ("the forearm", "the shoulder column"))
_CAMERA_APART = ("the shoulder column", "the upper arm", "the forearm")


MODEL_MATCH_M = 0.025  # a table whose pose at the arm's joints misses the reported one by more is not the arm's


def arm_model_of(robot, state=None) -> ArmModel | None:
    """The model of a connected robot: a simulated arm's own table (its ``kin``), or of the tables
    the model a UR controller names may be (``info().model`` and version, :func:`ur_arms.candidates`:
    a ``UR5`` on a 5.x controller may be a UR5e or a UR5) the one that reproduces the reported
    pose at the reported joints (``state``, default read now) best, within :data:`MODEL_MATCH_M`;
    None when no table here fits."""
    own = getattr(robot, "kin", None)
    if isinstance(own, kin.ArmKinematics):
        return ArmModel.of(own.params, own.tcp_offset, own.joint_limits)
    info = robot.info()
    names, _ = ur_arms.candidates(info.model, info.controller_version)
    if not names:
        return None
    state = robot.state() if state is None else state
    models = [ArmModel.of(ur_arms.ARMS[n], info.tcp_offset) for n in names]
    miss = [float(np.linalg.norm((kin.fk(state.joints, m.params) @ m.T_flange_tcp)[:3, 3] - state.T_base_tcp[:3, 3]))
            for m in models]
    best = int(np.argmin(miss))
    return models[best] if miss[best] <= MODEL_MATCH_M else None


def _arm_capsules(F: np.ndarray, arm: ArmModel) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """The arm's links as capsules between its DH frames' origins along the path (N samples)."""
    o = F[:, :, :3, 3]
    r = arm.radii
    return {"the shoulder column": (o[:, 0], o[:, 1], r[0]), "the upper arm": (o[:, 1], o[:, 2], r[1]),
            "the forearm": (o[:, 2], o[:, 3], r[2]), "the wrist 1 link": (o[:, 3], o[:, 4], r[3]),
            "the wrist 2 link": (o[:, 4], o[:, 5], r[4]), "the wrist 3 link": (o[:, 5], o[:, 6], r[5])}


def _shoulder_distance(F: np.ndarray, params: kin.DHParameters) -> np.ndarray:
    """Per sample: the wrist centre's (frame 5's origin) distance from the shoulder singularity's
    line, ``sqrt(r^2 - d4^2)`` with ``r`` its distance from joint 1's axis."""
    p = F[:, 5, :3, 3]
    r2 = p[:, 0] ** 2 + p[:, 1] ** 2
    return np.sqrt(np.maximum(r2 - params.d[3] ** 2, 0.0))


def sample_path(T_from: np.ndarray, T_to: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(s (N,), poses (N, 4, 4))``: the moveL path from ``T_from`` to ``T_to``, position linear
    and rotation by slerp on one parameter ``s`` in [0, 1], every :data:`STEP_M` / :data:`STEP_RAD`."""
    dp = T_to[:3, 3] - T_from[:3, 3]
    dphi = tf.log_so3(T_to[:3, :3] @ T_from[:3, :3].T)
    n = int(max(2, math.ceil(np.linalg.norm(dp) / STEP_M) + 1, math.ceil(np.linalg.norm(dphi) / STEP_RAD) + 1))
    s = np.linspace(0.0, 1.0, n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = tf.exp_so3(s[:, None] * dphi) @ T_from[:3, :3]
    poses[:, :3, 3] = T_from[:3, 3] + s[:, None] * dp
    return s, poses


def segment_distance(a0, a1, b0, b1) -> np.ndarray:
    """The distance between segments ``a0-a1`` and ``b0-b1`` (broadcast over (..., 3))."""
    a0, a1, b0, b1 = (np.asarray(x, dtype=float) for x in (a0, a1, b0, b1))
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    def dot(x, y):
        return np.einsum("...i,...i->...", x, y)

    a, b, c, d, e = dot(u, u), dot(u, v), dot(v, v), dot(u, w), dot(v, w)
    den = a * c - b * b
    eps = 1e-12
    s = np.where(den > eps * np.maximum(a * c, eps), (b * e - c * d) / np.where(den > 0, den, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = np.where(c > eps, (b * s + e) / np.where(c > eps, c, 1.0), 0.0)
    t_clipped = np.clip(t, 0.0, 1.0)
    # where t was clipped, recompute s for that t
    s = np.where(t != t_clipped, np.clip(np.where(a > eps, (b * t_clipped - d) / np.where(a > eps, a, 1.0), 0.0),
                                         0.0, 1.0), s)
    diff = (a0 + s[..., None] * u) - (b0 + t_clipped[..., None] * v)
    return np.linalg.norm(diff, axis=-1)


def board_capsules(T_base_board: np.ndarray, size_m: tuple[float, float], lines: int = 5) -> list[Capsule]:
    """Thin capsules covering the board's rectangle (``size_m``: width along the board's x, height
    along y, origin at a corner): ``lines`` segments along its longer side, each as thick as the
    gap between them (so the rectangle is covered to within a few millimetres)."""
    w, h = float(size_m[0]), float(size_m[1])
    long_x = w >= h
    length, across = (w, h) if long_x else (h, w)
    gap = across / max(lines - 1, 1)
    out = []
    for y in np.linspace(0.0, across, lines):
        a = np.array([0.0, y, 0.0]) if long_x else np.array([y, 0.0, 0.0])
        b = a + (np.array([length, 0.0, 0.0]) if long_x else np.array([0.0, length, 0.0]))
        pa, pb = tf.transform_points(T_base_board, np.stack([a, b]))
        out.append(Capsule(tuple(pa), tuple(pb), 0.5 * gap * math.sqrt(2.0) if lines > 1 else 0.5 * across))
    return out


def camera_capsule(T_tcp_cam: np.ndarray, radius: float = 0.03) -> Capsule:
    """A wrist camera: from the TCP axis at the camera's height to the camera's optical centre
    (the bracket and the housing), in the TCP frame."""
    c = np.asarray(T_tcp_cam, dtype=float)[:3, 3]
    return Capsule((0.0, 0.0, float(c[2])), tuple(float(x) for x in c), radius)


def _wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def _mm(p) -> str:
    return "[" + ", ".join(f"{1e3 * v:.0f}" for v in np.asarray(p, float).ravel()) + "] mm"

"""Live feedback: progress lines, and after each group the calibration so far with its uncertainty
and an observability measure, so the operator sees when the data is good enough.

The live estimate solves AXB = YC (``calibrate.solvers.solve``) on the PnP board poses recorded
so far: A = T_base_tcp, B = the wrist camera's T_cam_board, C = the fixed camera's T_cam_board,
one pair of cameras at a time (every wrist camera with the first fixed camera, and the first
wrist camera with every other fixed camera). That solve takes the arm's reported poses as exact;
its 1-sigma then gets the arm's share (:mod:`calibrate.solvers.arm_share`): the robot's stated
kinematic accuracy carried through the recorded joint angles, one error for the whole session.
Where that cannot be modelled (no joints, a robot model without a DH table here, joints that do
not reproduce the poses) the printed line says the arm is taken as exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.recordings.model import group_number


@dataclass
class PairEstimate:
    wrist: str
    fixed: str
    samples: int
    groups: int
    X: np.ndarray | None = None  # T_tcp_<wrist>
    Y: np.ndarray | None = None  # T_base_<fixed>
    sigma_X: tuple[float, float] | None = None  # (rotation deg, translation mm), 1-sigma
    sigma_Y: tuple[float, float] | None = None
    axis_spread: float = 0.0  # smallest singular value of the in-group screw axes (0 = degenerate)
    method: str = ""
    arm: str = ""  # what the 1-sigma makes of the arm: its model's kinematic accuracy, or why it is taken as exact
    arm_modelled: bool = False  # the 1-sigma includes the arm's kinematic accuracy
    arm_floor_mm: dict[str, float] = field(default_factory=dict)  # camera -> the arm's share alone (mm)
    problem: str | None = None  # why there is no estimate yet
    warnings: list[str] = field(default_factory=list)

    def worst_sigma_mm(self) -> float | None:
        if self.sigma_X is None or self.sigma_Y is None:
            return None
        return max(self.sigma_X[1], self.sigma_Y[1])


def camera_pairs(wrist: list[str], fixed: list[str]) -> list[tuple[str, str]]:
    if not wrist or not fixed:
        return []
    return [(w, fixed[0]) for w in wrist] + [(wrist[0], f) for f in fixed[1:]]


def usable(samples, wrist: str, fixed: str) -> list:
    """The samples where both cameras' views were accepted with a board pose."""
    out = []
    for s in samples:
        vw, vf = s.views.get(wrist), s.views.get(fixed)
        if (vw is None or vf is None or not vw.accepted or not vf.accepted
                or vw.T_cam_board is None or vf.T_cam_board is None):
            continue
        out.append(s)
    return out


def pose_data(samples, wrist: str, fixed: str):
    """A :class:`calibrate.posedata.PoseData` of the :func:`usable` samples, or None when there
    are none."""
    return _pose_data(usable(samples, wrist, fixed), wrist, fixed)


def _pose_data(used: list, wrist: str, fixed: str):
    """:func:`pose_data` of samples already :func:`usable`."""
    from hybrid_handeye.calibrate.posedata import PoseData

    if not used:
        return None
    return PoseData(A=np.array([s.T_base_tcp for s in used]), B=np.array([s.views[wrist].T_cam_board for s in used]),
                    C=np.array([s.views[fixed].T_cam_board for s in used]),
                    groups=np.array([s.group for s in used], dtype=np.int64))


def _joints(samples) -> np.ndarray | None:
    """(N, 6) the samples' joint angles, or None when any is missing."""
    q = [getattr(s, "joints", None) for s in samples]
    if not q or any(j is None or np.shape(j) != (6,) for j in q):
        return None
    return np.array(q, dtype=float)


def group_axis_spread(data) -> float:
    """:func:`acquire.planner.axis_spread` over the relative motions inside every group, pooled."""
    if data is None:
        return 0.0
    axes = []
    for label in np.unique(data.groups):
        A = data.A[data.groups == label]
        if len(A) < 2:
            continue
        rel = tf.inv_T(A[:-1]) @ A[1:]
        w = tf.log_so3(rel[:, :3, :3]).reshape(-1, 3)
        n = np.linalg.norm(w, axis=1)
        keep = n > np.radians(0.5)
        axes.append(w[keep] / n[keep, None])
    if not axes:
        return 0.0
    W = np.vstack(axes)
    if len(W) < 2:
        return 0.0
    return float(np.sqrt(max(np.linalg.eigvalsh(W.T @ W / len(W))[0], 0.0)))


def estimate(samples, wrist: str, fixed: str, method: str = "ml", robot: dict | None = None,
             accuracy=None) -> PairEstimate:
    """The current calibration of one camera pair from the recorded samples. ``robot``: the
    recording's robot metadata (``model``, ``tcp_offset``; None: unknown, the arm is taken as
    exact); ``accuracy``: its stated kinematic accuracy
    (:class:`calibrate.bundle.kinematic.KinematicAccuracy`; None: a typical UR5's)."""
    used = usable(samples, wrist, fixed)
    data = _pose_data(used, wrist, fixed)
    n = 0 if data is None else len(data)
    groups = 0 if data is None else len(data.group_ids)
    est = PairEstimate(wrist, fixed, n, groups, axis_spread=group_axis_spread(data))
    if data is None or n < 3:
        est.problem = f"{n} usable samples so far"
        return est
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.calibrate.solvers import solve

    try:
        sol = solve(data, method=method)
    except CalibrationInputError as exc:
        est.problem = str(exc).split(". ")[0]
        return est
    est.X, est.Y, est.method = sol.X, sol.Y, sol.method
    sol = _with_arm(est, data, sol, _joints(used), robot, accuracy)
    est.sigma_X, est.sigma_Y = sol.sigma("X"), sol.sigma("Y")
    est.warnings = list(sol.warnings)
    return est


def _with_arm(est: PairEstimate, data, sol, joints, robot, accuracy):
    """``sol`` with the arm's kinematic share in its covariance; ``est.arm`` says what was done."""
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.calibrate.result import sigma_of_covariance
    from hybrid_handeye.calibrate.solvers.arm_share import arm_share, with_arm_share

    try:
        share = arm_share(data, sol, joints, robot, accuracy)
    except CalibrationInputError as exc:  # robot.kinematic_accuracy in a recording's rig section
        est.arm = f"the arm taken as exact ({str(exc).split('. ')[0]})"
        return sol
    if share.covariance is None:
        est.arm = f"the arm taken as exact ({share.why_not})"
        return sol
    est.arm, est.arm_modelled = f"with the {share.model}'s kinematic accuracy", True
    est.arm_floor_mm = {est.wrist: sigma_of_covariance(share.covariance[:6, :6])["translation_mm"],
                        est.fixed: sigma_of_covariance(share.covariance[6:, 6:])["translation_mm"]}
    return with_arm_share(sol, share)


def target_reached(estimates: list[PairEstimate], target_mm: float | None, target_deg: float | None) -> bool:
    """Every camera pair's worst translation 1-sigma at most ``target_mm`` and rotation 1-sigma at
    most ``target_deg`` (None: not asked for; both None: never reached). One board pose leaves Y
    resting on a single view of the board: never before two."""
    if not estimates or (target_mm is None and target_deg is None):
        return False
    for e in estimates:
        if e.groups < 2 or e.sigma_X is None or e.sigma_Y is None:
            return False
        if target_mm is not None and max(e.sigma_X[1], e.sigma_Y[1]) > target_mm:
            return False
        if target_deg is not None and max(e.sigma_X[0], e.sigma_Y[0]) > target_deg:
            return False
    return True


def placements_left(estimates: list[PairEstimate], target_mm: float) -> int | None:
    """How many more board placements the live estimate expects before every camera's translation
    1-sigma reaches ``target_mm``: each camera's 1-sigma above the arm's share alone (which more
    data do not shrink) taken to fall as one over the number of placements. None when a camera's
    arm share alone is above the target (never reached) or there is no estimate."""
    need = 0
    for e in estimates:
        if e.sigma_X is None or e.sigma_Y is None or not e.groups:
            return None
        for name, sig in ((e.wrist, e.sigma_X[1]), (e.fixed, e.sigma_Y[1])):
            floor = e.arm_floor_mm.get(name, 0.0)
            if floor >= target_mm:
                return None
            if sig > target_mm:
                total = e.groups * (sig**2 - floor**2) / (target_mm**2 - floor**2)
                need = max(need, int(np.ceil(total - 1e-9)) - e.groups)
    return max(need, 0)


# ---------------------------------------------------------------- lines -----------------------------------
def group_title(gid: int, pos: int, n_groups: int) -> str:
    """``"group 3 of 5"``; a board pose taken again (an incomplete group before it) keeps its own
    group number, the one inspect and the report show: ``"group 4 (board pose 3 of 5)"``."""
    shown = group_number(gid)
    return f"group {pos} of {n_groups}" if shown == pos else f"group {shown} (board pose {pos} of {n_groups})"


def move_line(group: str, move: int, n_moves: int, capture, note: str = "") -> str:
    """``group``: the :func:`group_title`."""
    corners = ", ".join(
        f"{name} {count}{'' if capture.sample.views[name].accepted else ' (' + capture.reasons()[name] + ')'}"
        for name, count in capture.corners().items())
    return f"{group}, move {move} of {n_moves}: corners {corners}{note}"


def estimate_lines(estimates: list[PairEstimate], truth: dict[str, np.ndarray] | None = None,
                   target_sigma_mm: float | None = None) -> list[str]:
    """The live calibration as text; ``truth`` (simulated rigs) adds the error against it; with
    ``target_sigma_mm``, a note when the arm's share alone is above the target (more board poses
    do not shrink it)."""
    truth = truth or {}
    out = []
    over = {n: f for e in estimates for n, f in e.arm_floor_mm.items()
            if target_sigma_mm is not None and f > target_sigma_mm}
    if over:
        worst = max(over, key=over.get)
        out.append(f"  note: --target-sigma-mm {target_sigma_mm:g} is below what the arm's stated kinematic accuracy "
                   f"alone leaves ({worst}: {over[worst]:.2f} mm), which more board poses do not shrink: the session "
                   "runs every planned group. The offline solve can estimate the arm's error (handeye calibrate "
                   "--kinematics estimate); if the arm is more accurate, state it (robot.kinematic_accuracy).")
    for e in estimates:
        head = f"  {e.wrist}+{e.fixed}: {e.samples} samples in {e.groups} groups, axis spread {e.axis_spread:.2f}"
        if e.problem:
            out.append(f"{head}; no estimate yet ({e.problem})")
            continue
        out.append(head + f" ({e.method}; 1-sigma {e.arm})" if e.arm else head + f" ({e.method})")
        for name, T, parent, sig in ((e.wrist, e.X, "tcp", e.sigma_X), (e.fixed, e.Y, "base", e.sigma_Y)):
            t = T[:3, 3] * 1e3
            s = "sigma n/a" if sig is None else f"1-sigma {sig[1]:.2f} mm / {sig[0]:.3f} deg"
            line = f"    T_{parent}_{name}: t = [{t[0]:.1f}, {t[1]:.1f}, {t[2]:.1f}] mm, {s}"
            if name in truth:
                rot, trans = tf.pose_error(T, truth[name])
                line += f"; error vs simulated truth {trans * 1e3:.2f} mm / {np.degrees(rot):.3f} deg"
            out.append(line)
        for w in e.warnings[:2]:
            out.append(f"    warning: {w}")
    return out


def plan_lines(plan) -> list[str]:
    """A dry run's report of a :class:`acquire.planner.Plan`: the pivot, then one line per pose."""
    p = plan.pivot_base * 1e3
    lines = [f"planned {len(plan.targets)} poses (T_base_tcp; rotation about the board centre at "
             f"[{p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}] mm):"]
    for k, (T, ang) in enumerate(zip(plan.targets, plan.angles_deg), 1):
        x = tf.pose6_from_T(T)
        lines.append(f"  {k:2d}: x {x[0] * 1e3:7.1f} y {x[1] * 1e3:7.1f} z {x[2] * 1e3:7.1f} mm, "
                     f"rotvec [{x[3]:.4f}, {x[4]:.4f}, {x[5]:.4f}] rad, turn {ang:+.1f} deg")
    return lines

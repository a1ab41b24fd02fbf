"""Initial values for the bundle adjustment: PnP per view, the pose-level closed forms (AX = XB
inside each group for a wrist camera with a static board, across all samples for a fixed camera
watching the board on the tool), then chaining through the board poses for every other camera.
The closed form's misfit and scale are the first check of the user's arm poses and board size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.diagnostics import scale_message
from hybrid_handeye.calibrate.bundle.options import ROTATION_MISFIT_DEG, SCALE_OBSERVABLE
from hybrid_handeye.calibrate.bundle.state import State
from hybrid_handeye.calibrate.errors import CalibrationInputError, DegenerateDataError


@dataclass
class _Init:
    state: State
    view_ok: np.ndarray
    warnings: list

    def copy_state(self):
        return self.state.copy_state()


def _pnp_all(dataset, usable, intr, board):
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.recordings.model import Detection

    out = {}
    for i, v in enumerate(dataset.views):
        if not usable[i]:
            continue
        K = intr[v.camera]
        res = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), board, K.K, K.dist)
        if res is not None:
            out[i] = res[0]
    return out


def _mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """Mean of pose estimates, robust to a few gross ones (dropped beyond 3x the median spread)."""
    Ts = np.asarray(Ts)
    R = tf.average_rotations(Ts[:, :3, :3])
    t = np.median(Ts[:, :3, 3], axis=0)
    if len(Ts) >= 3:
        dr = tf.rotation_angle(np.einsum("nij,kj->nik", Ts[:, :3, :3], R))
        dt = np.linalg.norm(Ts[:, :3, 3] - t, axis=1)
        ok = (dr <= max(3 * np.median(dr), np.radians(0.1))) & (dt <= max(3 * np.median(dt), 2e-4))
        if ok.sum() >= 2 and not ok.all():
            R = tf.average_rotations(Ts[ok, :3, :3])
            t = np.mean(Ts[ok, :3, 3], axis=0)
    return tf.make_T(R, t)


def solve_ax_xb(A_rel: np.ndarray, B_rel: np.ndarray, what: str, return_scale: bool = False):
    """Closed form of A X = X B from relative motions ``(N, 4, 4)`` (rotation by aligning the
    rotation axes, then linear least squares for the translation).

    With ``return_scale``, ``(X, k)``: ``k`` is the factor the B translations (from PnP, so
    proportional to the board's square length) need to fit the A translations (the arm's, in
    metres); 1 when the rig file's board size and the poses' units are right."""
    a = tf.log_so3(A_rel[:, :3, :3]).reshape(-1, 3)
    b = tf.log_so3(B_rel[:, :3, :3]).reshape(-1, 3)
    ang = np.linalg.norm(a, axis=1)
    keep = ang > np.radians(2.0)
    if keep.sum() < 2:
        turned = np.linalg.norm(b, axis=1)
        if np.sum(turned > np.radians(5.0)) >= 2:
            raise DegenerateDataError(
                f"{what}: the camera's view of the board turned by up to {np.degrees(turned.max()):.0f} degrees "
                "between samples of one group, but the arm's pose (T_base_tcp) hardly changed: the arm poses do not "
                "belong to the images. Check that samples.csv (or the recording's robot poses) holds each sample's "
                "own T_base_tcp.")
        raise DegenerateDataError(f"{what}: the arm hardly rotated between the samples (fewer than two motions of "
                                  "more than 2 degrees); add arm moves that rotate the tool by 10-30 degrees.")
    a, b = a[keep], b[keep]
    A_rel, B_rel = A_rel[keep], B_rel[keep]
    turn_a, turn_b = np.degrees(np.median(np.linalg.norm(a, axis=1))), np.degrees(np.median(np.linalg.norm(b, axis=1)))
    if turn_b < 0.1 * turn_a:
        raise DegenerateDataError(
            f"{what}: the arm turned by {turn_a:.0f} degrees (median) between samples, but the camera's view of the "
            f"board by only {turn_b:.1f} degrees: camera and board did not move relative to each other. A camera that "
            "stands in the cell needs mount: fixed in the rig file; with --board-mount tool the board must be on the "
            "tool; or the images are another camera's (check the images/<camera> folders).")
    axes = a / np.linalg.norm(a, axis=1, keepdims=True)
    sv = np.linalg.svd(axes, compute_uv=False)
    if sv[1] < 0.05 * sv[0]:
        raise DegenerateDataError(f"{what}: every arm rotation was about the same axis, so the camera's pose is not "
                                  "determined; add moves that rotate the tool about at least two different axes.")
    X = _ax_xb_lsq(A_rel, B_rel, a, b)
    # one trimming pass: pairs involving a bad view (wrong ids, bumped board) fit far worse
    RA, RB = A_rel[:, :3, :3], B_rel[:, :3, :3]
    Rx = X[:3, :3]
    rot_res = tf.rotation_angle(np.einsum("nij,jk,nlk,ml->nim", RA, Rx, RB, Rx))
    tr_res = np.linalg.norm(np.einsum("nij,j->ni", RA[:, :, :] - np.eye(3), X[:3, 3])
                            - (np.einsum("ij,nj->ni", Rx, B_rel[:, :3, 3]) - A_rel[:, :3, 3]), axis=1)
    good = (rot_res <= max(3 * np.median(rot_res), np.radians(0.2))) & (tr_res <= max(3 * np.median(tr_res), 1e-3))
    if good.sum() >= 2 and not good.all():
        sv = np.linalg.svd(axes[good], compute_uv=False)
        if sv[1] >= 0.05 * sv[0]:
            X = _ax_xb_lsq(A_rel[good], B_rel[good], a[good], b[good])
            A_rel, B_rel = A_rel[good], B_rel[good]
    if not return_scale:
        return X
    # (R_A - I) t_X - k R_X t_B = -t_A, jointly in t_X and k
    M = np.concatenate([(A_rel[:, :3, :3] - np.eye(3)).reshape(-1, 3),
                        -np.einsum("ij,nj->ni", X[:3, :3], B_rel[:, :3, 3]).reshape(-1, 1)], axis=1)
    sol = np.linalg.lstsq(M, -A_rel[:, :3, 3].reshape(-1), rcond=None)[0]
    Rx = X[:3, :3]
    rot_res = tf.rotation_angle(np.einsum("nij,jk,nlk,ml->nim", A_rel[:, :3, :3], Rx, B_rel[:, :3, :3], Rx))
    # Motions that all turn about one point fixed to the board (the planner's moves within a group)
    # do not fix the scale: the k column then lies in the span of the t_X columns. k is NaN then
    # ("not determined"), and the caller does not judge the board's size by it.
    Q, _ = np.linalg.qr(M[:, :3])
    kcol = M[:, 3]
    independent = np.linalg.norm(kcol - Q @ (Q.T @ kcol)) / max(np.linalg.norm(kcol), 1e-300)
    k = float(sol[3]) if independent > SCALE_OBSERVABLE else float("nan")
    return X, k, float(np.median(rot_res))


def _convention_hint(fit, lo: float, hi: float, max_misfit_deg: float) -> str:
    """Which common mix-up of the arm poses makes ``fit`` (a converter of T_base_tcp ->
    ``(X, k, rotation misfit)``) consistent, as the end of a sentence; "" when none does."""
    def mm(A):
        return tf.make_T(A[:3, :3], A[:3, 3] / 1000.0)

    tries = [
        (tf.inv_T, "each pose is inverted: the file holds T_tcp_base (or the camera's pose), not T_base_tcp; "
                   "write the tool's pose in the robot base frame, as the UR controller reports it."),
        (mm, "the positions are read as millimetres: they must be in metres."),
        (lambda A: mm(tf.inv_T(A)), "each pose is inverted (T_tcp_base, not T_base_tcp) and in millimetres; write "
                                    "the tool's pose in the robot base frame, in metres."),
    ]
    for convert, hint in tries:
        try:
            _, k, rres = fit(convert)
        except (DegenerateDataError, np.linalg.LinAlgError, ValueError):
            continue
        if lo < k < hi and rres <= np.radians(max_misfit_deg):
            return hint
    return ""


def _ax_xb_lsq(A_rel, B_rel, a, b) -> np.ndarray:
    H = b.T @ a
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    Rx = Vt.T @ D @ U.T
    M = (A_rel[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    rhs = (np.einsum("ij,nj->ni", Rx, B_rel[:, :3, 3]) - A_rel[:, :3, 3]).reshape(-1)
    t = np.linalg.lstsq(M, rhs, rcond=None)[0]
    return tf.make_T(Rx, t)


def _pairs(idx: list[int], cap: int, rng) -> list[tuple[int, int]]:
    n = len(idx)
    if n * (n - 1) // 2 <= cap:
        return [(idx[i], idx[j]) for i in range(n) for j in range(i + 1, n)]
    out = set()
    for i in range(n - 1):
        out.add((idx[i], idx[i + 1]))
    while len(out) < cap:
        i, j = sorted(rng.choice(n, 2, replace=False))
        out.add((idx[i], idx[j]))
    return sorted(out)


def initialise(dataset, opts, usable, intr, P_all, given, warnings) -> _Init:
    return _Initialiser(dataset, opts, usable, intr, given).run()


class _Initialiser:
    """The initial values: a PnP board pose per usable view; the closed form (AX = XB) for the
    anchor camera of each connected part (``given`` poses are taken as they are); then board and
    camera poses propagated through the groups the cameras share."""

    def __init__(self, dataset, opts, usable, intr, given):
        self.dataset, self.opts, self.intr = dataset, opts, intr
        self.views = dataset.views
        self.mounts = {n: c.mount for n, c in dataset.cameras.items()}
        self.pnp = _pnp_all(dataset, usable, intr, dataset.board)
        self.rng = np.random.default_rng(0)
        self.by_cam: dict[str, list[int]] = {}
        for i in self.pnp:
            self.by_cam.setdefault(self.views[i].camera, []).append(i)
        self.cams: dict[str, np.ndarray] = {n: np.asarray(T, float) for n, T in given.items() if n in self.by_cam}
        self.boards: dict = {}
        self.tool = opts.board_mount == "tool"

    def run(self) -> _Init:
        views, cams, boards, by_cam, tool = self.views, self.cams, self.boards, self.by_cam, self.tool
        view_ok = np.array([i in self.pnp for i in range(len(views))])
        anchor_mount = "fixed" if tool else "wrist"
        order = sorted((n for n in by_cam if self.mounts[n] == anchor_mount), key=lambda n: -len(by_cam[n]))
        if not cams and order:
            cams[order[0]] = self.closed_form(order[0])
        self.propagate()
        for n in order:  # anchors of separate components (e.g. two wrist cameras, disjoint groups)
            if n not in cams:
                cams[n] = self.closed_form(n)
                self.propagate()
        missing = [n for n in by_cam if n not in cams]
        if missing:
            raise DegenerateDataError(
                f"camera(s) {', '.join(missing)} never saw the board in a group that a "
                f"{anchor_mount} camera also saw, so their pose cannot be tied to the robot; record groups in which "
                f"both cameras see the board.")
        init_warn = []
        for i in range(len(views)):
            if view_ok[i]:
                key = "tool" if tool else views[i].group
                if key not in boards:
                    view_ok[i] = False
        for n in self.dataset.cameras:
            said = any(w.startswith(f"camera '{n}' ") for w in getattr(self.dataset, "warnings", []))  # no images
            if n not in by_cam and not said:
                init_warn.append(f"camera '{n}' never saw the board; it is not calibrated.")
        return _Init(State(cams, boards, dict(self.intr)), view_ok, init_warn)

    def closed_form(self, n):
        opts, dataset = self.opts, self.dataset
        X, k, rres = self.closed_form_fit(n, lambda A: A)
        lo, hi = (0.5, 2.0) if opts.refine_intrinsics else (0.9, 1.1)  # intrinsics to be refined bias k
        bad_scale = opts.check_board_scale and np.isfinite(k) and not lo < k < hi
        # wrong intrinsics bias PnP rotations too (2 % focal, 6 px centre: ~3 degrees), so a looser bound
        # when they are to be refined
        max_misfit = ROTATION_MISFIT_DEG * (3.0 if opts.refine_intrinsics else 1.0)
        bad_rot = rres > np.radians(max_misfit)
        if bad_scale or bad_rot:
            hint = _convention_hint(lambda f: self.closed_form_fit(n, f), lo, hi, max_misfit)
            if hint:
                raise CalibrationInputError(f"camera '{n}': the arm poses and the camera's views of the board do not "
                                            f"fit each other as they are, but they do if {hint}")
            if not bad_rot:
                raise CalibrationInputError(scale_message(dataset, k, f"camera '{n}'"))
            raise CalibrationInputError(
                f"camera '{n}': the arm's rotations between samples (T_base_tcp) and the rotations of the board "
                f"the camera sees do not fit any camera mounting (median misfit {np.degrees(rres):.1f} degrees). "
                "Check that the poses are T_base_tcp with rotation vectors in radians, belong to the samples' "
                "images, that the board did not move within a group (group numbers), and the camera's intrinsics "
                "(K, dist in the rig file; --refine-intrinsics refines them).")
        return X

    def closed_form_fit(self, n, convert):
        views, pnp, tool = self.views, self.pnp, self.tool
        idx = self.by_cam[n]
        A_rel, B_rel = [], []
        if tool:
            groups = {0: idx}
        else:
            groups = {}
            for i in idx:
                groups.setdefault(views[i].group, []).append(i)
        for members in groups.values():
            for i, j in _pairs(members, 3000 if tool else 200, self.rng):
                Ai, Aj = convert(views[i].T_base_tcp), convert(views[j].T_base_tcp)
                if tool:
                    A_rel.append(Aj @ tf.inv_T(Ai))
                else:
                    A_rel.append(tf.inv_T(Aj) @ Ai)
                B_rel.append(pnp[j] @ tf.inv_T(pnp[i]))
        if not A_rel:
            raise DegenerateDataError(f"camera '{n}' has no two views of the board in one group; record several "
                                      "arm poses per board position.")
        return solve_ax_xb(np.asarray(A_rel), np.asarray(B_rel), f"camera '{n}'", return_scale=True)

    def propagate(self) -> None:
        """Board poses from the posed cameras, camera poses from the posed boards, until nothing new."""
        changed = True
        while changed:
            changed = self._boards_from_cameras() | self._cameras_from_boards()

    def _boards_from_cameras(self) -> bool:
        views, pnp, tool, mounts = self.views, self.pnp, self.tool, self.mounts
        est: dict = {}
        for n, T in self.cams.items():
            for i in self.by_cam.get(n, []):
                v = views[i]
                if tool:
                    est.setdefault("tool", []).append(tf.inv_T(v.T_base_tcp) @ T @ pnp[i])
                elif mounts[n] == "wrist":
                    est.setdefault(v.group, []).append(v.T_base_tcp @ T @ pnp[i])
                else:
                    est.setdefault(v.group, []).append(T @ pnp[i])
        changed = False
        for k, Ts in est.items():
            if k not in self.boards:
                self.boards[k] = _mean_pose(Ts)
                changed = True
        return changed

    def _cameras_from_boards(self) -> bool:
        views, pnp, tool, mounts, boards = self.views, self.pnp, self.tool, self.mounts, self.boards
        changed = False
        for n, idx in self.by_cam.items():
            if n in self.cams:
                continue
            Ts = []
            for i in idx:
                v = views[i]
                key = "tool" if tool else v.group
                if key not in boards:
                    continue
                Tb = boards[key]
                if tool:
                    Ts.append(v.T_base_tcp @ Tb @ tf.inv_T(pnp[i]))
                elif mounts[n] == "wrist":
                    Ts.append(tf.inv_T(v.T_base_tcp) @ Tb @ tf.inv_T(pnp[i]))
                else:
                    Ts.append(Tb @ tf.inv_T(pnp[i]))
            if Ts:
                self.cams[n] = _mean_pose(Ts)
                changed = True
        return changed


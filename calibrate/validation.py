"""Held-out prediction: how well a calibration predicts views the solve never saw.

What a user does with a result is predict: given the arm's reported pose, where does the camera
see the board? Split-half agreement measures spread only (a bias both halves share cancels in
it); this measures prediction. Given a split of a dataset's samples into training and held-out
ones (:func:`choose_held_out`):

1. the result comes from the training samples alone (:func:`validate` solves them; or pass a
   result made from them to :func:`predict_held_out`);
2. the still board is fitted on the training views with the result's camera poses held fixed:
   per group ``T_base_board`` (static board), or one ``T_tcp_board`` (board on the tool). A
   held-out group without training views (leave-one-group-out) gets its board pose from its
   other held-out views, view by view (leave one out), never from the predicted view itself;
   a fixed camera's view of a still board is the exception (below);
3. every held-out view's corners are predicted from its reported arm pose and compared with the
   detected ones: RMS in pixels and in millimetres at the board (each corner's pixel misfit
   mapped into the board plane through the projection's local 2 x 2 Jacobian);
4. beside it, what the result's own error model predicts for that RMS: the camera pose's
   covariance, the arm's estimated pose noise (per tool axis), the arm's kinematic error at
   that pose beyond what the training poses share (:mod:`calibrate.validation_arm`; then the
   camera covariance without its kinematic share, counted once) and the corner noise,
   propagated to every predicted corner (a board pose fitted on the training views is taken as
   exact: it rests on many views). ``ratio`` = measured / predicted: about 1 when the 1-sigma
   is honest.

A fixed camera looking at a still board sees the same image at every sample of the group, so a
board pose fitted on the group's training views (its own among them) or the solve's (which its
own views pin through Y) predicts its held-out view to the corner noise whatever Y's error:
0.11-0.31x what the 1-sigma said at the validation moves of simulated sessions
(benchmarks/bench_planner.py). What is fresh at a
held-out sample is the arm's pose and the wrist cameras' views, so a fixed camera's held-out
view is predicted through them (:func:`_chain_terms`): the board pose the same sample's wrist
views give with X and the reported arm pose, then ``C = Y^-1 W``, the closure AXB = YC at a
pose the solve never saw. What the 1-sigma predicts for it adds that board pose's uncertainty:
the wrist views' corner noise, X's covariance and the arm's noise, propagated through the fit.
Where no wrist camera saw the board at that sample, the group's board pose as above.

Uses the image-level solve's own camera model (``calibrate.bundle.camera``) and board geometry.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.camera import project_points
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.validation_arm import kinematic_share, without_kinematic_share

STEP = 1e-6  # metres / radians: the central differences' step
MIN_TRAINING_PER_GROUP = 2  # a group keeps at least this many training samples


@dataclass(frozen=True)
class Split:
    """Sample numbers: the solve's and the held-out ones (disjoint)."""

    training: frozenset[int]
    held_out: frozenset[int]


@dataclass(frozen=True)
class CameraPrediction:
    camera: str
    views: int  # held-out views predicted
    corners: int
    rms_px: float  # RMS over corners of |detected - predicted| (pixels)
    rms_mm: float  # the same misfit in the board plane (millimetres)
    predicted_rms_px: float | None  # what the result's error model predicts for rms_px (None: no covariance)
    predicted_rms_mm: float | None
    view_rms_px: tuple[tuple[int, float], ...] = ()  # per held-out view: (sample, RMS px)

    @property
    def worst(self) -> tuple[int, float] | None:
        """The held-out view predicted worst: (sample, RMS px)."""
        return max(self.view_rms_px, key=lambda v: v[1]) if self.view_rms_px else None

    @property
    def ratio(self) -> float | None:
        """Measured over predicted RMS (px): about 1 when the 1-sigma is honest."""
        return None if not self.predicted_rms_px else self.rms_px / self.predicted_rms_px


@dataclass(frozen=True)
class Validation:
    training: tuple[int, ...]
    held_out: tuple[int, ...]
    cameras: Mapping[str, CameraPrediction]
    unpredicted: int = 0  # held-out views with no board pose to predict from

    def to_dict(self) -> dict:
        """The ``validation:`` section of calibration.yaml."""
        def r(v, n=4):
            return None if v is None else round(float(v), n)

        return {"held_out_samples": list(self.held_out), "training_samples": len(self.training),
                "unpredicted_views": int(self.unpredicted),
                "cameras": {c.camera: {"views": c.views, "corners": c.corners, "rms_px": r(c.rms_px),
                                       "rms_mm": r(c.rms_mm), "predicted_rms_px": r(c.predicted_rms_px),
                                       "predicted_rms_mm": r(c.predicted_rms_mm), "ratio": r(c.ratio, 3),
                                       "worst_view": None if c.worst is None else
                                       {"sample": int(c.worst[0]), "rms_px": r(c.worst[1])}}
                            for c in self.cameras.values()}}


def choose_held_out(dataset, k: int, seed: int = 0) -> Split:
    """``k`` held-out samples spread over the groups (round robin over the groups in a seeded
    order, random samples within each), every group keeping at least
    :data:`MIN_TRAINING_PER_GROUP` training samples; deterministic for a seed."""
    by_group: dict[int, list[int]] = {}
    for s, (g, _) in sorted(dataset.samples.items()):
        by_group.setdefault(int(g), []).append(int(s))
    spare = sum(max(len(v) - MIN_TRAINING_PER_GROUP, 0) for v in by_group.values())
    if not 1 <= k <= spare:
        raise CalibrationInputError(
            f"--validate {k}: choose between 1 and {spare} held-out samples (the {len(dataset.samples)} samples "
            f"in {len(by_group)} group(s) must keep at least {MIN_TRAINING_PER_GROUP} per group for the solve).")
    rng = np.random.default_rng(seed)
    pools = {g: list(rng.permutation(v)) for g, v in by_group.items()}
    order = list(rng.permutation(sorted(pools)))
    held: list[int] = []
    while len(held) < k:
        for g in order:
            if len(held) < k and len(pools[g]) > MIN_TRAINING_PER_GROUP:
                held.append(int(pools[g].pop()))
    return Split(training=frozenset(dataset.samples) - frozenset(held), held_out=frozenset(held))


def subset(dataset, samples) -> object:
    """The dataset restricted to ``samples`` (views, poses and joints)."""
    keep = set(samples)
    return replace(dataset, views=[v for v in dataset.views if v.sample in keep],
                   samples={s: dataset.samples[s] for s in keep if s in dataset.samples},
                   joints={s: q for s, q in dataset.joints.items() if s in keep})


def validate(dataset, split: Split, solve: Callable, board_mount: str = "static") -> tuple[object, Validation]:
    """``(result, validation)``: ``solve`` (a Dataset -> CalibrationResult) on the training samples
    only, then :func:`predict_held_out`."""
    result = solve(subset(dataset, split.training))
    return result, predict_held_out(dataset, split, result, board_mount)


# ------------------------------------------------------------------------------------ the prediction
@dataclass(frozen=True)
class _Ctx:
    """What every view's prediction needs: the board, the result's cameras, noise and intrinsics."""

    board: object  # BoardSpec
    P: np.ndarray  # (N, 3) corner points, board frame, at the result's board scale
    mounts: Mapping[str, str]
    poses: Mapping[str, np.ndarray]  # T_tcp_cam / T_base_cam
    cov: Mapping[str, np.ndarray | None]  # 6x6 [dt, dphi] per camera
    intr: Mapping[str, object]
    corner_px: float | None  # corner noise (1-sigma per image axis)
    arm_sigma: np.ndarray  # (6,) per tool axis [t (m), phi (rad)]; zeros: exact
    kin_cov: tuple  # per sample: 6x6 tool-frame share of the arm's kinematic error (validation_arm)
    board_mount: str


def _context(dataset, result, board_mount: str, training=frozenset()) -> _Ctx:
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.recordings.rig import parse_intrinsics

    bs = result.extra.get("board_scale_by_arm_motion") or {}
    scale = bs.get("factor", 1.0) if bs.get("estimated") else 1.0  # else only the check's estimate, not applied
    _, P = object_points(dataset.board)
    noise = result.extra.get("noise") or {}
    st = noise.get("robot_translation_mm_tool_xyz") or [noise.get("robot_translation_mm", 0.0)] * 3
    sr = noise.get("robot_rotation_deg_tool_xyz") or [noise.get("robot_rotation_deg", 0.0)] * 3
    corner = result.extra.get("pixel_noise_px", noise.get("pixel_px"))
    cams = {n: c for n, c in result.cameras.items() if n in dataset.cameras}
    kin = kinematic_share(dataset, result, training)
    return _Ctx(board=dataset.board, P=P * float(scale), mounts={n: c.mount for n, c in cams.items()},
                poses={n: np.asarray(c.T, dtype=float) for n, c in cams.items()},
                cov={n: None if c.covariance is None else
                     without_kinematic_share(np.asarray(c.covariance, dtype=float),
                                             c.extra.get("sigma_robot_kinematics") if kin[0] else None)
                     for n, c in cams.items()},
                intr={n: parse_intrinsics({k: c.intrinsics[k] for k in ("size", "K", "dist")},  # not its sigma
                                          f"result camera '{n}'") if c.intrinsics
                      else dataset.cameras[n].intrinsics for n, c in cams.items()},
                corner_px=None if corner is None else float(corner),
                arm_sigma=np.r_[np.asarray(st, float) * 1e-3, np.radians(np.asarray(sr, float))],
                kin_cov=kin,
                board_mount=board_mount)


def _left(ctx: _Ctx, view, T_cam_parent: np.ndarray | None = None, A: np.ndarray | None = None) -> np.ndarray:
    """``L`` with ``T_cam_board = L @ W`` (W: T_base_board for a static board, T_tcp_board on the tool)."""
    Tc = ctx.poses[view.camera] if T_cam_parent is None else T_cam_parent
    A = view.T_base_tcp if A is None else A
    if ctx.board_mount == "tool":
        return tf.inv_T(Tc) @ A
    if ctx.mounts[view.camera] == "wrist":
        return tf.inv_T(Tc) @ tf.inv_T(A)
    return tf.inv_T(Tc)


def _project(ctx: _Ctx, view, T_cam_board: np.ndarray, P: np.ndarray | None = None) -> np.ndarray:
    i = ctx.intr[view.camera]
    return project_points(T_cam_board, ctx.P[view.corner_ids] if P is None else P, i.K, i.dist)


def _fit_board(ctx: _Ctx, views) -> np.ndarray | None:
    """Least-squares ``W`` (4x4) the ``views`` agree on, cameras and arm poses held fixed (Huber
    at 1 px); None when no view has a PnP pose to start from."""
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.recordings.model import Detection
    from scipy.optimize import least_squares

    Ls = [_left(ctx, v) for v in views]
    W0 = None
    for L, v in zip(Ls, views):
        i = ctx.intr[v.camera]
        r = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), ctx.board, i.K, i.dist)
        if r is not None:
            W0 = tf.inv_T(L) @ r[0]
            break
    if W0 is None:
        return None

    def W_of(x):
        return tf.make_T(tf.exp_so3(x[3:]) @ W0[:3, :3], W0[:3, 3] + x[:3])

    def residuals(x):
        W = W_of(x)
        return np.concatenate([(_project(ctx, v, L @ W) - v.corners_px).ravel() for L, v in zip(Ls, views)])

    return W_of(least_squares(residuals, np.zeros(6), loss="huber", f_scale=1.0).x)


def _perturbed(T: np.ndarray, k: int, h: float, right: bool) -> np.ndarray:
    """``T`` moved by ``h`` along [dt, dphi]_k: left (the camera covariance's convention: t + dt,
    exp(dphi) R) or right (the arm's noise per tool axis: A @ [exp(dphi), dt])."""
    d = np.zeros(6)
    d[k] = h
    if right:
        return T @ tf.make_T(tf.exp_so3(d[3:]), d[:3])
    return tf.make_T(tf.exp_so3(d[3:]) @ T[:3, :3], T[:3, 3] + d[:3])


def _jacobian(f: Callable[[int, float], np.ndarray]) -> np.ndarray:
    """(N, 2, 6) central differences of ``f(k, h)`` -> (N, 2) pixels."""
    return np.stack([(f(k, STEP) - f(k, -STEP)) / (2 * STEP) for k in range(6)], axis=-1)


def _arm_cov(ctx: _Ctx, view, through_y: bool = False) -> np.ndarray:
    """6x6 tool-frame covariance of the arm's reported pose at ``view``: its noise and kinematic
    share (``through_y``: a fixed camera's view predicted through it,
    :func:`calibrate.validation_arm.kinematic_share`)."""
    return np.diag(ctx.arm_sigma ** 2) + ctx.kin_cov[1 if through_y else 0].get(int(view.sample), 0.0)


def _view_terms(ctx: _Ctx, view, W: np.ndarray, board_cov: np.ndarray | None = None):
    """Per corner of one view: squared misfit (px^2, mm^2) and the model's predicted mean square
    (px^2, mm^2; nan without a camera covariance); ``board_cov`` (6x6, the perturbation of
    :func:`_perturbed`, left) the board pose's covariance, when it counts."""
    T_cb = _left(ctx, view) @ W
    P = ctx.P[view.corner_ids]
    e = view.corners_px - _project(ctx, view, T_cb, P)
    Jb = np.stack([(_project(ctx, view, T_cb, P + STEP * ax) - _project(ctx, view, T_cb, P - STEP * ax)) / (2 * STEP)
                   for ax in np.eye(3)[:2]], axis=-1)  # (N, 2, 2): pixels per metre in the board plane
    Jb_inv = np.linalg.inv(Jb)
    d_mm = np.einsum("nij,nj->ni", Jb_inv, e) * 1e3
    cov = ctx.cov[view.camera]
    if cov is None or ctx.corner_px is None:
        nan = np.full(len(e), np.nan)
        return np.sum(e ** 2, 1), np.sum(d_mm ** 2, 1), nan, nan
    Jc = _camera_jacobian(ctx, view, W)
    C = np.einsum("nik,kl,njl->nij", Jc, cov, Jc) + ctx.corner_px ** 2 * np.eye(2)
    if np.any(ctx.arm_sigma > 0) and (ctx.board_mount == "tool" or ctx.mounts[view.camera] == "wrist"):
        Ja = _arm_jacobian(ctx, view, W)
        C = C + np.einsum("nik,kl,njl->nij", Ja, _arm_cov(ctx, view), Ja)
    if board_cov is not None:
        Jw = _board_jacobian(ctx, view, W)
        C = C + np.einsum("nik,kl,njl->nij", Jw, board_cov, Jw)
    C_mm = np.einsum("nik,nkl,njl->nij", Jb_inv, C, Jb_inv) * 1e6
    return (np.sum(e ** 2, 1), np.sum(d_mm ** 2, 1), np.trace(C, axis1=1, axis2=2),
            np.trace(C_mm, axis1=1, axis2=2))


def _fresh_views(ctx: _Ctx, view, held_views) -> list:
    """For a fixed camera's view of a still board: the wrist cameras' views of the same sample
    (what is fresh there, module docstring); else none."""
    if ctx.board_mount == "tool" or ctx.mounts[view.camera] != "fixed":
        return []
    return [v for v in held_views if v.sample == view.sample and ctx.mounts.get(v.camera) == "wrist"]


def _board_jacobian(ctx: _Ctx, view, W: np.ndarray) -> np.ndarray:
    """(N, 2, 6) the view's corners against the board pose ``W`` (left perturbation, :func:`_perturbed`)."""
    P = ctx.P[view.corner_ids]
    return _jacobian(lambda k, h: _project(ctx, view, _left(ctx, view) @ _perturbed(W, k, h, False), P))


def _camera_jacobian(ctx: _Ctx, view, W: np.ndarray) -> np.ndarray:
    """(N, 2, 6) the view's corners against its camera's pose (left perturbation)."""
    P, Tc = ctx.P[view.corner_ids], ctx.poses[view.camera]
    return _jacobian(lambda k, h: _project(ctx, view, _left(ctx, view, T_cam_parent=_perturbed(Tc, k, h, False)) @ W,
                                           P))


def _arm_jacobian(ctx: _Ctx, view, W: np.ndarray) -> np.ndarray:
    """(N, 2, 6) the view's corners against the arm's reported pose (right perturbation, tool frame)."""
    P, A = ctx.P[view.corner_ids], view.T_base_tcp
    return _jacobian(lambda k, h: _project(ctx, view, _left(ctx, view, A=_perturbed(A, k, h, True)) @ W, P))


def _fit_jacobians(ctx: _Ctx, view, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(2N, 6) each: the view's corners against the board pose ``W``, its camera's pose and the
    arm's pose (the perturbations of :func:`_perturbed`)."""
    return tuple(J(ctx, view, W).reshape(-1, 6) for J in (_board_jacobian, _camera_jacobian, _arm_jacobian))


def _board_fit_cov(ctx: _Ctx, views, W: np.ndarray) -> np.ndarray:
    """6x6 covariance ([dt, dphi], left) of the board pose ``W`` fitted on ``views`` (wrist): the
    corner noise through the fit's normal equations, plus each view's camera covariance and the
    arm's noise carried through the fit (``-N^-1 J_W^T J_u`` per unknown ``u`` held fixed in it)."""
    JW, JX, JA = zip(*(_fit_jacobians(ctx, v, W) for v in views))
    N_inv = np.linalg.pinv(sum(J.T @ J for J in JW), hermitian=True)
    cov = ctx.corner_px ** 2 * N_inv
    for v, Jw, Jx, Ja in zip(views, JW, JX, JA):
        if ctx.cov[v.camera] is not None:
            G = N_inv @ Jw.T @ Jx
            cov = cov + G @ ctx.cov[v.camera] @ G.T
        G = N_inv @ Jw.T @ Ja
        cov = cov + G @ _arm_cov(ctx, v, through_y=True) @ G.T
    return cov


def _chain_terms(ctx: _Ctx, view, via):
    """:func:`_view_terms` of a fixed camera's held-out ``view`` predicted through the same
    sample's wrist ``via`` views (module docstring); None when they give no board pose."""
    W = _fit_board(ctx, via)
    if W is None:
        return None
    if ctx.corner_px is None or ctx.cov[view.camera] is None:  # no 1-sigma to predict with
        return _view_terms(ctx, view, W)
    return _view_terms(ctx, view, W, board_cov=_board_fit_cov(ctx, via, W))


def _board_for(ctx: _Ctx, view, train_views, held_views, fitted: dict) -> np.ndarray | None:
    """The board pose to predict ``view`` with: fitted on the training views of its group (one
    ``T_tcp_board`` on the tool; or given in ``fitted``); a group the training lacks: on its other
    held-out views."""
    key = "tool" if ctx.board_mount == "tool" else int(view.group)
    if key not in fitted:
        same = [v for v in train_views if ctx.board_mount == "tool" or int(v.group) == key]
        fitted[key] = _fit_board(ctx, same) if same else None
    if fitted[key] is not None or key == "tool":
        return fitted[key]
    others = [v for v in held_views if int(v.group) == key and v.sample != view.sample]
    return _fit_board(ctx, others) if others else None


def predict_held_out(dataset, split: Split, result, board_mount: str = "static",
                     boards: Mapping | None = None, fixed_through_wrist: bool = True) -> Validation:
    """Each held-out view's corners predicted from its reported arm pose, ``result`` (made from
    ``split.training`` only) and the board fitted on the training views (module docstring), or
    the board poses ``boards`` the solve of the training views estimated (group -> T_base_board,
    ``"tool"`` -> T_tcp_board); a fixed camera's view of a still board through the same sample's
    wrist views unless ``fixed_through_wrist`` is False (then as every view)."""
    ctx = _context(dataset, result, board_mount, split.training)
    usable = [v for v in dataset.views if v.camera in ctx.poses]
    train = [v for v in usable if v.sample in split.training]
    held = [v for v in usable if v.sample in split.held_out]
    fitted: dict = {("tool" if k == "tool" else int(k)): np.asarray(W, dtype=float) for k, W in (boards or {}).items()}
    per: dict[str, list] = {}
    unpredicted = 0
    for v in held:
        via = _fresh_views(ctx, v, held) if fixed_through_wrist else []
        if via:
            terms = _chain_terms(ctx, v, via)
            if terms is not None:
                per.setdefault(v.camera, []).append((int(v.sample), *terms))
                continue
        W = _board_for(ctx, v, train, held, fitted)
        if W is None:
            unpredicted += 1
            continue
        per.setdefault(v.camera, []).append((int(v.sample), *_view_terms(ctx, v, W)))
    cams = {}
    for cam, terms in per.items():
        px2, mm2, ppx2, pmm2 = (np.concatenate([t[i] for t in terms]) for i in range(1, 5))
        have = bool(np.all(np.isfinite(ppx2)))
        cams[cam] = CameraPrediction(
            camera=cam, views=len(terms), corners=int(len(px2)), rms_px=float(np.sqrt(np.mean(px2))),
            rms_mm=float(np.sqrt(np.mean(mm2))), predicted_rms_px=float(np.sqrt(np.mean(ppx2))) if have else None,
            predicted_rms_mm=float(np.sqrt(np.mean(pmm2))) if have else None,
            view_rms_px=tuple((t[0], float(np.sqrt(np.mean(t[1])))) for t in terms))
    return Validation(training=tuple(sorted(split.training)), held_out=tuple(sorted(split.held_out)),
                      cameras=cams, unpredicted=unpredicted)


# ------------------------------------------------------------------ cross-validated, from the jackknife
@dataclass(frozen=True)
class CrossValidation:
    """The prediction of every sample from a solve that did not use it, at no extra solve: each
    jackknife solve (calibrate/bundle/empirical.py) predicts the views of the samples it left out,
    as :func:`predict_held_out` does, with that solve's own board poses (refitted on its training
    views where the result deploys other cameras than the solve's); pooled over
    the folds per camera. What the 1-sigma predicts uses the result's covariance scaled by
    ``K / (K - 1)`` (a fold solves ``(K - 1) / K`` of the data)."""

    folds: int
    cameras: Mapping[str, CameraPrediction]
    unpredicted: int = 0

    def to_dict(self) -> dict:
        """The ``cross_validation:`` section of calibration.yaml."""
        v = Validation(training=(), held_out=(), cameras=self.cameras, unpredicted=self.unpredicted).to_dict()
        return {"folds": self.folds, "unpredicted_views": v["unpredicted_views"], "cameras": v["cameras"],
                "note": "each sample predicted by a jackknife solve that left it out (its reported arm pose, the "
                        "board fitted on that solve's views)"}


def _pooled(name: str, parts: list[CameraPrediction]) -> CameraPrediction:
    n = np.array([p.corners for p in parts], dtype=float)

    def pool(vals):
        return None if any(v is None for v in vals) else float(np.sqrt(np.sum(np.square(vals) * n) / np.sum(n)))

    return CameraPrediction(camera=name, views=sum(p.views for p in parts), corners=int(n.sum()),
                            rms_px=pool([p.rms_px for p in parts]), rms_mm=pool([p.rms_mm for p in parts]),
                            predicted_rms_px=pool([p.predicted_rms_px for p in parts]),
                            predicted_rms_mm=pool([p.predicted_rms_mm for p in parts]),
                            view_rms_px=tuple(sorted(v for p in parts for v in p.view_rms_px)))


def cross_validated(dataset, folds, result, solved: Mapping[str, np.ndarray], board_mount: str = "static",
                    units: int | None = None) -> CrossValidation | None:
    """:class:`CrossValidation` of ``result`` over its jackknife ``folds`` (JackknifeFold); None
    without folds. ``solved``: the full solve's cameras, which the folds' deviate from; a fold's
    deployed camera is ``result``'s with that deviation (``T @ solved^-1 @ fold``: the same camera
    where the result deploys the solve's own, to first order where it deploys the transforms
    through the reported poses beside kinematics-corrected ones). ``units``: the jackknife's
    (default: as many as ``folds``)."""
    if not folds:
        return None
    K = units or len(folds)
    grow = K / (K - 1) if K > 1 else 1.0
    per: dict[str, list[CameraPrediction]] = {}
    unpredicted = 0
    own = all(np.allclose(c.T, solved[n]) for n, c in result.cameras.items() if n in solved)
    for fold in folds:
        cams = {n: replace(c, T=np.asarray(c.T, dtype=float) @ tf.inv_T(solved[n]) @ fold.cameras[n],
                           covariance=None if c.covariance is None else np.asarray(c.covariance) * grow)
                for n, c in result.cameras.items() if n in fold.cameras and n in solved}
        split = Split(training=frozenset(dataset.samples) - fold.held_out, held_out=fold.held_out)
        # the folds' own board poses (else refitted with the deployed cameras) for every view: the
        # arm-model choice (calibrate/bundle/model_choice.py) judges its candidates by this prediction
        val = predict_held_out(dataset, split, replace(result, cameras=cams), board_mount,
                               boards=fold.boards if own else None, fixed_through_wrist=False)
        unpredicted += val.unpredicted
        for n, c in val.cameras.items():
            per.setdefault(n, []).append(c)
    return CrossValidation(folds=len(folds), cameras={n: _pooled(n, parts) for n, parts in per.items()},
                           unpredicted=unpredicted)

"""Views whose board pose contradicts the arm's motion and the other views of their set are dropped
before the solve (the grid found was not the board, or was numbered from the wrong corner).

Needs no calibration: for a wrist camera and a still board, ``B_i B_j^-1 = X^-1 (A_i^-1 A_j) X``
(A the arm's reported T_base_tcp, B the board's PnP pose in the camera), and for a fixed camera
and the board on the tool, ``B_i^-1 B_j = Z^-1 (A_i^-1 A_j) Z``: a conjugate of the arm's own
motion, so both turn by the same angle. A fixed camera and a still board see the board not move
within a group (angle 0). The set of a view: a wrist camera's views of one group; a fixed
camera's views of one group (still board) or all of them (board on the tool), whichever the
views fit better. A view's score is the median over the other views of its set of the
difference of the two angles; it is dropped when that is more than :data:`FACTOR` x the set's
median score and more than :data:`FLOOR_DEG` (far beyond the noise of PnP and the arm). A
chessboard that looks the same turned half a turn (squares across + down even) may be numbered
from the opposite corner: such a view is renumbered when that numbering fits, instead of dropped.
Sets of fewer than :data:`MIN_SET` views are not judged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from hybrid_handeye.recordings.model import Detection
from hybrid_handeye.recordings.rig import BoardSpec, CameraSpec

FLOOR_DEG = 3.0
FACTOR = 6.0
MIN_SET = 4


@dataclass(frozen=True)
class Consistency:
    """The views kept (some renumbered) and what was done, for the warnings."""

    views: list
    dropped: dict[str, list[tuple[int, float]]]  # camera -> [(sample, angle misfit deg)]
    renumbered: dict[str, list[int]]  # camera -> samples numbered from the opposite corner
    agree_deg: dict[str, float]  # camera -> the median misfit of its views (the noise; the largest of its sets)


def _pose(view, spec: BoardSpec, cam: CameraSpec, ids=None):
    from hybrid_handeye.calibrate.detect import estimate_pose

    det = Detection(corner_ids=np.asarray(view.corner_ids if ids is None else ids), corners_px=view.corners_px)
    got = estimate_pose(det, spec, cam.intrinsics.K, cam.intrinsics.dist)
    return None if got is None else got[0]


def _angles(Ts: np.ndarray, how: str) -> np.ndarray:
    """(n, n) rotation angles (deg) of ``T_i^-1 T_j`` (``left``) or ``T_i T_j^-1`` (``right``)."""
    R = Ts[:, :3, :3]
    rel = np.einsum("iba,jbc->ijac", R, R) if how == "left" else np.einsum("iab,jcb->ijac", R, R)
    tr = np.clip((np.trace(rel, axis1=2, axis2=3) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(tr))


def _misfit(A: np.ndarray, B: np.ndarray, model: str) -> np.ndarray:
    """(n, n) |angle of the arm's motion - angle of the board's| (deg) under ``model``."""
    if model == "still":  # fixed camera, still board: the board does not turn
        return _angles(B, "right")
    arm = _angles(A, "left")
    return np.abs(arm - _angles(B, "right" if model == "wrist" else "left"))


def _scores(M: np.ndarray) -> np.ndarray:
    n = len(M)
    off = M[~np.eye(n, dtype=bool)].reshape(n, n - 1)
    return np.median(off, axis=1)


def _flipped_ids(spec: BoardSpec, ids: np.ndarray) -> np.ndarray | None:
    """The ids of the board numbered from the opposite corner when it looks the same that way."""
    if spec.type != "chessboard" or sum(spec.squares) % 2:
        return None
    nx, ny = spec.inner_corners
    return nx * ny - 1 - np.asarray(ids)


def _sets(views: list, cam: CameraSpec, Ts: dict, A: dict) -> tuple[str, list[list[int]]]:
    """The model and the sets of view indices of one camera's views."""
    by_group: dict[int, list[int]] = {}
    for k in Ts:
        by_group.setdefault(views[k].group, []).append(k)
    groups = [g for g in by_group.values() if len(g) >= MIN_SET]
    if cam.mount == "wrist":
        return "wrist", groups
    whole = sorted(Ts)

    def fit(model, sets):
        s = [_scores(_misfit(np.array([A[k] for k in ks]), np.array([Ts[k] for k in ks]), model)) for ks in sets]
        return float(np.median(np.concatenate(s))) if s else np.inf

    still, tool = fit("still", groups), fit("tool", [whole] if len(whole) >= MIN_SET else [])
    return ("still", groups) if still <= tool else ("tool", [whole] if len(whole) >= MIN_SET else [])


def check_views(views: list, cameras: dict[str, CameraSpec], spec: BoardSpec) -> Consistency:
    """Drop (or renumber) the views that contradict the arm's motion; see the module text."""
    drop: set[int] = set()
    new_ids: dict[int, np.ndarray] = {}
    dropped: dict[str, list] = {}
    renumbered: dict[str, list] = {}
    agree: dict[str, float] = {}
    for name, cam in cameras.items():
        idx = [k for k, v in enumerate(views) if v.camera == name]
        Ts = {k: T for k in idx if (T := _pose(views[k], spec, cam)) is not None}
        A = {k: np.asarray(views[k].T_base_tcp, dtype=float) for k in Ts}
        model, sets = _sets(views, cam, Ts, A)
        for ks in sets:
            M = _misfit(np.array([A[k] for k in ks]), np.array([Ts[k] for k in ks]), model)
            score = _scores(M)
            noise = float(np.median(score))
            agree[name] = max(agree.get(name, 0.0), noise)
            limit = max(FLOOR_DEG, FACTOR * noise)
            for row, k in enumerate(ks):
                if score[row] <= limit:
                    continue
                flipped = _flipped_ids(spec, views[k].corner_ids)
                T2 = _pose(views[k], spec, cam, flipped) if flipped is not None else None
                if T2 is not None:
                    Bs = np.array([T2 if j == k else Ts[j] for j in ks])
                    if _scores(_misfit(np.array([A[j] for j in ks]), Bs, model))[row] <= limit:
                        new_ids[k] = flipped
                        renumbered.setdefault(name, []).append(views[k].sample)
                        continue
                drop.add(k)
                dropped.setdefault(name, []).append((views[k].sample, float(score[row])))
    kept = []
    for k, v in enumerate(views):
        if k in drop:
            continue
        if k in new_ids:
            order = np.argsort(new_ids[k])
            v = replace(v, corner_ids=new_ids[k][order], corners_px=v.corners_px[order])
        kept.append(v)
    return Consistency(kept, dropped, renumbered, agree)


def consistency_warnings(c: Consistency) -> list[str]:
    out = []
    for cam, items in c.dropped.items():
        samples = ", ".join(f"{s} ({a:.1f} deg)" for s, a in items[:10]) + (" ..." if len(items) > 10 else "")
        out.append(f"camera '{cam}': {len(items)} view(s) dropped because the board pose found contradicts the "
                   f"arm's motion and the other views (the board turns by another angle than the arm, where the "
                   f"other views agree within {c.agree_deg.get(cam, 0.0):.2f} deg): samples {samples}. The grid "
                   "found is likely not the board; check those images.")
    for cam, samples in c.renumbered.items():
        out.append(f"camera '{cam}': {len(samples)} view(s) of the half-turn symmetric chessboard were numbered from "
                   f"the opposite corner by the image alone; renumbered to fit the arm's motion (samples "
                   f"{', '.join(str(s) for s in samples[:10])}{' ...' if len(samples) > 10 else ''}).")
    return out

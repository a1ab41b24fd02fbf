"""The next board pose suggested to the operator (``plan.suggest_board: true``), from the expected
information of candidate placements the cameras see.

Candidates (base frame, from the current guess of the first fixed camera's pose): the board's
centre on a line of sight through the middle half of that camera's image, at distances where it
spans 30-60 % of the image, its face turned to the camera and tilted up to ``MAX_TILT_DEG`` in a
spread of directions, rolled at random. A candidate is kept when the fixed camera sees the whole
board (3 % margin) at most ``MAX_VIEW_DEG`` off straight on, and the wrist camera can face it
from a pose the motion gate and the robot allow (:func:`acquire.planner.aim_at_board` with the
session's checks). Its score: the expected 1-sigma (:mod:`calibrate.design`, as the information
planner's) after everything recorded plus the group the geometric planner would plan there; the
best one is suggested, in the base frame and as the turn from the last placement ("turn it 25 deg
towards the fixed camera, 10 deg up"). The simulated operator puts the board there when its own
constraints allow (drivers/sim/operator.py ``place_board(group, suggestion=T)``); a person is told.

Cost: per candidate one aim (up to 72 pose checks) and one geometric plan; ``CANDIDATES`` of
them, a few seconds per placement on a loaded machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from hybrid_handeye import transforms as tf

if TYPE_CHECKING:
    from hybrid_handeye.acquire.session import Session

CANDIDATES = 12
MAX_TILT_DEG = 35.0
MAX_VIEW_DEG = 50.0  # the board seen at most this far from straight on by the fixed camera


@dataclass(frozen=True)
class Suggestion:
    T_base_board: np.ndarray
    text: str  # what the operator is told
    expected: object  # calibrate.design.Sigma after the group there


def candidates(T_base_cam: np.ndarray, K: np.ndarray, size, board, rng: np.random.Generator, n: int) -> list:
    """``n`` board poses (T_base_board) in front of the camera at ``T_base_cam`` (module docstring)."""
    out = []
    w, h = size
    diag = float(np.hypot(*board.size_m))
    for _ in range(n):
        x = rng.uniform(-0.25, 0.25) * w / K[0, 0]
        y = rng.uniform(-0.25, 0.25) * h / K[1, 1]
        ray = T_base_cam[:3, :3] @ (np.array([x, y, 1.0]) / np.linalg.norm([x, y, 1.0]))
        d = K[0, 0] * diag / (rng.uniform(0.3, 0.6) * np.hypot(w, h))
        centre = T_base_cam[:3, 3] + d * ray
        tilt, az = np.radians(rng.uniform(0.0, MAX_TILT_DEG)), rng.uniform(0, 2 * np.pi)
        from hybrid_handeye.acquire.planner import look_rotation

        R0 = look_rotation(ray, 0.0)  # z along the ray: the board's z (into the board) points away
        z = R0 @ np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        R = look_rotation(z, rng.uniform(0, 2 * np.pi))
        out.append(tf.make_T(R, centre - R @ board.centre()))
    return out


def describe(T_new: np.ndarray, T_last: np.ndarray | None, T_base_cam: np.ndarray, board) -> str:
    """Where to put the board, in the base frame and as a turn from the last placement."""
    c = tf.transform_points(T_new, board.centre()[None])[0]
    where = f"its centre at [{c[0] * 1e3:.0f}, {c[1] * 1e3:.0f}, {c[2] * 1e3:.0f}] mm in the robot's base frame"
    face = -T_new[:3, 2]  # the printed side's normal
    to_cam = T_base_cam[:3, 3] - c
    to_cam /= np.linalg.norm(to_cam)
    if T_last is None:
        off = np.degrees(np.arccos(np.clip(face @ to_cam, -1, 1)))
        return f"place the board with {where}, facing the fixed camera {off:.0f} deg off"
    old = -T_last[:3, 2]
    d_cam = np.degrees(np.arccos(np.clip(old @ to_cam, -1, 1)) - np.arccos(np.clip(face @ to_cam, -1, 1)))
    d_up = np.degrees(np.arcsin(np.clip(face[2], -1, 1)) - np.arcsin(np.clip(old[2], -1, 1)))
    turn = f"turn it {abs(d_cam):.0f} deg {'towards' if d_cam >= 0 else 'away from'} the fixed camera"
    tilt = f", {abs(d_up):.0f} deg {'up' if d_up >= 0 else 'down'}" if abs(d_up) >= 3 else ""
    return f"place the board with {where}; {turn}{tilt}"


def suggest(session: Session, gid: int, rng: np.random.Generator | int | None = None) -> Suggestion | None:
    """The best next placement for group ``gid``, or None (no fixed camera guess, no recorded
    sample yet, or no candidate the cameras and the arm can use)."""
    from hybrid_handeye.acquire.info_planner import arm_sensitivity, recorded_design
    from hybrid_handeye.acquire.planner import BoardView, aim_at_board, plan_group
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.calibrate.design import CameraModel

    wrist = session.wrist[0] if session.wrist else None
    fixed = next((f for f in session.fixed if f in session.Y_guess), None)
    if wrist is None or fixed is None or not session.samples:
        return None
    rng = np.random.default_rng(rng)
    board = session.rig.board
    points = object_points(board)[1]
    cams = {n: CameraModel(session.models[n].K, tuple(int(v) for v in session.intrinsics[n]["size"]))
            for n in (wrist, fixed)}
    X, Y = session.X_guess[wrist], session.Y_guess[fixed]
    arm, _ = arm_sensitivity(session.samples, session.writer.meta.robot, session.kinematic_accuracy)
    T_now = session.samples[-1].T_base_tcp
    best = None
    for W in candidates(Y, cams[fixed].K, cams[fixed].size, board, rng, CANDIDATES):
        T_cam_board = tf.inv_T(Y) @ W
        if _hidden(T_cam_board, np.vstack([points, board.outline()]), cams[fixed], 0.03 * min(cams[fixed].size)) \
                or _view_angle_deg(T_cam_board, board) > MAX_VIEW_DEG:
            continue
        T_aim = aim_at_board(W, board, X, T_now, cams[wrist].K, cams[wrist].size[0], session._admissible)
        if T_aim is None:
            continue
        view = BoardView(tf.inv_T(T_aim @ X) @ W, board.size_m, points, cams[wrist].K, cams[wrist].size)
        plan = plan_group(T_aim, X, view, session.plan_settings, session._admissible, rng=rng)
        design = recorded_design(session.samples, wrist, fixed, X, Y, points, cams, arm,
                                 kin_estimate=session.plan_settings.kinematics == "estimate")
        for T in [T_aim] + plan.targets:
            design.add(T, W, None if arm is None else arm.at_pose(T))
        s = design.sigma()
        if s is None:
            continue
        score = (s.worst_mm, s.worst_deg)
        if best is None or score[0] / best[0][0] + score[1] / best[0][1] < 2:
            best = (score, W, s)
    if best is None:
        return None
    last = next((Y @ s.views[fixed].T_cam_board for s in reversed(session.samples)
                 if s.views.get(fixed) is not None and s.views[fixed].T_cam_board is not None), None)
    return Suggestion(best[1], describe(best[1], last, Y, board), best[2])


def _view_angle_deg(T_cam_board: np.ndarray, board) -> float:
    """Angle between the board's normal and the fixed camera's line of sight to its centre."""
    c = tf.transform_points(T_cam_board, board.centre()[None])[0]
    return float(np.degrees(np.arccos(np.clip(T_cam_board[:3, 2] @ c / np.linalg.norm(c), -1.0, 1.0))))


def _hidden(T_cam_board: np.ndarray, points: np.ndarray, cam, margin_px: float = 8.0) -> bool:
    """True when some corner falls outside the image or the camera sees the board's back."""
    if tf.inv_T(T_cam_board)[2, 3] >= 0:  # the camera behind the board's printed side
        return True
    P = tf.transform_points(T_cam_board, points)
    if np.any(P[:, 2] <= 0.05):
        return True
    uv = P[:, :2] / P[:, 2:] @ cam.K[:2, :2].T + cam.K[:2, 2]
    w, h = cam.size
    return bool(np.any(uv < margin_px) or np.any(uv[:, 0] > w - margin_px) or np.any(uv[:, 1] > h - margin_px))

"""Freedrive: the operator moves the arm by hand (``--freedrive`` / ``plan.mode: freedrive``) and
the session captures every new view the arm is held still at.

A view counts as new when it differs from every capture of the group by at least
:data:`FREEDRIVE_MIN_STEP_DEG` of turn or :data:`FREEDRIVE_MIN_STEP_MM` of travel. On the simulated
rig the operator model's ``hand_guide`` drags the arm through planned views instead of a hand.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.capture import same_pose
from hybrid_handeye.acquire.errors import NotSteady, SessionGaveUp
from hybrid_handeye.acquire.live_estimate import group_title, move_line

if TYPE_CHECKING:
    from hybrid_handeye.acquire.session import Session

FREEDRIVE_MIN_STEP_DEG = 5.0  # freedrive: a new capture needs this much turn ...
FREEDRIVE_MIN_STEP_MM = 20.0  # ... or this much travel from every capture of the group


def near(T1: np.ndarray, T2: np.ndarray) -> bool:
    """Two TCP poses too close for the second to be a new view."""
    return (np.linalg.norm(T1[:3, 3] - T2[:3, 3]) * 1e3 < FREEDRIVE_MIN_STEP_MM
            and np.degrees(tf.rotation_angle(T1[:3, :3] @ T2[:3, :3].T)) < FREEDRIVE_MIN_STEP_DEG)


def freedrive_group(session: Session, gid: int, pos: int, hand=None) -> int:
    """One group in freedrive: the number of complete captures it got (the session's robot,
    capture, writer and operator do the work; ``hand`` iterates the simulated hand's targets)."""
    got = 0
    taken: list[np.ndarray] = []
    session.robot.set_freedrive(True)
    session.progress(f"{group_title(gid, pos, session.n_groups)}: freedrive on. Move the arm by hand to "
                     f"{session.n_moves} different views of the board (turn it at least "
                     f"{FREEDRIVE_MIN_STEP_DEG:.0f} deg between views) and hold it still.")
    try:
        t0 = time.monotonic()
        while got < session.n_moves:
            if time.monotonic() - t0 > session.session_settings.freedrive_timeout_s:
                session.event("skip", gid, "freedrive group timed out")
                break
            st = session.faults.state()
            if any(near(st.T_base_tcp, T) for T in taken):
                target = next(hand, None) if hand is not None else None
                if target is not None:
                    session.operator.hand_guide(target)
                session.sleep(0.05)
                continue
            try:
                cap = session.capture(gid, session.writer.next_sample_index)
            except NotSteady:
                continue  # the operator is still moving the arm
            if any(near(cap.sample.T_base_tcp, T) for T in taken) or not same_pose(
                    cap.sample.T_base_tcp, st.T_base_tcp, session.capture_settings):
                continue
            taken.append(cap.sample.T_base_tcp)
            if cap.any_accepted:
                session.write(cap)
            if cap.complete:
                got += 1
            session.progress(move_line(group_title(gid, pos, session.n_groups), got, session.n_moves, cap,
                                       "" if cap.complete else " -- rejected, take another view"))
    finally:
        session.robot.set_freedrive(False)
    return got


def freedrive_gave_up(failed: int, n_moves: int, timeout_s: float, path) -> SessionGaveUp:
    """The error that ends a freedrive session after ``failed`` incomplete groups in a row."""
    return SessionGaveUp(f"{failed} board poses in a row got fewer than {n_moves} good views in freedrive "
                        f"(session.freedrive_timeout_s = {timeout_s:g} s each). Move the arm by hand to a new view "
                        "of the board and hold it still until it is captured (the simulated robot has no hand to "
                        f"move it: use plan.mode: auto), then --resume {path}.")

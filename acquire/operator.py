"""The human at a real rig: asked to place the board (and to clear faults), then confirms.

Two ways to confirm a board placement (rig file ``plan.board_placement`` is not needed; the
session picks one):

- :class:`PromptOperator` asks on the terminal and waits for Enter;
- :class:`WatchingOperator` asks, then watches a fixed camera and goes on by itself once the
  board has moved (by ``min_move_mm`` / ``min_turn_deg`` from its last placement) and then stayed
  put for ``settle_s``.

The simulated rig has its own operator (``drivers.sim``'s SimOperator) that places the board
without being asked.
"""

from __future__ import annotations

import inspect
import sys
import time
from collections.abc import Callable

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.errors import SessionError


def _read_line(prompt: str, progress: Callable[[str], None]) -> str:
    if not sys.stdin or not sys.stdin.isatty():
        raise SessionError(f"{prompt.strip()} -- but there is no terminal to confirm on (stdin is not "
                           "interactive). Run handeye acquire from a terminal.")
    progress(prompt)
    try:
        return input()
    except EOFError:
        raise SessionError("the terminal closed while waiting for the operator; run handeye acquire from "
                           "an interactive terminal (or --resume the recording).") from None


class PromptOperator:
    """Asks on the terminal; ``read`` (default: ``input`` on a TTY) returns the operator's line."""

    def __init__(self, progress: Callable[[str], None] = print, read: Callable[[str], str] | None = None):
        self.progress = progress
        self.read = read or (lambda prompt: _read_line(prompt, progress))

    def place_board(self, group: int, n_groups: int | None = None, hint: str = "") -> None:
        of = f" of {n_groups}" if n_groups else ""
        text = (f"Board pose {group + 1}{of}: place the board where every camera sees it, at a new position "
                f"and angle{'; ' + hint if hint else ''}. Press Enter when it is still (q + Enter to stop): ")
        if self.read(text).strip().lower() in ("q", "quit", "stop"):
            raise KeyboardInterrupt

    def wait_for_fault_cleared(self, message: str) -> None:
        line = self.read(f"{message}\nClear it on the teach pendant, then press Enter to continue "
                         "(q + Enter to stop): ")
        if line.strip().lower() in ("q", "quit", "stop"):
            raise KeyboardInterrupt


class WatchingOperator(PromptOperator):
    """Notices that the board moved and settled, from ``board_pose()`` (the fixed camera's
    T_cam_board, or None when it does not see the board)."""

    def __init__(self, board_pose: Callable[[], np.ndarray | None], progress: Callable[[str], None] = print,
                 read: Callable[[str], str] | None = None, *, min_move_mm: float = 30.0, min_turn_deg: float = 8.0,
                 still_mm: float = 1.0, still_deg: float = 0.3, settle_s: float = 1.5, timeout_s: float = 600.0,
                 sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic):
        super().__init__(progress, read)
        self.board_pose = board_pose
        self.last: np.ndarray | None = None
        self.min_move_mm, self.min_turn_deg = min_move_mm, min_turn_deg
        self.still_mm, self.still_deg, self.settle_s = still_mm, still_deg, settle_s
        self.timeout_s, self.sleep, self.clock = timeout_s, sleep, clock

    @staticmethod
    def _delta(T1, T2) -> tuple[float, float]:
        return (float(np.linalg.norm(T1[:3, 3] - T2[:3, 3])) * 1e3,
                float(np.degrees(tf.rotation_angle(T1[:3, :3] @ T2[:3, :3].T))))

    def place_board(self, group: int, n_groups: int | None = None, hint: str = "") -> None:
        of = f" of {n_groups}" if n_groups else ""
        self.progress(f"Board pose {group + 1}{of}: move the board to a new position and angle where every camera "
                      f"sees it{'; ' + hint if hint else ''}; the session goes on once it has been still for "
                      f"{self.settle_s:.1f} s.")
        t0 = self.clock()
        ref, since = None, None
        while self.clock() - t0 < self.timeout_s:
            T = self.board_pose()
            now = self.clock()
            moved = T is not None and (self.last is None or max(
                self._delta(T, self.last)[0] / self.min_move_mm, self._delta(T, self.last)[1] / self.min_turn_deg) >= 1)
            if not moved:
                ref, since = None, None
            elif ref is None or any(d > lim for d, lim in zip(self._delta(T, ref), (self.still_mm, self.still_deg))):
                ref, since = T, now
            elif now - since >= self.settle_s:
                self.last = T
                return
            self.sleep(0.1)
        raise SessionError(f"the board did not move to a new still pose within {self.timeout_s:.0f} s; place it "
                           "where the fixed camera sees it and hold it still, or confirm each placement with "
                           "Enter instead (session.watch_board: false in the rig file), then --resume.")


def place_board(operator, group: int, n_groups: int, hint: str, suggestion: np.ndarray | None = None,
                attempt: int = 0) -> None:
    """Ask ``operator`` to place the board for ``group``, with ``n_groups`` and ``hint`` where its
    ``place_board`` takes them (the simulated operator takes the group only, ``suggestion``, the
    suggested T_base_board (acquire/placement.py), which it follows where its constraints allow,
    and ``attempt``, the how-many-th placement of this group: after the first it moves the board)."""
    params = inspect.signature(operator.place_board).parameters
    if "hint" in params or any(p.kind == p.VAR_KEYWORD for p in params.values()):
        operator.place_board(group, n_groups, hint=hint)
        return
    kw = {}
    if "suggestion" in params and suggestion is not None:
        kw["suggestion"] = suggestion
    if "attempt" in params and attempt:
        kw["attempt"] = attempt
    operator.place_board(group, **kw)

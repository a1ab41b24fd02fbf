"""The session's observer interface: what a live view is told while a session runs.

The session calls these methods at fixed points (set-up done, a group begins, a plan is made, a
capture is judged, an event is logged, the live estimate is updated). Every method returns
quickly: an observer that does real work (encoding, sending) hands it to its own thread. An
observer never changes the session: it reads what it is given and keeps its own copies.

:class:`SessionObserver` is the interface with do-nothing defaults, so an observer implements
only what it uses; :class:`Observers` hands each call to several observers and keeps a failing
observer from ending the session (it is reported once through ``progress`` and then left out).
"""

from __future__ import annotations

from collections.abc import Callable


class SessionObserver:
    """Base class of a live view. ``capture`` is an :class:`acquire.capture.Capture` whose views
    still hold their image arrays (the session drops them after writing: keep a reference or a
    copy, never modify them)."""

    def started(self, rig, intrinsics: dict, T_base_tcp_start) -> None:
        """The drivers are connected; ``intrinsics`` is {camera: {size, K, dist}}."""

    def group_started(self, group: int, position: int, n_groups: int, n_moves: int) -> None:
        """Board pose ``position`` of ``n_groups`` (group id ``group``) is being placed."""

    def planned(self, group: int, targets: list) -> None:
        """The arm poses (T_base_tcp, 4x4) planned for ``group``."""

    def captured(self, group: int, index: int, capture) -> None:
        """A capture was judged; ``index`` is -1 for the board placement check at the home pose."""

    def event(self, kind: str, group: int | None, message: str, data: dict) -> None:
        """A session event (skip, retry, fault, note, ...), as written to the recording."""

    def estimated(self, estimates: list, groups_completed: int) -> None:
        """The live calibration (:class:`acquire.live_estimate.PairEstimate` per camera pair)."""

    def progress(self, line: str) -> None:
        """A line the session printed for the operator."""


class Observers(SessionObserver):
    """Hands every call to each of ``observers`` in turn."""

    def __init__(self, observers: list[SessionObserver], report: Callable[[str], None] = print):
        self.observers = list(observers)
        self.report = report

    def _each(self, method: str, *args) -> None:
        for obs in list(self.observers):
            try:
                getattr(obs, method)(*args)
            except Exception as exc:  # a broken view must not end a calibration session
                self.observers.remove(obs)
                self.report(f"live view {type(obs).__name__} stopped after an error in {method}: {exc!r}")

    def started(self, rig, intrinsics, T_base_tcp_start):
        self._each("started", rig, intrinsics, T_base_tcp_start)

    def group_started(self, group, position, n_groups, n_moves):
        self._each("group_started", group, position, n_groups, n_moves)

    def planned(self, group, targets):
        self._each("planned", group, targets)

    def captured(self, group, index, capture):
        self._each("captured", group, index, capture)

    def event(self, kind, group, message, data):
        self._each("event", kind, group, message, data)

    def estimated(self, estimates, groups_completed):
        self._each("estimated", estimates, groups_completed)

    def progress(self, line):
        self._each("progress", line)

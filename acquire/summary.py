"""What a session did: :class:`SessionSummary`, filled in by acquire.session and printed by the
acquire command (its last lines are printed with --quiet too)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hybrid_handeye.acquire.live_estimate import PairEstimate


@dataclass
class SessionSummary:
    path: Path | None
    samples: int = 0  # samples written in this run and before it (resume)
    groups_completed: int = 0
    groups_planned: int = 0
    accepted: dict[str, int] = field(default_factory=dict)  # views accepted per camera
    rejected: dict[str, int] = field(default_factory=dict)
    truth: dict[str, np.ndarray] = field(default_factory=dict)  # sim rigs: T_tcp_<wrist> / T_base_<fixed>
    estimates: list[PairEstimate] = field(default_factory=list)  # the last live calibration
    events: dict[str, int] = field(default_factory=dict)  # count per event kind (fault, retry, skip, ...)
    planned: list[np.ndarray] = field(default_factory=list)  # dry run: the poses that would be visited
    path_rejected: list[str] = field(default_factory=list)  # planned moves the path check refused, and why
    stopped_early: bool = False  # --target-sigma-mm reached
    resumed: bool = False
    target_sigma_mm: float | None = None
    target_sigma_deg: float | None = None
    validation: object | None = None  # calibrate.validation.Validation of the validation moves
    groups_in_file: set[int] = field(default_factory=set)  # every group holding a sample (complete or not)

    def groups_text(self) -> str:
        """``"5 of 5 groups"``, with the incomplete groups the file also holds (handeye inspect lists
        every group that holds a sample)."""
        text = f"{self.groups_completed} of {self.groups_planned} groups"
        extra = len(self.groups_in_file) - self.groups_completed
        if extra > 0:
            text += (f" (the file holds {len(self.groups_in_file)} groups: {extra} more incomplete "
                     f"group{'s' if extra > 1 else ''} with the samples taken before it stopped)")
        return text

    def notes(self) -> list[str]:
        """Why the session ended where it did, for the final lines (--quiet prints them too)."""
        if self.stopped_early:
            return [f"stopped early after {self.groups_completed} of {self.groups_planned} groups: every camera's "
                    f"{self.target_text()}."]
        return []

    def target_text(self) -> str:
        """What reached which target: the translation's and/or the rotation's."""
        parts = []
        if self.target_sigma_mm is not None:
            parts.append(f"1-sigma translation reached the target of {self.target_sigma_mm:g} mm (--target-sigma-mm)")
        if self.target_sigma_deg is not None:
            parts.append(f"1-sigma rotation reached the target of {self.target_sigma_deg:g} deg (--target-sigma-deg)")
        return " and ".join(parts)

"""How the bundle adjustment's solves went, typed: one Levenberg-Marquardt solve
(:class:`SolveInfo`, what ``Problem.solve`` returns) and the rounds together
(:class:`BundleConvergence`, calibration.yaml's ``convergence`` and the report's cost curve)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SolveInfo:
    """One solve: ``iterations`` accepted steps (``cost_history`` holds iterations + 1 costs),
    whether it converged, the RMS reprojection error (px) before and after."""

    iterations: int
    converged: bool
    initial_rms_px: float
    final_rms_px: float
    cost_history: tuple[float, ...]


@dataclass(frozen=True)
class BundleConvergence:
    """The rounds of solve and outlier rejection: their total and per-round iterations, the last
    round's convergence and robust-loss scale, the costs of every round in order, the time taken,
    and per fixed camera the correlation of a corner's residuals over a group's repeated views
    (1: identical frames; the covariance counts those views as the independent information they
    hold)."""

    iterations: int
    rounds: int
    converged: bool
    initial_rms_px: float
    final_rms_px: float
    loss_scale_px: float
    cost_history: tuple[float, ...]
    round_iterations: tuple[int, ...]
    seconds: float
    repeat_correlation: dict[str, float] = field(default_factory=dict)

    @classmethod
    def of(cls, history: tuple[SolveInfo, ...], loss_scales: tuple[float, ...], seconds: float,
           repeat_correlation: dict[str, float]) -> BundleConvergence:
        """From the rounds' solves and the loss scale each ran at."""
        return cls(iterations=int(sum(h.iterations for h in history)), rounds=len(history),
                   converged=bool(history[-1].converged), initial_rms_px=float(history[0].initial_rms_px),
                   final_rms_px=float(history[-1].final_rms_px), loss_scale_px=float(loss_scales[-1]),
                   cost_history=tuple(float(c) for h in history for c in h.cost_history),
                   round_iterations=tuple(int(h.iterations) for h in history), seconds=round(seconds, 4),
                   repeat_correlation={n: round(v, 4) for n, v in repeat_correlation.items()})

    def to_dict(self) -> dict:
        """calibration.yaml's ``convergence`` section."""
        return {"iterations": self.iterations, "rounds": self.rounds, "converged": self.converged,
                "initial_rms_px": self.initial_rms_px, "final_rms_px": self.final_rms_px,
                "loss_scale_px": self.loss_scale_px, "cost_history": list(self.cost_history),
                "round_iterations": list(self.round_iterations), "seconds": self.seconds,
                "repeat_correlation": dict(self.repeat_correlation)}

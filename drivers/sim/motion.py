"""A simulated arm's move: a rest-to-rest trapezoidal profile (:func:`trapezoid`) along joints
sampled on the path before it starts (:class:`Motion`), on a time of its own that the pendant's
speed slider rescales, and the slow-down of a ``stopL`` along the same path."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def trapezoid(distance: float, vmax: float, amax: float):
    """Duration and normalised position s(t) in [0, 1] of a rest-to-rest trapezoidal profile."""
    if distance <= 0:
        return 0.0, lambda t: 1.0
    if distance <= vmax * vmax / amax:  # triangular: never reaches vmax
        ta = np.sqrt(distance / amax)
        vpeak, tc = amax * ta, 0.0
    else:
        ta = vmax / amax
        vpeak, tc = vmax, distance / vmax - vmax / amax
    total = 2 * ta + tc

    def s(t: float) -> float:
        if t <= 0:
            return 0.0
        if t >= total:
            return 1.0
        if t < ta:
            d = 0.5 * amax * t * t
        elif t < ta + tc:
            d = 0.5 * amax * ta * ta + vpeak * (t - ta)
        else:
            r = total - t
            d = distance - 0.5 * amax * r * r
        return min(1.0, max(0.0, d / distance))

    return total, s


@dataclass
class Motion:
    """A move along sampled joints: its profile s(tau) over the move's own time tau, which runs at
    ``rate`` simulated seconds per second from ``tau0`` at ``t0`` (the speed slider rescales it)."""

    t0: float
    duration: float  # in the move's own time
    profile: object  # s(tau)
    s_samples: np.ndarray  # (n,)
    q_samples: np.ndarray  # (n, 6)
    scale: float = 1.0  # the path's length in the unit its speed limit is in (m, or rad for a turn)
    rate: float = 1.0
    tau0: float = 0.0

    def tau(self, t: float) -> float:
        return self.tau0 + self.rate * (t - self.t0)

    @property
    def end(self) -> float:
        """The simulated time the move ends."""
        return self.t0 + (self.duration - self.tau0) / self.rate

    def rescale(self, t: float, rate: float) -> None:
        self.tau0, self.t0, self.rate = self.tau(t), t, rate

    def s_at(self, t: float) -> float:
        return float(self.profile(min(self.tau(t), self.duration)))

    def joints_at(self, t: float) -> np.ndarray:
        s = self.s_at(t)
        return np.array([np.interp(s, self.s_samples, self.q_samples[:, j]) for j in range(6)])

    def stopping(self, t: float, deceleration: float) -> Motion | None:
        """The same path from ``t`` on, slowing down at ``deceleration`` (m/s^2, or rad/s^2 for a
        turn) to a stop; None when the arm is not moving along it."""
        s0, h = self.s_at(t), 1e-3
        ds = (self.s_at(t + h) - self.s_at(max(self.t0, t - h))) / (t + h - max(self.t0, t - h))
        if ds <= 0 or deceleration <= 0:
            return None
        a_s = deceleration / self.scale
        t_stop = ds / a_s
        s_end = min(1.0, s0 + 0.5 * ds * t_stop)

        def profile(u: float) -> float:
            return s_end if u >= t_stop else min(1.0, s0 + ds * u - 0.5 * a_s * u * u)

        return Motion(t, t_stop, profile, self.s_samples, self.q_samples, self.scale)

"""The vibration-free target r: the static body position F_d / K_B through a critically
damped second-order filter (no overshoot, no ringing).

Its solution with the demand held is closed-form, so the controller can evaluate r at
any instant (t_k, t_{k+1}) from the last demand sample without stepping a grid, and the
metric of the offline study uses the very same object.
"""
from __future__ import annotations

import math


class ReferenceModel:
    def __init__(self, k_b: float, frequency: float):
        self.k_b = k_b
        self.w = 2 * math.pi * frequency
        self.t: float | None = None
        self.r = 0.0
        self.dr = 0.0
        self.target = 0.0

    def reset(self, t: float, force: float) -> None:
        """At rest on the static position for `force`."""
        self.t = t
        self.target = force / self.k_b
        self.r, self.dr = self.target, 0.0

    def _propagate(self, t: float) -> tuple[float, float]:
        if self.t is None:  # no demand seen yet: the target is the rest position of zero force
            return self.r, self.dr
        tau = t - self.t
        if tau <= 0:
            return self.r, self.dr
        e0 = self.r - self.target
        c2 = self.dr + self.w * e0
        decay = math.exp(-self.w * tau)
        return self.target + (e0 + c2 * tau) * decay, (c2 - self.w * (e0 + c2 * tau)) * decay

    def demand(self, t: float, force: float) -> None:
        """The demand changes at t: run the filter up to t on the old one, then switch."""
        if self.t is None:
            self.reset(t, force)
            return
        self.r, self.dr = self._propagate(t)
        self.t = max(t, self.t)
        self.target = force / self.k_b

    def at(self, t: float) -> float:
        """r(t) with the present demand held from its sample on."""
        return self._propagate(t)[0]

    def state(self, t: float) -> tuple[float, float]:
        """(r, dr/dt) at t, likewise."""
        return self._propagate(t)

"""Switched Kalman filter on the absolute plant state, fed by body-encoder samples.

The predictor needs the true state including the gear play d = X_E - x_G, which the
SDC's own deviation estimate does not carry; so this filter runs the full switched model
(region from the estimated d at each step, backlash offset as a known input) at the
encoder rate. Discretisations are exact and cached per (mode, interval), so the hot path
does no matrix exponential once the encoder rate is steady.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .model import XB, XE, XG, VB, N_STATES, PlantParams, backlash_offset, equilibrium, input_matrix, noise_matrix, region, system_matrix, zoh
from .sdc import NoiseModel, noise_integral

# Intervals are rounded to this before the cache lookup: bus timestamps jitter by microseconds.
_DT_QUANTUM = 1e-5
# Only sample-like intervals are cached; the length of an outage is a one-off, and caching each
# one grew the service by ~0.5 MB in a 10-minute soak of repeated runs.
_CACHE_UP_TO = 1000  # quanta (10 ms)
# Initial uncertainty: positions to a few backlash widths, velocities to a few cm/s.
_P0 = np.diag([1e-8, 1e-5, 1e-5, 1e-4, 1e-3, 1e-3])


class SwitchedKalman:
    """The filter's step is written out for what this model is: six states and one
    measurement that reads one state (H = e_XB). The innovation is then a scalar and the gain
    a column of P over it; the covariance update keeps the Joseph form, whose products with
    (I - k h) become two rank-one corrections. The plain P - k p^T drifted from it by up to 1 %
    of the filter's own deviation in the directions the body barely sees (the engine side in
    the play). filterpy's KalmanFilter computes the same (tests/test_estimator.py holds them
    equal over random models and steps), through general matrices, a 1x1 inverse and
    per-step copies: the cost of it is in docs/results.md, "Simulation speed"."""

    def __init__(self, p: PlantParams, noise: NoiseModel):
        self.p = p
        self.noise = noise
        self._b = input_matrix(p)
        self._offset = {reg: backlash_offset(p, reg) for reg in (-1, 0, 1)}
        self._a = {sw: system_matrix(p, sw) for sw in (0, 1)}
        self._g = noise_matrix(p)
        self._discrete = lru_cache(maxsize=512)(self._discretise)
        self._r = float(noise.encoder)
        self.x = np.zeros(N_STATES)
        # ((quanta, region, force), Gamma [u, OKG]) of the last step
        self._input: tuple[tuple, np.ndarray | None] = ((), None)
        self.P = _P0.copy()
        self.t: float | None = None

    def _discretise(self, sw: int, n_quanta: int):
        dt = n_quanta * _DT_QUANTUM
        phi, gam = zoh(self._a[sw], self._b, dt)
        q = noise_integral(self._a[sw], self._g, self.noise.intensity, dt)
        # Gamma [u, OKG] as the force's column times u plus the backlash's input of each region
        play = {reg: gam[:, 1] * self._offset[reg] for reg in ((-1, 1) if sw else (0,))}
        return phi, np.ascontiguousarray(phi.T), np.ascontiguousarray(gam[:, 0]), play, q

    @property
    def initialised(self) -> bool:
        return self.t is not None

    def reset(self, t: float, x_b: float) -> None:
        """Start from the static state that holds the body where it is measured: the body
        spring carries the whole force at rest, so F = K_B X_B (and its sign says on which
        side of the backlash the gear rests)."""
        self.x = equilibrium(self.p, self.p.K_B * x_b)
        self.P = _P0.copy()
        self.t = t

    def resume(self, t: float, x_b: float, u: float) -> None:
        """After a dropout short enough for the model to carry the state across it: propagate
        through the gap with the applied force, then start the covariance afresh, so the
        filter re-converges quickly from the model's best guess instead of a static one."""
        self._predict(t, u)
        self.P = _P0.copy()
        self._update(x_b)
        self.t = t

    def step(self, t: float, x_b: float, u: float) -> None:
        """Propagate to t with the applied force u held, then correct with the sample."""
        self._predict(t, u)
        self._update(x_b)
        self.t = t

    def _predict(self, t: float, u: float) -> None:
        n = round((t - self.t) / _DT_QUANTUM)
        if n > 0:
            x = self.x
            reg = region(x[XE] - x[XG], self.p.delta)
            sw = int(reg != 0)
            phi, phi_t, g_u, play, q = self._discrete(sw, n) if n <= _CACHE_UP_TO else self._discretise(sw, n)
            if (n, reg, u) != self._input[0]:  # the force is held for a crank period or so
                self._input = ((n, reg, u), g_u * u + play[reg])
            self.x = phi.dot(x) + self._input[1]
            self.P = phi.dot(self.P).dot(phi_t) + q

    def _update(self, x_b: float) -> None:
        p = self.P
        k = p[:, XB] / (p[XB, XB] + self._r)
        self.x = self.x + k * (x_b - self.x[XB])
        # Joseph: (I - k h) P (I - k h)^T + r k k^T, with h = e_XB
        kc = k[:, None]
        a = p - kc * p[XB]
        self.P = a - (a[:, XB:XB + 1] - self._r * kc) * k

    @property
    def body_speed(self) -> float:
        return float(self.x[VB])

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
from filterpy.kalman import KalmanFilter

from .model import OUTPUT, XE, XG, VB, N_STATES, PlantParams, backlash_offset, equilibrium, input_matrix, noise_matrix, region, system_matrix, zoh
from .sdc import NoiseModel, noise_integral

# Intervals are rounded to this before the cache lookup: bus timestamps jitter by microseconds.
_DT_QUANTUM = 1e-5
# Only sample-like intervals are cached; the length of an outage is a one-off, and caching each
# one grew the service by ~0.5 MB in a 10-minute soak of repeated runs.
_CACHE_UP_TO = 1000  # quanta (10 ms)
# Initial uncertainty: positions to a few backlash widths, velocities to a few cm/s.
_P0 = np.diag([1e-8, 1e-5, 1e-5, 1e-4, 1e-3, 1e-3])


class SwitchedKalman:
    def __init__(self, p: PlantParams, noise: NoiseModel):
        self.p = p
        self.noise = noise
        self._b = input_matrix(p)
        self._offset = {reg: backlash_offset(p, reg) for reg in (-1, 0, 1)}
        self._a = {sw: system_matrix(p, sw) for sw in (0, 1)}
        self._g = noise_matrix(p)
        self._discrete = lru_cache(maxsize=512)(self._discretise)
        self.kf = KalmanFilter(dim_x=N_STATES, dim_z=1, dim_u=2)
        self.kf.H = OUTPUT.copy()
        self.kf.R = np.array([[noise.encoder]])
        # one measurement: the innovation covariance is 1x1 and its inverse a reciprocal
        # (filterpy's documented hook; linalg.inv costs a third of the update here)
        self.kf.inv = np.reciprocal
        self.t: float | None = None

    def _discretise(self, sw: int, n_quanta: int):
        dt = n_quanta * _DT_QUANTUM
        phi, gam = zoh(self._a[sw], self._b, dt)
        q = noise_integral(self._a[sw], self._g, self.noise.intensity, dt)
        return phi, gam, q

    @property
    def initialised(self) -> bool:
        return self.t is not None

    def reset(self, t: float, x_b: float) -> None:
        """Start from the static state that holds the body where it is measured: the body
        spring carries the whole force at rest, so F = K_B X_B (and its sign says on which
        side of the backlash the gear rests)."""
        x0 = equilibrium(self.p, self.p.K_B * x_b)
        self.kf.x = x0
        self.kf.P = _P0.copy()
        self.t = t

    def resume(self, t: float, x_b: float, u: float) -> None:
        """After a dropout short enough for the model to carry the state across it: propagate
        through the gap with the applied force, then start the covariance afresh, so the
        filter re-converges quickly from the model's best guess instead of a static one."""
        self._predict(t, u)
        self.kf.P = _P0.copy()
        self.kf.update(np.array([x_b]))
        self.t = t

    def step(self, t: float, x_b: float, u: float) -> None:
        """Propagate to t with the applied force u held, then correct with the sample."""
        self._predict(t, u)
        self.kf.update(np.array([x_b]))
        self.t = t

    def _predict(self, t: float, u: float) -> None:
        n = int(round((t - self.t) / _DT_QUANTUM))
        if n > 0:
            x = self.kf.x
            reg = region(x[XE] - x[XG], self.p.delta)
            sw = int(reg != 0)
            phi, gam, q = self._discrete(sw, n) if n <= _CACHE_UP_TO else self._discretise(sw, n)
            self.kf.predict(u=np.array([u, self._offset[reg]]), B=gam, F=phi, Q=q)

    @property
    def x(self) -> np.ndarray:
        return self.kf.x

    @property
    def body_speed(self) -> float:
        return float(self.kf.x[VB])

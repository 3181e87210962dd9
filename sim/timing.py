"""Crank-event instants of the fluctuation cases (docs/parameters.md, "Fluctuation cases"): when the actuator may update.

Cases 1-4 are the paper's; 5-7 are harsher than the paper's (issue 5): a wider interval
range, a misfire at the tip-in, and an engine-speed step. Cases 3, 4, 5 and 6 are seeded
generators, so a comparison of methods on the same seed is paired.
Each event also carries what an engine ECU would put in its CrankTrigger: the engine speed
measured over the last interval (two firing events per revolution) and the crank angle.
"""
from __future__ import annotations

import math

import numpy as np

T_MIN, T_MAX = 0.028, 0.050
WIDE_MIN, WIDE_MAX = 0.020, 0.060  # case 5
TIP_IN = 2.0  # s: where cases 6 and 7 put their disturbance (the scenario's tip-in)
EVENTS_PER_REV = 2  # four-stroke, four cylinders: a firing event every 180 deg
CASES = (1, 2, 3, 4, 5, 6, 7)


def _accumulate(duration: float, interval) -> np.ndarray:
    t, out = 0.0, []
    n = 0
    while t < duration:
        out.append(t)
        t += interval(t, n)
        n += 1
    return np.array(out)


def crank_events(case: int, duration: float, seed: int = 0) -> np.ndarray:
    """Instants (s) from 0 of the actuator's update opportunities."""
    if case == 1:
        return _accumulate(duration, lambda t, n: 0.039 + 0.011 * math.sin(2 * math.pi * t / 1.7))
    if case == 2:
        return _accumulate(duration, lambda t, n: T_MAX - (T_MAX - T_MIN) * min(t / duration, 1.0))
    rng = np.random.default_rng(seed)
    if case == 3:
        return _accumulate(duration, lambda t, n: rng.uniform(T_MIN, T_MAX))
    if case == 4:
        state = {"T": rng.uniform(T_MIN, T_MAX)}

        def walk(t, n):
            if n:
                x = state["T"] + rng.normal(0.0, 0.003)
                while not T_MIN <= x <= T_MAX:  # reflect at the bounds
                    x = 2 * T_MIN - x if x < T_MIN else 2 * T_MAX - x
                state["T"] = x
            return state["T"]

        return _accumulate(duration, walk)
    if case == 5:
        return _accumulate(duration, lambda t, n: rng.uniform(WIDE_MIN, WIDE_MAX))
    if case == 6:  # one update skipped right after the tip-in: a single interval of twice the normal
        events = crank_events(3, duration, seed)
        return np.delete(events, int(np.searchsorted(events, TIP_IN, side="right")))
    if case == 7:  # the engine speed steps at the tip-in
        return _accumulate(duration, lambda t, n: T_MAX if t < TIP_IN else T_MIN)
    raise ValueError(f"unknown fluctuation case {case}; one of {CASES}")


def engine_speed_rpm(interval: float) -> float:
    return 60.0 / (EVENTS_PER_REV * interval)


def engine_speeds(events: np.ndarray) -> np.ndarray:
    """The engine speed (rpm) the ECU reports at each event: measured over the interval that has
    just ended, as an ECU can, never over the one to come (that would hand timing-aware
    compensation the future). The first event reports the first interval: the engine was
    turning before t = 0."""
    intervals = np.diff(events)
    if intervals.size == 0:
        return np.full(len(events), engine_speed_rpm(0.5 * (T_MIN + T_MAX)))
    return np.minimum(engine_speed_rpm(np.concatenate([intervals[:1], intervals])), 10000.0)


def crank_angles(events: np.ndarray) -> np.ndarray:
    """Crank angle (deg, mod 720) at each event: 360 / EVENTS_PER_REV per event."""
    return (np.arange(len(events)) * (360.0 / EVENTS_PER_REV)) % 720.0

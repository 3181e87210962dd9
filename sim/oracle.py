"""`oracle_hold`: timing_aware told the true hold of every command, a reference for the study.

No controller can know, when it computes a command, whether the updates after it will be
missed. This one is told (the fault plan is drawn before the run): for each update, the time
from its latch to the next update the actuator really latches, cut at the actuator's
command_timeout (after which the force is gone anyway). It applies the H2-optimal held-input
gain for exactly that hold (sdc.held_input_gain), solved on demand, and runs without the
supervisor, whose rules would only second-guess what it knows.

So it answers one question: what perfect knowledge of the holds is worth to this family of
laws under a timing fault. Fault-free it is the value of a perfect hold prediction. It is
not a bound on every controller: the per-hold gain is optimal for the H2 cost, not for
||e||_2, and it plans each hold as if every later one were the same.
"""
from __future__ import annotations

import functools

import numpy as np

from ptdamp.service.control import strategies
from ptdamp.service.control.model import PlantParams
from ptdamp.service.control.sdc import H2Weights, held_input_gain

from .physics import DT

ORACLE = "oracle_hold"
# holds are rounded to this before a gain is solved for them (and cached)
HOLD_QUANTUM = 1e-4  # s


@functools.lru_cache(maxsize=4096)
def _exact_gain(p: PlantParams, weights: H2Weights, quanta: int) -> np.ndarray:
    return held_input_gain(p, weights, quanta * HOLD_QUANTUM)[2][0]


class ExactGains:
    """HoldGainTable's interface with no table: the gain for the hold as given. The spread and
    the missed share it is handed mean nothing to a law that knows the hold."""

    def __init__(self, p: PlantParams, weights: H2Weights):
        self.p, self.weights = p, weights

    def gain(self, hold: float, spread: float = 0.0, missed: float = 0.0) -> np.ndarray:
        return _exact_gain(self.p, self.weights, max(int(round(hold / HOLD_QUANTUM)), 1))


class TrueHoldLaw(strategies.HeldStateFeedback):
    """timing_aware's held state feedback on the hold it is told for each latch instant."""

    def __init__(self, plant: PlantParams, settings, holds: dict[int, float]):
        super().__init__(plant, settings)
        self.law.table = ExactGains(plant, settings.weights)
        self.holds = holds  # planned latch instant (physics.DT steps) -> its true hold (s)

    def command(self, at: strategies.AtUpdate) -> float:
        return super().command(at._replace(hold=self.holds.get(int(round(at.t / DT)), at.hold)))


def true_holds(latches: list[tuple[int, int | None]], command_timeout: float) -> dict[int, float]:
    """(planned, real) latch instants of each update in DT steps, real None where the actuator
    missed it -> for each planned instant, the time from its real latch to the next real one,
    at most `command_timeout`. Missed updates and the last latched one are not in it (the law
    then uses its own prediction: a missed command has no effect)."""
    holds, following = {}, None
    for planned, real in reversed(latches):
        if real is None:
            continue
        if following is not None:
            holds[planned] = min((following - real) * DT, command_timeout)
        following = real
    return holds

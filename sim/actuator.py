"""Timing faults of the actuator, seeded: which updates are missed and which latch late.

One model, shared by the offline loop (closed_loop.simulate) and the virtual rig on the bus
(rig.VirtualRig), so a fault case measured offline is the fault case played over the bus
(docs/parameters.md, "Timing faults"). The fault sits between the service's answer and the
engine: the command is lost or held up on the way, so the service cannot see it in its own
answer time; only the actuator's report (the ActuatorFeedback frame) tells it.

- miss10, miss30: each update is missed with probability 0.1 or 0.3; the force is held;
- burst: runs of 3 to 5 missed updates in a row, a run starting at an update with probability
  BURST_START (about 17 % of updates missed in all);
- late30: each update latches late with probability 0.3, at a uniform instant between the
  latch delay and the end of the latch window.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptdamp.service.config import ACTUATOR_FAULTS as FAULTS
BURST_START = 0.05
BURST_LENGTHS = (3, 5)
LATE_SHARE = 0.3


@dataclass(frozen=True)
class Fate:
    missed: bool
    delay: float  # s from the trigger to the latch (the latch delay when on time)

    def late(self, latch_delay: float) -> bool:
        return not self.missed and self.delay > latch_delay + 1e-9


class FaultPlan:
    """The fate of every update of a run, drawn once from `seed`."""

    def __init__(self, fault: str, n_updates: int, seed: int, latch_delay: float, latch_window: float):
        if fault not in FAULTS:
            raise ValueError(f"unknown timing fault {fault!r}; one of {', '.join(FAULTS)}")
        rng = np.random.default_rng([seed, FAULTS.index(fault)])
        self.latch_delay = latch_delay
        missed = np.zeros(n_updates, dtype=bool)
        delay = np.full(n_updates, latch_delay)
        if fault in ("miss10", "miss30"):
            missed = rng.random(n_updates) < (0.1 if fault == "miss10" else 0.3)
        elif fault == "burst":
            starts, lengths = rng.random(n_updates), rng.integers(BURST_LENGTHS[0], BURST_LENGTHS[1] + 1, n_updates)
            n = 0
            while n < n_updates:
                if starts[n] < BURST_START:
                    missed[n:n + lengths[n]] = True
                    n += lengths[n]
                n += 1  # a burst is followed by at least one good update
        elif fault == "late30":
            late = rng.random(n_updates) < LATE_SHARE
            delay[late] = rng.uniform(latch_delay, latch_window, int(late.sum()))
        self.missed, self.delay = missed, delay

    def fate(self, n: int) -> Fate:
        """Update n (counted from 0); one past the plan's end is on time."""
        if n >= len(self.missed):
            return Fate(False, self.latch_delay)
        return Fate(bool(self.missed[n]), float(self.delay[n]))

"""The forces the actuator held, each from the instant it latched it.

The estimator, the predictor and timing_aware's latch-instant prediction all integrate the
model under these forces, so they must be the forces really applied, not the ones commanded:
a command the actuator missed leaves the previous force in place, one latched late starts
later (docs/control.md, "Supervisor"). Entries start as the controller's own commands and are
corrected by what the actuator reports, or by what the controller infers from its own answer
time when there is no report.
"""
from __future__ import annotations

from bisect import bisect_left, bisect_right
from enum import IntEnum


class Latch(IntEnum):
    """How the actuator took one update (ActuatorFeedback's Latch, docs/bus.md)."""
    ON_TIME = 0
    LATE = 1  # latched after the latch delay, inside the window
    MISSED = 2  # not latched: the force before it held on


class Latches:
    def __init__(self, t: list[float] | None = None, u: list[float] | None = None):
        self.t = list(t or [])  # latch instants, ascending
        self.u = list(u or [])  # the force held from each

    def copy(self) -> "Latches":
        return Latches(self.t, self.u)

    def add(self, t: float, u: float) -> None:
        self.t.append(t)
        self.u.append(u)

    def at(self, t: float) -> float | None:
        """The force held at t; None before the first latch known."""
        i = bisect_right(self.t, t)
        return self.u[i - 1] if i else None

    def after(self, t: float) -> tuple[list[float], list[float]]:
        """The latches after t, instants and forces."""
        i = bisect_right(self.t, t)
        return self.t[i:], self.u[i:]

    def forget_before(self, t: float) -> None:
        """Drop what no query at or after t needs. One entry more than the force held at t is
        kept: a report that the latest command was missed puts the one before back in force."""
        i = bisect_right(self.t, t)
        if i > 2:
            del self.t[: i - 2], self.u[: i - 2]

    def _find(self, planned: float) -> int | None:
        i = bisect_left(self.t, planned)
        return i if i < len(self.t) and self.t[i] == planned else None

    def latched(self, planned: float, t: float, u: float | None = None) -> bool:
        """The command planned for `planned` was latched at t with force u (reported), or its
        own (inferred). False if that command is no longer known (forgotten, or corrected)."""
        i = self._find(planned)
        if i is None:
            return False
        u = self.u[i] if u is None else u
        del self.t[i], self.u[i]
        j = bisect_right(self.t, t)
        self.t.insert(j, t)
        self.u.insert(j, u)
        return True

    def before(self, planned: float) -> float | None:
        """The force held just before the latch planned for `planned`; None if not known."""
        i = bisect_left(self.t, planned)
        return self.u[i - 1] if i else None

    def missed(self, planned: float, held: float) -> bool:
        """The command planned for `planned` never reached the actuator: from then on it held
        `held`. False if that command is no longer known."""
        i = self._find(planned)
        if i is None:
            return False
        self.u[i] = held
        return True

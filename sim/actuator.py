"""The rig's actuator, one state machine for the offline loop (closed_loop.simulate) and the
virtual rig on the bus (rig.VirtualRig), and the timing faults it plays, seeded.

The rules (docs/bus.md, "Latch delay and latch window") live here once, so that a fault case
measured offline is the fault case played over the bus. The machine keeps no clock and touches
no bus: its driver tells it each trigger, each command and each latch instant of the schedule
(physics.schedule), and lets time pass; it answers with what it latched and what it reports.

The faults sit between the service's answer and the engine: the command is lost or held up on
the way, so the service cannot see it in its own answer time; only the actuator's report (the
ActuatorFeedback frame) tells it.

- miss10, miss30: each update is missed with probability 0.1 or 0.3; the force is held;
- burst: runs of 3 to 5 missed updates in a row, a run starting at an update with probability
  BURST_START (about 17 % of updates missed in all);
- late30: each update latches late with probability 0.3, at a uniform instant between the
  latch delay and the end of the latch window.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ptdamp.service.config import ACTUATOR_FAULTS as FAULTS
from ptdamp.service.config import ActuatorSpec
from ptdamp.service.control.latches import Latch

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


@dataclass(frozen=True)
class Report:
    """The actuator's report of one update, what its ActuatorFeedback frame carries."""
    t: float  # when it is sent: at the latch, or when the window of a missed update closes
    event: int  # the Event of the update's trigger
    latch: Latch
    u: float  # the latched force, or after a miss the force in place at its latch instant
    held_for: float  # how long the force before it was held: from the previous latch to t
    injected: bool  # the fault plan's doing (a missed or a late fate), not the service's

    @property
    def changes_force(self) -> bool:
        return self.latch != Latch.MISSED


@dataclass(frozen=True)
class LetGo:
    """No latch for longer than command_timeout: the force falls to zero at t, unreported."""
    t: float
    u = 0.0
    changes_force = True


@dataclass
class Tally:
    """The counts a rig report and a study row give."""
    updates: int = 0  # latched, on time or late
    late: int = 0
    missed: int = 0  # counted once decided: a missed fate at its latch instant, else when its window closes
    injected_missed: int = 0
    injected_late: int = 0
    let_go: int = 0


@dataclass
class _Update:
    n: int
    sent: float  # its trigger's instant, on the clock commands arrive on
    fate: Fate
    answered: bool = False
    u: float | None = None  # the answer on its way to the engine (None: none yet, or lost)
    due: float | None = None  # a late fate's answer is held back till then
    planned: float | None = None  # its latch instant, once come
    held: float | None = None  # the force in place at its latch instant
    missed: bool = False  # decided: it will not be latched

    @property
    def event(self) -> int:
        return self.n % 256

    def ripe(self, now: float) -> bool:
        """A late fate's answer is let through at its instant, and never before its latch
        instant has come: on the grid the two may be one step."""
        return self.due is not None and self.due <= now and self.planned is not None


class Actuator:
    """Latches each update's command, holds it, lets go after command_timeout, and reports.

    Two clocks: instants of triggers, commands and `now` are those commands are judged on (the
    bus's stamps on the rig, "as a log shows it"); `at` is when the actuator acts (the rig's
    plant grid, where HeldFor and the let-go are measured). A real-time driver gives `at`, the
    instant its loop came round, and everything that fell due by then happens then. Without
    `at` (offline, one clock) each thing happens at the very instant it fell due. `grid`, when
    given, puts every duration on the caller's integer steps of that many seconds, the grid of
    physics.schedule, so that offline every instant is a whole step.
    """

    def __init__(self, spec: ActuatorSpec, n_updates: int, seed: int, u0: float, grid: float | None = None):
        self.plan = FaultPlan(spec.faults, n_updates, seed, spec.latch_delay, spec.latch_window)
        self._steps = (lambda s: int(round(s / grid))) if grid else (lambda s: s)
        self._delay, self._window = self._steps(spec.latch_delay), self._steps(spec.latch_window)
        self._timeout = self._steps(spec.command_timeout)
        self.u = u0  # the force it holds
        self.last_latch = 0  # on the actuator's clock; HeldFor counts from the start before the first
        self.tally = Tally()
        self.missed_at: list[float] = []  # the latch instants of the updates it missed (sim/miss_estimate.py)
        self._open: dict[int, _Update] = {}  # by n, in trigger order
        self._latching: deque[int] = deque()  # updates whose latch instant has not come

    def trigger(self, n: int, t: float) -> None:
        """Update n (the plan's, counted from 0) opens with its crank trigger at t."""
        self._open[n] = _Update(n, t, self.plan.fate(n))
        self._latching.append(n)

    def _waiting(self, event: int | None) -> _Update | None:
        """The open update a command answers: the one it echoes, or for a command that echoes
        none (TSC1) the newest; None if no open update waits for that answer."""
        waiting = [upd for upd in self._open.values() if not upd.answered]
        if event is None:
            return waiting[-1] if waiting else None
        return next((upd for upd in waiting if upd.event == event), None)

    def answering(self, event: int | None) -> int | None:
        """The event of the update a command echoing `event` would answer (see _waiting)."""
        upd = self._waiting(event)
        return None if upd is None else upd.event

    def command(self, event: int | None, u: float, t: float, at: float | None = None) -> list[Report]:
        """A command of force u arrived at t: latched now if its latch instant has passed,
        missed if later than the window, lost or held back as the plan says."""
        upd = self._waiting(event)
        if upd is None:
            return []
        upd.answered = True
        now = t if at is None else at
        after = t - upd.sent
        if after > self._window:
            return [self._miss(upd, now)]
        if upd.fate.missed:  # lost between the service and the engine: missed when the window closes
            return []
        upd.u = u
        if upd.fate.late(self.plan.latch_delay):  # latched at its delay, or on arrival if later
            upd.due = max(t, upd.sent + self._steps(upd.fate.delay))
            return [self._latch(upd, now, Latch.LATE)] if upd.ripe(t) else []
        if after > self._delay:
            return [self._latch(upd, now, Latch.LATE)]
        return [self._latch(upd, now, Latch.ON_TIME)] if upd.planned is not None else []

    def latch_instant(self, t: float) -> list[Report]:
        """The latch instant of the oldest update whose instant had not come is t: its answer, in
        by then, is latched; its missed fate is decided."""
        upd = self._open.get(self._latching.popleft())
        if upd is None:  # latched on arrival already, or missed by a late answer
            return []
        upd.planned, upd.held = t, self.u
        if upd.fate.missed:
            self._decide_missed(upd)
            return []
        if upd.u is not None and upd.due is None:
            return [self._latch(upd, t, Latch.ON_TIME)]
        return []

    def advance(self, now: float, at: float | None = None) -> list[LetGo | Report]:
        """Time has come to `now`: the answers held back till then are latched, the windows
        closed by then report their misses, and the force is let go after command_timeout."""
        out: list[LetGo | Report] = []
        if self._open:
            due = sorted((u for u in self._open.values() if u.ripe(now)), key=lambda u: u.due)
            out += [self._latch(u, u.due if at is None else at, Latch.LATE) for u in due]
            closed = [u for u in self._open.values() if u.u is None and u.sent + self._window <= now]
            out += [self._miss(u, u.sent + self._window if at is None else at) for u in closed]
        if (now if at is None else at) > self.last_latch + self._timeout and self.u != 0.0:
            self.u = 0.0
            self.tally.let_go += 1
            out.append(LetGo(self.last_latch + self._timeout if at is None else at))
        return out

    def off(self) -> None:
        """The controller signed off: the force goes to zero at once."""
        self.u = 0.0

    def _latch(self, upd: _Update, t: float, latch: Latch) -> Report:
        del self._open[upd.n]
        self.u = upd.u
        held, self.last_latch = t - self.last_latch, t
        injected = upd.fate.late(self.plan.latch_delay)
        self.tally.updates += 1
        self.tally.late += latch == Latch.LATE
        self.tally.injected_late += latch == Latch.LATE and injected
        return Report(t, upd.event, latch, upd.u, held, injected)

    def _decide_missed(self, upd: _Update) -> None:
        upd.missed = True
        self.tally.missed += 1
        self.tally.injected_missed += upd.fate.missed
        if upd.planned is not None:
            self.missed_at.append(upd.planned)

    def _miss(self, upd: _Update, t: float) -> Report:
        """The update is missed, its report sent at t: the force in place at its latch
        instant (now, if that has not come) held on."""
        del self._open[upd.n]
        if not upd.missed:
            self._decide_missed(upd)
        u = self.u if upd.held is None else upd.held
        return Report(t, upd.event, Latch.MISSED, u, t - self.last_latch, upd.fate.missed)

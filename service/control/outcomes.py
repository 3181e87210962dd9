"""What became of each command the controller sent: the actuator's report of it, or, while
the actuator sends none, what the controller can tell from its own answer time.

Both correct the forces the estimator and the predictor integrate (latches.py): a missed
update leaves the force before it in place, a late one starts later. The verdicts are also
the supervisor's timing evidence, which the controller hands on (docs/control.md,
"Supervisor").
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .latches import Latch, Latches

# Without an actuator report for this long the controller judges its updates by its own answer
# time against the latch window (an engine ECU that sends no ActuatorFeedback)
FEEDBACK_SILENT = 0.5  # s


@dataclass(frozen=True)
class Verdict:
    planned: float  # the update's planned latch instant
    missed: bool
    late: bool


@dataclass
class Outcomes:
    latches: Latches = field(default_factory=Latches)  # the forces the actuator held
    events: dict[int, float] = field(default_factory=dict)  # trigger Event -> its planned latch instant
    feedback_t: float | None = None  # the last actuator report

    def copy(self) -> "Outcomes":
        return Outcomes(self.latches.copy(), dict(self.events), self.feedback_t)

    def sent(self, t: float, u: float, event: int | None) -> None:
        """A command of force u, planned to latch at t, for the trigger `event`."""
        self.latches.add(t, u)
        if event is not None:
            self.events[event] = t

    def answered(self, event: int, t_trigger: float, t_sent: float, latch_window: float) -> Verdict | None:
        """The answer to the trigger received at t_trigger went out at t_sent. While reports come,
        or for an unknown event, there is nothing to infer (None). Otherwise an answer past the
        latch window missed its update (the caller puts the force before it back, `missed`), and
        one past the latch instant was latched on arrival."""
        planned = self.events.get(event)
        silent = self.feedback_t is None or t_sent - self.feedback_t > FEEDBACK_SILENT
        if planned is None or not silent:
            return None
        if t_sent - t_trigger > latch_window:
            return Verdict(planned, missed=True, late=False)
        late = t_sent > planned
        if late:
            self.latches.latched(planned, t_sent)
        return Verdict(planned, missed=False, late=late)

    def reported(self, t: float, event: int, u: float, latch: Latch) -> float | None:
        """The actuator's report at t of the update of trigger `event`: it applies u, and latched
        that update on time, late (at t) or missed it (holding u: the caller puts that force
        back, `missed`). The update's planned latch instant; None for an event not known."""
        self.feedback_t = t
        planned = self.events.get(event)
        if planned is not None and latch != Latch.MISSED:
            self.latches.latched(planned, t if latch == Latch.LATE else planned, u)
        return planned

    def missed(self, planned: float, held: float | None, demand: float) -> float | None:
        """The update planned for `planned` did not happen: from then on the actuator held `held`
        (inferred where None: the force before it, or the demand before the first command). The
        force now held, if it was the latest command: the next one is slew-limited against it."""
        latches = self.latches
        if held is None:
            held = latches.before(planned)
            held = demand if held is None else held
        latest = bool(latches.t) and latches.t[-1] == planned
        return latches.u[-1] if latches.missed(planned, held) and latest else None

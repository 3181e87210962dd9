"""An update in two halves: the command, computed before it is sent, and the rest of the
update's work, done once it is on its way (Controller.answer and Controller.settle).

The daemon answers a crank trigger between a frame's arrival and the next one; every
microsecond there is a microsecond of the round trip the actuator waits for. So what an answer
needs of the controller's state is worked out when the state changes (a Plan, made while the
loop has nothing to do), and what only the record needs (the trace, the faults, the booking
of the command) waits until after the send. Offline, update() runs the two halves back to
back: the same computations in the same order, so a study or a replay computes the commands
the service sent (docs/control.md, section 7).
"""
from __future__ import annotations

from typing import Any, NamedTuple

from .design import TickResult
from .safety import Fault, Mode


class Plan(NamedTuple):
    """What an answer reads of the state: valid until the next input, tick or settle."""
    encoder_t: float | None  # the last valid sample's instant (the mode at the latch)
    tick: TickResult | None  # the last tick's u(k) and u(k+1); None before the first
    tick_valid: bool
    v: float  # |body speed| / v_max
    law: Any  # strategies.Law: the strategy's, or the held-input law while updates are missed
    degrade: Any  # supervisor.Degrade
    miss_share: float


class Answer(NamedTuple):
    """A command computed and not yet settled, with what settling it needs."""
    t: float  # the latch instant
    u: float
    mode: Mode
    s: float
    hold: float  # NaN for a law that does not read it: predicted when settled
    u_comp: float
    limited: Fault
    capped: bool  # the degraded mode's cap changed it (counted when settled)
    crank_angle: float | None
    engine_speed: float | None
    plan: Plan

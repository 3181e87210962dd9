"""Safety decisions: which mode the controller is in, which faults it reports and what may
reach the actuator (docs/control.md, "Safety").

All of it is a function of timestamps and values handed in, so the daemon's behaviour on a
dead encoder or a silent sequencer is tested here (tests/test_safety.py), without a bus or a
clock. One rule per function.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag


class Mode(IntEnum):
    OFF = 0
    ACTIVE = 1
    FALLBACK = 2


class Fault(IntFlag):
    """The fault bits of ControllerStatus.Faults (docs/bus.md). The controller decides the
    input and limit bits and the supervisor's; the daemon, which owns the bus and the clock,
    sets BUS and OVERRUN."""

    NONE = 0
    ENCODER_TIMEOUT = 1
    DEMAND_TIMEOUT = 2
    CLAMPED = 4
    SLEW_LIMITED = 8
    BUS = 16  # a send failed, or the interface was down, since the last status
    OVERRUN = 32  # a deadline was missed by a whole period since the last status
    TIMING = 64  # a supervisor rule of the timing contract holds (supervisor.RULES)
    DIVERGED = 128  # a supervisor rule of the loop's own health holds (supervisor.RULES)


@dataclass(frozen=True)
class Limits:
    u_min: float = -50.0  # N
    u_max: float = 50.0  # N
    slew: float = 20.0  # N per update
    encoder_timeout: float = 0.02  # s without a valid encoder frame -> fallback
    demand_timeout: float = 0.1  # s without a demand frame -> ramp to zero
    demand_ramp: float = 20.0  # N/s towards zero while the demand is missing


def fresh(last: float | None, t: float, timeout: float) -> bool:
    return last is not None and t - last <= timeout


def mode(encoder_t: float | None, t: float, limits: Limits) -> Mode:
    """Feedback needs a fresh measurement: without one the controller falls back to the demand."""
    return Mode.ACTIVE if fresh(encoder_t, t, limits.encoder_timeout) else Mode.FALLBACK


def input_faults(encoder_t: float | None, demand_t: float | None, t: float, limits: Limits) -> Fault:
    """The inputs that have gone quiet."""
    f = Fault.NONE
    if not fresh(encoder_t, t, limits.encoder_timeout):
        f |= Fault.ENCODER_TIMEOUT
    if not fresh(demand_t, t, limits.demand_timeout):
        f |= Fault.DEMAND_TIMEOUT
    return f


def feedback_allowed(current: Mode, tick_valid: bool) -> bool:
    """The SDC's commands may be used only while active, and only from a tick computed on a
    fresh estimate (after a fallback the first tick must come before the first feedback)."""
    return current is Mode.ACTIVE and tick_valid


def effective_demand(force: float, last: float | None, t: float, limits: Limits) -> float:
    """The demand to act on: the last one while fresh, then a ramp to zero."""
    if last is None:
        return 0.0
    late = t - last - limits.demand_timeout
    if late <= 0:
        return force
    magnitude = max(abs(force) - limits.demand_ramp * late, 0.0)
    return magnitude if force > 0 else -magnitude


def limit(u: float, previous: float | None, limits: Limits) -> tuple[float, Fault]:
    """Slew limit against the previous command, then the absolute clamp."""
    faults = Fault.NONE
    if previous is not None:
        lo, hi = previous - limits.slew, previous + limits.slew
        if not lo <= u <= hi:
            u = min(max(u, lo), hi)
            faults |= Fault.SLEW_LIMITED
    if not limits.u_min <= u <= limits.u_max:
        u = min(max(u, limits.u_min), limits.u_max)
        faults |= Fault.CLAMPED
    return u, faults

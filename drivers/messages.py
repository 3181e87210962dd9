"""The typed values on either side of the codec (codec.py): what a received frame becomes, a
sample or a Rejection with its Reason, and what the controller service and the rig hand over
to be sent. Values only: the DBC's names live in the codec (docs/bus.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Reason(str, Enum):
    CRC = "crc"
    COUNTER = "counter"
    LENGTH = "length"
    RANGE = "range"
    NON_FINITE = "non_finite"
    UNDECODABLE = "undecodable"
    FD = "fd"  # a CAN FD frame on a consumed ID: the contract is classic CAN, whatever its bytes
    STALE = "stale"  # a field from another message (EEC1's engine speed) that is not fresh


@dataclass(frozen=True)
class Rejection:
    t: float
    message: str
    reason: Reason
    detail: str = ""


@dataclass(frozen=True)
class EncoderSample:
    t: float
    x_b: float


@dataclass(frozen=True)
class Trigger:
    t: float
    crank_angle: float
    engine_speed: float
    latch_delay: float
    event: int


@dataclass(frozen=True)
class DemandSample:
    t: float
    force: float


@dataclass(frozen=True)
class CommandSample:
    t: float
    torque: float
    mode: int | None  # None where the rig's command carries no mode
    event: int | None  # None where it echoes no trigger (TSC1): it is for the open update


@dataclass(frozen=True)
class ActuatorReport:
    """The actuator's report of one update (ActuatorFeedback), as the controller receives it."""
    t: float
    torque: float  # N: the force applied from the report's instant (the latched or the held one)
    event: int  # the Event of the trigger whose update this reports
    latch: int  # how the update went: 0 on time, 1 late, 2 missed (the core's Latch)
    held_for: float  # s the previous force was held before this instant (pinned at 0.65534)


# --- outgoing: what the controller service sends ------------------------------------------
@dataclass(frozen=True)
class TorqueOut:
    torque: float  # N
    mode: int  # 0 off, 1 active, 2 fallback
    event: int  # the answered trigger's Event


@dataclass(frozen=True)
class StatusOut:
    mode: int
    faults: int  # the Fault bits
    rejected_crc: int  # running counts; the frame carries them modulo 256
    rejected_counter: int
    rejected_other: int
    missed_deadlines: int


@dataclass(frozen=True)
class TraceCommandsOut:  # ControllerTrace page 0
    u_k: float
    u_k1: float
    u_cmd: float


@dataclass(frozen=True)
class TraceTimingOut:  # page 1
    t_star: float  # s into the period
    r: float  # m


@dataclass(frozen=True)
class TraceWeightsOut:  # page 2
    weights: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class TraceTickOut:  # page 3
    t_k: float  # s on the bus clock; the frame carries microseconds modulo 2^32
    hold: float  # s


@dataclass(frozen=True)
class TraceInputOut:  # page 4, with every tick and every answer: where it stood in the input
    taken_in: int  # frames received whose content the controller had taken in (modulo 2^32)
    answer_delay: float | None  # s from the trigger to the command's send; None: a tick, or not sent


# --- outgoing: what the rig sends (its periodic frames go by name through Codec.encode) ------
@dataclass(frozen=True)
class SupervisorStatusOut:
    mode: int  # 0 none, 1 expected hold, 2 gentle, 3 feed-forward (service/control/supervisor.py)
    rules: int  # a bit per rule that holds, bit i for the i-th of the supervisor's RULES
    missed: int  # running counts; the frame carries them modulo its ranges
    late: int
    lost: int


@dataclass(frozen=True)
class ActuatorFeedbackOut:
    torque: float  # N: the latched force, or the held one after a miss
    event: int  # the Event of the trigger whose update this reports
    latch: int  # 0 on time, 1 late, 2 missed (the core's Latch)
    held_for: float  # s since the previous latch; the frame pins it to [0, 0.65534] (pin_range)

"""Everything `ptdamp run` depends on, checked before the bus is opened.

One code path: `ptdamp check-config` (the unit's ExecStartPre), `ptdamp run` at start-up and the
SIGHUP reload all call `check`, so a file one of them passes the others pass too, and a file
that `check-config` passes is a service that starts. Each failing check is one line naming the
file, the field and the reason; every failing check is reported, not just the first.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

from ptdamp.drivers import open_bus, record
from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, Codec
from ptdamp.drivers.roles import ROLES

from .config import Config, ConfigError, load
from .control.design import ControllerDesign, DesignError


class CheckFailed(ConfigError):
    """One or more checks failed; `problems` has one line each (str() joins them)."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


@dataclass(frozen=True)
class Checked:
    """A configuration with everything built from it that can fail: what `run` starts with."""

    cfg: Config
    codec: Codec
    design: ControllerDesign
    warnings: tuple[str, ...] = ()


def check(path: str) -> Checked:
    cfg = load(path)  # the file's own rules: one line, and nothing else can be checked without it
    problems: list[str] = []
    notes: list[str] = []
    where = f"{cfg.path}: [bus]"
    codec = None
    try:
        codec = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=cfg.mapping())
    except ConfigError as exc:
        problems += str(exc).splitlines()
    if codec is not None:
        problems += limits_against_dbc(cfg, codec)
        problems += transmit_clashes(cfg, codec)
        notes += mapping_notes(cfg, codec)
    errors, bus_notes = open_bus.interface_problems(cfg.bus.interface, cfg.bus.channel)
    notes += [f"[bus] {n}" for n in bus_notes]
    problems += [f"{where} {e}" for e in errors]
    if cfg.bus.record and (why := record.record_problem(cfg.bus.record)):
        problems.append(f"{where} record = {cfg.bus.record!r}: {why}")
    design = None
    try:
        with warnings.catch_warnings():  # a design that does not solve warns on its way to the error
            warnings.simplefilter("ignore", RuntimeWarning)
            design = ControllerDesign.solve(cfg.plant, cfg.controller)
    except DesignError as exc:
        problems.append(f"{cfg.path}: {exc}")
    if problems:
        raise CheckFailed(problems)
    return Checked(cfg, codec, design, tuple(f"{cfg.path}: {w}" for w in notes))


def limits_against_dbc(cfg: Config, codec: Codec) -> list[str]:
    """The command limits must fit the TorqueCommand signal, or a command could not be sent."""
    lo, hi = codec.field_range("torque_command", "torque")
    sig = codec.field_signal("torque_command", "torque")
    b = codec.mapping.role("torque_command")
    lim = cfg.controller.limits
    through = " through [roles.torque_command]" if codec.mapping.mapped else ""
    return [f"{cfg.path}: [limits] {name} = {value!r}: outside the DBC's {b.message.name}.{sig.name} range "
            f"[{lo:g}, {hi:g}] N{through}" for name, value in (("u_min", lim.u_min), ("u_max", lim.u_max))
            if not lo <= value <= hi]


def transmit_clashes(cfg: Config, codec: Codec) -> list[str]:
    """No other message of the DBC may have an ID ptdamp sends: two senders of one ID on a bus
    corrupt each other's frames, and a receiver cannot tell whose a frame is."""
    ours = {(b.frame_id, b.extended): name for name, b in codec.mapping.bindings.items()
            if name in codec.consumed or codec.produces(name)}
    out = []
    for m in codec.mapping.dbc_messages():
        name = ours.get((m.frame_id, m.is_extended_frame))
        if name and codec.produces(name) and m is not codec.mapping.role(name).message:
            out.append(f"{cfg.path}: [roles.{name}] frame_id: {m.frame_id:#x} is also the DBC's {m.name}; ptdamp "
                       f"would send on another node's ID")
    return out


def mapping_notes(cfg: Config, codec: Codec) -> list[str]:
    """What the service cannot know with this mapping, and the bus load of its own frames."""
    m = codec.mapping
    notes = list(m.warnings)
    for role in m.absent:
        notes.append(f"[roles.{role}] not mapped: {ABSENT[role]}")
    if m.mapped:
        notes.append(f"[bus] {bus_load(cfg, codec)}")
    return notes


FASTEST_EVENTS = 0.028  # s between crank events at the most (the paper's ~28-50 ms)


def frame_bits(extended: bool, length: int = 8) -> int:
    """Bits on the wire of a classic CAN data frame at worst-case bit stuffing (Davis et al.,
    'Controller Area Network (CAN) schedulability analysis', 2007)."""
    header = 54 if extended else 34
    return 8 * length + header + 13 + (header + 8 * length - 1) // 4


def bus_load(cfg: Config, codec: Codec) -> str:
    """The share of the bitrate that ptdamp's own frames take at their rates: a command per
    crank event, a status per `status_every` periods, four trace pages per tick and per answer,
    a supervisor status a second."""
    trigger = codec.mapping.role("crank_trigger")
    events = 1.0 / (trigger.cycle_time or FASTEST_EVENTS)
    h = cfg.controller.period
    rates = {"torque_command": events, "status": 1.0 / (h * cfg.service.status_every),
             "trace": 4.0 / h + 4.0 * events, "supervisor_status": 1.0}
    bits = {r: rate * frame_bits(codec.mapping.role(r).extended, codec.mapping.role(r).message.length)
            for r, rate in rates.items() if codec.produces(r)}
    total = sum(bits.values())
    parts = ", ".join(f"{r} {100 * b / cfg.bus.bitrate:.2f} %" for r, b in bits.items())
    return (f"ptdamp's own frames take {100 * total / cfg.bus.bitrate:.1f} % of {cfg.bus.bitrate / 1000:g} kbit/s "
            f"at worst-case stuffing ({parts})")


# what the service goes without when an optional role is not on the rig's bus (docs/bus.md)
ABSENT = {
    "driver_demand": "no demand frame; the demand is [roles.driver_demand] fixed, or 0 N",
    "actuator_feedback": "no actuator feedback; a missed update is inferred from the service's own late answers only",
    "status": "no ControllerStatus frames; the rig reads the mode and faults from the journal only",
    "trace": "no trace frames; `ptdamp replay` and the rig report's answer split need them",
    "supervisor_status": "no SupervisorStatus frames; the supervisor's rules are in the journal only",
}
assert set(ABSENT) == {r for r, d in ROLES.items() if d.optional}, "every optional role says what its absence costs"

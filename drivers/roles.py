"""The service's inputs and outputs as roles: what each carries, in the core's units, whoever's
DBC the rig speaks (docs/bus.md, "Roles").

A role is what the controller needs from a frame (the body position, the crank trigger, ...) or
what it sends (the torque command, its status, ...), independent of any message's name, ID,
scaling or protection. The configuration maps each role onto a message of the rig's DBC
(mapping.py); with no mapping, the shipped contract of configs/rig.dbc is the mapping.
Status, trace and supervisor status are ptdamp's own diagnostics: their layout is ptdamp's
(configs/rig.dbc), and a mapping may only move them to another ID, change their protection or
switch them off.
"""
from __future__ import annotations

from dataclasses import dataclass

from .messages import (ActuatorFeedbackOut, ActuatorReport, CommandSample, DemandSample, EncoderSample, StatusOut,
                       SupervisorStatusOut, TorqueOut, Trigger)

RIG, CONTROLLER = "rig", "controller"


@dataclass(frozen=True)
class FieldDef:
    name: str
    unit: str
    integer: bool = False
    required: bool = True


@dataclass(frozen=True)
class RoleDef:
    name: str
    sender: str  # RIG or CONTROLLER
    fields: tuple[FieldDef, ...]
    contract: str  # the shipped contract's message for the role
    contract_signals: tuple[str, ...]  # ... and its signal for each field, in `fields` order
    optional: bool = False
    own: bool = False  # ptdamp's own layout: the fields are its signals, not mapped one by one
    typed: type | None = None  # what a received frame of the role becomes


def _fields(*spec) -> tuple[FieldDef, ...]:
    return tuple(FieldDef(*s) for s in spec)


ROLES: dict[str, RoleDef] = {r.name: r for r in (
    RoleDef("body_position", RIG, _fields(("x_b", "m")), "BodyEncoder", ("Position",), typed=EncoderSample),
    RoleDef("crank_trigger", RIG, _fields(("crank_angle", "deg"), ("engine_speed", "rpm"), ("latch_delay", "s"),
                                          ("event", "", True)),
            "CrankTrigger", ("CrankAngle", "EngineSpeed", "LatchDelay", "Event"), typed=Trigger),
    RoleDef("driver_demand", RIG, _fields(("force", "N")), "DriverDemand", ("Force",), optional=True,
            typed=DemandSample),
    RoleDef("actuator_feedback", RIG, _fields(("torque", "N"), ("event", "", True), ("latch", "", True),
                                              ("held_for", "s")),
            "ActuatorFeedback", ("AppliedTorque", "Event", "Latch", "HeldFor"), optional=True, typed=ActuatorReport),
    # a command without an event echoes no trigger (TSC1): the actuator takes it for the open update
    RoleDef("torque_command", CONTROLLER, _fields(("torque", "N"), ("mode", "", True, False), ("event", "", True, False)),
            "TorqueCommand", ("Torque", "Mode", "Event"), typed=CommandSample),
    RoleDef("status", CONTROLLER, (), "ControllerStatus", (), optional=True, own=True, typed=StatusOut),
    RoleDef("trace", CONTROLLER, (), "ControllerTrace", (), optional=True, own=True),
    RoleDef("supervisor_status", CONTROLLER, (), "SupervisorStatus", (), optional=True, own=True,
            typed=SupervisorStatusOut),
)}
# the typed values each side hands over to be sent, by role
SENT_AS = {TorqueOut: "torque_command", StatusOut: "status", SupervisorStatusOut: "supervisor_status",
           EncoderSample: "body_position", Trigger: "crank_trigger", DemandSample: "driver_demand",
           ActuatorFeedbackOut: "actuator_feedback"}
CONTROLLER_RX = tuple(r for r, d in ROLES.items() if d.sender == RIG)
CONTROLLER_TX = tuple(r for r, d in ROLES.items() if d.sender == CONTROLLER)
RIG_RX = ("torque_command",)
RIG_TX = CONTROLLER_RX

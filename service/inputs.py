"""How a decoded frame reaches the controller: the one way, used by the daemon and by a replay
of its log (sim/replay.py), so that the two cannot drift apart and a replay feeds the core
exactly what the service fed it."""
from __future__ import annotations

from ptdamp.drivers.messages import ActuatorReport, DemandSample, EncoderSample, Trigger

from .control.answer import Answer
from .control.controller import Controller
from .control.design import Command

QUEUED = (EncoderSample, DemandSample, ActuatorReport)  # taken in in the order received, after the answers


def take_in(controller: Controller, item: EncoderSample | DemandSample | ActuatorReport) -> bool:
    """One queued input handed to the controller. False for an encoder sample it refused as not
    newer than the last."""
    if isinstance(item, EncoderSample):
        return controller.encoder(item.t, item.x_b)
    if isinstance(item, DemandSample):
        controller.demand(item.t, item.force)
    else:
        controller.actuator(item.t, item.event, item.torque, item.latch)
    return True


def answer_for(controller: Controller, trig: Trigger) -> Answer:
    """The command for a trigger's update, computed for the instant the actuator latches it:
    the daemon sends it, then settles it (control/answer.py)."""
    return controller.answer(trig.t + trig.latch_delay, trig.crank_angle, trig.engine_speed)


def command_for(controller: Controller, trig: Trigger) -> Command:
    """The same command, settled at once: a replay of the log computes what the service sent."""
    return controller.settle(answer_for(controller, trig), trig.event)


def answered(controller: Controller, codec, trig: Trigger, delay: float, sent: float) -> None:
    """Tell the controller when the command for `trig` went out: `delay` after the trigger as
    page 4 of the trace carries it (`codec.as_sent`), so that a replay of the log tells it the
    same; past the page's range, `sent` itself (the instant the log's stamp of the command gives)."""
    carried = codec.as_sent("trace", "AnswerDelay", delay) if codec.produces("trace") else None
    controller.answered(trig.event, trig.t, sent if carried is None else trig.t + carried)


def lost(controller: Controller, codec, t_k: float, dropped: int = 0) -> None:
    """Before a tick, the frames lost on the way: the consumed messages' alive-counter gaps, and
    `dropped`, the kernel's drops where every one is of a consumed message (SocketCAN's filter;
    elsewhere they take in every other ID on the channel and the status line shows them). A
    dropped frame of a consumed message is a gap as well, so the larger of the two counts, never
    their sum (docs/bus.md). A replay has the gaps alone."""
    controller.lost(t_k, max(codec.take_lost(), dropped))


def fixed_demand(controller: Controller, codec, t_k: float) -> None:
    """A rig with no demand frame ([roles.driver_demand] fixed): the demand is told at each tick,
    before it, so it never times out and a replay tells it at the same instants."""
    if codec.mapping.fixed_demand is not None:
        controller.demand(t_k, codec.mapping.fixed_demand)

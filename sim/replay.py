"""`ptdamp replay LOG`: every command of a run computed again from the service's own log of it.

The control core is fed stamped values and returns commands; all the daemon adds is the order
and the moment in which it feeds them, and the moment depends on the loop's timing: it
answers a trigger on the spot, on the input it had taken in before, and takes the rest in
(samples, demand, the actuator's reports, in the order received) when it has time. Page 4 of
each trace frame says, for every tick and every answer, how many of the frames received had
been taken in, and how long the answer took to go out. With the frames the service received,
which its log (`[bus] record`) holds in the order it received them, a fresh controller of the
same configuration then gets the very same calls, and its commands must be the ones on the
bus, to one step of the DBC's resolution (the value sent is rounded, and a log holds the
stamps to a fraction of a microsecond). A difference is a fault of the shell (a frame decoded,
stamped or ordered otherwise than the core saw it), or a run that was reloaded: a replay
starts from the configuration it is given and follows no reload.

This judges the deployed path on any machine, however loaded: a frozen guest changes what the
service received and when, and so its commands, but not that they are the core's. What it
cannot see is what the log does not hold: on SocketCAN the receive-loss rule counts the
kernel's drops as well as the counter gaps, and a replay sees the gaps only (docs/bus.md).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, PAGE_OF as PAGES, Codec
from ptdamp.drivers.messages import CommandSample, Rejection, Trigger
from ptdamp.drivers.record import read_log
from ptdamp.service import inputs
from ptdamp.service.config import Config
from ptdamp.service.control.controller import Controller
from ptdamp.service.control.design import ControllerDesign

TAKEN_IN_MOD = 2**32  # page 4's TakenIn
STAMP_MOD = 2**32  # microseconds, page 3's TickTime


@dataclass
class Mismatch:
    t: float  # the command's latch instant, or the tick's t_k
    what: str  # "command EVENT", "tick"
    bus: tuple  # what the service sent: (u, mode) or (u_k, u_k1)
    replay: tuple

    def line(self) -> str:
        return f"{self.what} at {self.t:.4f}: bus {self.bus}, replay {tuple(round(x, 4) for x in self.replay)}"


@dataclass
class Replay:
    commands: int = 0  # answers compared
    ticks: int = 0  # ticks compared
    received: int = 0  # frames the service received, by the log
    sent: int = 0  # commands the service sent, by the log (the final off command aside)
    mismatches: list[Mismatch] = field(default_factory=list)
    # traced answers the replay found no trigger or no command for (a frame the log lacks)
    unmatched: int = 0

    @property
    def equal(self) -> bool:
        return not self.mismatches and not self.unmatched and 0 < self.commands == self.sent

    def line(self) -> str:
        head = (f"{self.commands} commands and {self.ticks} ticks computed again from the {self.received} frames "
                f"received: {len(self.mismatches)} differ")
        return (head + (f", {self.unmatched} could not be placed" if self.unmatched else "")
                + (f", {self.sent - self.commands} of the {self.sent} commands sent without a trace" if self.sent != self.commands else ""))


def unwrap(value: int, modulo: int, at_or_before: int) -> int:
    """The largest integer at or before `at_or_before` that is `value` modulo `modulo`."""
    return at_or_before - (at_or_before - value) % modulo


@dataclass
class _Step:
    """One computation of the service, a tick or an answer, with `taken_in` frames taken in."""
    taken_in: int
    tick: tuple[float, float, float] | None = None  # (t_k, u_k, u_k1) as traced
    answer_delay: float | None = None  # s, None if the command was not sent
    command: tuple[float, float, int, int | None] | None = None  # (stamp, u, mode, event) as sent


def _steps(frames, codec: Codec) -> tuple[list[_Step], int, int]:
    """The service's ticks and answers from its own frames in the log, in the order it computed
    them, the number of frames it received and the number of commands it sent."""
    tx = set(codec.tx_ids())
    commands, groups = [], []
    received = 0
    for frame in frames:
        if frame.arbitration_id not in tx:
            received += 1
            continue
        got = codec.read(frame)
        if isinstance(got, CommandSample) and got.mode != 0:  # not the final off command
            commands.append((frame.timestamp, got.torque, got.mode, got.event))
        elif type(got) in PAGES:
            page = PAGES[type(got)]
            if page == 0:
                groups.append({"stamp": frame.timestamp, "received": received})
            if groups:
                groups[-1][page] = got
    sent = iter(commands)
    steps = []
    for g in groups:
        if 4 not in g:
            continue
        taken_in = unwrap(g[4].taken_in, TAKEN_IN_MOD, g["received"])
        if 3 in g:  # the microseconds as the daemon rounds them
            t_k = unwrap(int(round(g[3].t_k * 1e6)), STAMP_MOD, round(g["stamp"] * 1e6)) / 1e6
            steps.append(_Step(taken_in, tick=(t_k, g[0].u_k, g[0].u_k1)))
        elif 2 in g:
            delay = g[4].answer_delay
            steps.append(_Step(taken_in, answer_delay=delay, command=next(sent, None) if delay is not None else None))
    return steps, received, len(commands)


class _Input:
    """The frames the service received, decoded once each in their order by a codec of its own
    (the E2E checks keep state), and taken in up to a count."""

    def __init__(self, frames, codec: Codec, controller: Controller):
        self._frames = iter(frames)
        self.codec, self.controller = codec, controller
        self.decoded: deque = deque()  # (position, item) not yet taken in
        self.triggers: deque[Trigger] = deque()  # decoded, not yet answered
        self.position = 0  # frames decoded

    def _decode_one(self) -> bool:
        frame = next(self._frames, None)
        if frame is None:
            return False
        self.position += 1
        item = self.codec.decode(frame)
        if isinstance(item, Trigger):
            self.triggers.append(item)
        elif isinstance(item, inputs.QUEUED):
            self.decoded.append((self.position, item))
        elif item is not None and not isinstance(item, Rejection):
            raise TypeError(f"a frame the service consumes that the replay does not: {item}")
        return True

    def take_in(self, upto: int) -> None:
        while self.position < upto and self._decode_one():
            pass
        while self.decoded and self.decoded[0][0] <= upto:
            inputs.take_in(self.controller, self.decoded.popleft()[1])

    def next_trigger(self) -> Trigger | None:
        """The oldest trigger not yet answered, decoding further if none is pending."""
        while not self.triggers and self._decode_one():
            pass
        return self.triggers.popleft() if self.triggers else None


def replay(log: str, cfg: Config) -> Replay:
    """Feed a fresh controller of `cfg` what the service of the log was fed, in its order, and
    compare what comes out with what it sent."""
    codec = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=cfg.mapping())
    frames = list(read_log(log))
    steps, received, sent = _steps(frames, codec)
    out = Replay(received=received, sent=sent)
    controller = Controller(ControllerDesign.solve(cfg.plant, cfg.controller))
    tx = set(codec.tx_ids())
    fed = _Input([f for f in frames if f.arbitration_id not in tx], codec, controller)
    carried = {"Torque": (codec.field_range("torque_command", "torque"), codec.resolution("torque_command", "torque")),
               **{s: (codec.signal_range("trace", s), codec.resolution("trace", s)) for s in ("UK", "UK1")}}

    def close(sent: float, computed: float, name: str) -> bool:
        """Within one step of the signal, the computed value pinned to its range as a trace is."""
        (lo, hi), step = carried[name]
        return abs(min(max(computed, lo), hi) - sent) <= step * (1 + 1e-9)

    for step in steps:
        fed.take_in(step.taken_in)
        if step.tick is not None:
            t_k, u_k, u_k1 = step.tick
            inputs.lost(controller, codec, t_k)
            inputs.fixed_demand(controller, codec, t_k)
            res = controller.tick(t_k)
            out.ticks += 1
            if not (close(u_k, res.u_k, "UK") and close(u_k1, res.u_k1, "UK1")):
                out.mismatches.append(Mismatch(t_k, "tick", (u_k, u_k1), (res.u_k, res.u_k1)))
            continue
        trig = fed.next_trigger()
        if trig is None:
            out.unmatched += 1
            continue
        cmd = inputs.command_for(controller, trig)
        if step.answer_delay is None:  # the bus refused it: the daemon reports nothing of it
            continue
        # a command that echoes no event (TSC1) is this trigger's: the order of the steps pairs them
        if step.command is None or step.command[3] not in (trig.event, None):
            out.unmatched += 1
            continue
        stamp, u, mode, event = step.command
        # as the daemon told the controller; on SocketCAN the stamp is the echo's, a little after the send
        inputs.answered(controller, codec, trig, step.answer_delay, stamp)
        out.commands += 1
        if not (close(u, cmd.u, "Torque") and codec.carried("torque_command", "mode", int(cmd.mode)) == mode):
            out.mismatches.append(Mismatch(cmd.t, f"command {event}", (u, mode), (cmd.u, int(cmd.mode))))
    return out

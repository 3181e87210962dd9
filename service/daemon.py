"""The controller service: the only place that owns the bus, the clock and the signals.

One loop. SDC ticks fall on absolute deadlines of the monotonic clock; an overrun is
counted and whole periods are skipped, never burst through to catch up. Between deadlines
the loop receives frames with a timeout up to the next deadline and hands each to the
controller with its bus timestamp. A CrankTrigger is answered at once with exactly one
TorqueCommand; the trace follows the command, never before it.

Answer first, learn after: when the loop wakes it drains every frame already queued,
answering triggers on the spot and only queueing the rest (encoder samples, demand, the
actuator's reports); the Kalman steps and the trace frames, the slow part, run once the
socket is empty, and the queue is taken in in the order it was received. A trigger that comes
in while the trace goes out is answered between two of its pages. So a trigger waits behind
at most the filter steps of one batch or one trace page, and its answer is computed on the
inputs as they stood before its batch: an estimate at most a sample or two old on a punctual
loop. Each trace says how far the input had been taken in and how long the answer took
(page 4), so a log of the frames received is enough to compute every command again
(sim/replay.py). A tick drains the socket too before it learns:
one the loop was late for is decided on the frames that came in meanwhile, in the order of
their stamps (its u(k) on the sample at t_k; a trigger stamped after t_k is answered right
after the tick, not on the tick a period before). One exception:
after a stall of the loop (the host froze it, a collection ran) the last sample learnt can be
older than the encoder timeout while newer ones wait in the queue, and the answer would go
out in fallback; then the queued samples are learnt first.

Bus timestamps (kernel receive times on SocketCAN and udp_multicast) are wall-clock; the
deadlines are monotonic. One offset, taken at start-up, maps deadlines onto the bus clock,
so every instant the controller sees is on one clock.
"""
from __future__ import annotations

import logging
import signal
import time
from dataclasses import replace

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import ActuatorReport, DemandSample, EncoderSample, Rejection, TorqueOut, Trigger

from . import inputs, realtime, reload
from .checks import Checked
from .config import Config
from .control.controller import Controller
from .control.design import Command, TickResult, Trace
from .control.safety import Mode
from .counts import Counts, guarded
from .notify import Manager, Notifier
from .reload import Reloads
from .telemetry import Telemetry
from .tracer import ANSWER_PAGES, TICK_PAGES, Tracer

log = logging.getLogger("ptdamp.daemon")


class Daemon:
    """The codec and the port are handed in (a BusPort on the configured bus, or a fake port in
    a test); the daemon opens, uses and closes the port but never builds one, so a reload
    cannot change the bus or its DBC."""

    def __init__(self, checked: Checked, port: BusPort, notifier: Notifier | None = None,
                 mono=time.monotonic, wall=time.time, inherited: realtime.Inherited | None = None):
        self.mono, self.wall = mono, wall
        self.inherited = inherited  # the policy it was started under (realtime.leave_inherited)
        self.codec, self.port = checked.codec, port
        self.notifier = notifier or Notifier()
        self.manager = Manager(self.notifier, mono)
        self.counts = Counts()
        self.telemetry, self.tracer = Telemetry(self.codec, port, self.counts), Tracer(self.codec, self.counts)
        self._stop = False
        self.reloads = Reloads(self.counts, self.notifier)
        self._last_event = 0
        self._last_hold = 0.0  # the predicted hold of the latest command, for the tick trace
        self.offset = self.wall() - self.mono()  # maps the monotonic clock onto the bus clock
        # validated, not yet given to the controller: samples, demand, the actuator's reports
        self._inputs: list[EncoderSample | DemandSample | ActuatorReport] = []
        # while a tick takes in the frames of a late loop: its t_k, and the triggers stamped after
        # it, which wait for it (tick)
        self._due: float | None = None
        self._after_due: list[tuple[Trigger, float]] = []
        self._rehearsal: Frame | None = None  # the last trigger's frame, which the loop's warm-up answers dry
        self._received = 0  # frames handed to on_frame
        self._taken_in = 0  # ... of which the queue had been taken in at the last learn (page 4)
        self.controller = Controller(checked.design)
        self._configured(checked.cfg)

    # --- configuration ------------------------------------------------------------------
    def _configured(self, cfg: Config) -> None:
        self.telemetry.configured(cfg.actuator)
        logging.getLogger("ptdamp").setLevel(cfg.service.log_level)
        self.cfg = cfg

    def _apply(self, checked: Checked) -> str:
        """Switch to a checked configuration (checks.check has built all that can fail), carrying
        the running state over: the estimate, the SDC state, the target, the command history."""
        reload.same_bus(checked.cfg, self.cfg)
        old_k = self.controller.design.sdc.k.ravel()[0]
        self.controller = Controller(checked.design, self.controller.state())
        self._configured(checked.cfg)
        c = self.cfg.controller
        return (f"reloaded {self.cfg.path}: strategy {c.strategy}, period {c.period * 1e3:g} ms, K[X_B] "
                f"{old_k:.4g} -> {self.controller.design.sdc.k.ravel()[0]:.4g}")

    def request_stop(self, *_):
        self._stop = True

    # --- frames ---------------------------------------------------------------------------
    def on_frame(self, frame: Frame) -> None:
        self._received += 1
        sample = self.codec.decode(frame)
        if sample is None:
            return
        if isinstance(sample, Rejection):
            log.debug("rejected %s: %s %s", sample.message, sample.reason.value, sample.detail)
        elif isinstance(sample, Trigger):
            held = self.wall()
            self._rehearsal = frame
            if self._due is not None and sample.t > self._due:
                self._after_due.append((sample, held))
                return
            if self._inputs and self.controller.mode(sample.t + sample.latch_delay) is not Mode.ACTIVE:
                self._take_in()  # after a stall of the loop: newer samples wait behind it
            self.answer(sample, held)
        else:
            self._inputs.append(sample)

    def answer(self, trig: Trigger, held: float | None = None) -> Command:
        """Exactly one TorqueCommand per trigger, computed for the instant the actuator latches.
        `held`: when the loop had it decoded (bus clock), for the answer's split."""
        held = self.wall() if held is None else held
        self.counts.triggers += 1
        self._last_event = trig.event
        answer = inputs.answer_for(self.controller, trig)
        try:
            went = self.port.send(self.codec.pack(TorqueOut(answer.u, int(answer.mode), trig.event)))
        finally:  # the rest of the update once its frame is on its way, or has failed
            cmd = self.controller.settle(answer, trig.event)
            self.telemetry.commanded(cmd)
        sent = None
        if went:
            self.counts.commands += 1
            sent = self.port.last_send_at
            inputs.answered(self.controller, self.codec, trig, sent - trig.t, sent)
            self.telemetry.answered(trig.event, trig.t, self.port.recv_began + self.offset, held, sent)
        self._last_hold = cmd.trace.hold
        self.tracer.page(cmd.trace, cmd.u, ANSWER_PAGES, self._taken_in, None if sent is None else sent - trig.t)
        return cmd

    def learn(self, answering: bool = False) -> None:
        """The slow part, when nothing waits to be answered: the filter steps, then the trace;
        `answering`: a trigger that comes in meanwhile is answered between two trace pages."""
        self._take_in()
        self.tracer.flush(self.port, self.drain if answering else None)
        if self._inputs:  # what came in while the trace went out, not left for the next wake-up
            self._take_in()
        self.controller.prepare()  # what the next answer reads, ready before its trigger comes

    def rehearse(self) -> None:
        """The answer path run dry before the loop waits, so that its code and data are in the
        CPU's caches when the next trigger comes (docs/operation.md, "A warm answer path"): the last
        trigger's frame decoded again without its counter moved, a command computed for now and
        not settled, its frame packed without the alive counter moved, and not sent. Nothing of
        the state changes. Not for a law that reads the hold, which books it as it answers."""
        if self._rehearsal is None or not self.cfg.service.warm_answer:
            return
        trig = self.codec.rehearse_decode(self._rehearsal)
        if trig is None or self.controller.prepare().law.timed or self._came_in():
            return
        answer = inputs.answer_for(self.controller, replace(trig, t=self.wall()))
        if not self._came_in():
            self.codec.rehearse_pack(TorqueOut(answer.u, int(answer.mode), trig.event))

    def _came_in(self) -> bool:
        """Whether a frame came in during the warm-up: then it is taken as the loop takes one (a
        trigger answered at once) and the rest of the warm-up is dropped, so that a trigger waits
        behind one of its steps at most."""
        frame = self.port.recv(0.0)
        if frame is None:
            return False
        self._woken(frame)
        return True

    def _woken(self, frame: Frame | None) -> None:
        """What the loop does with what its wait brought: the frame and every one queued behind it
        handed on (triggers answered), then the learning."""
        if frame is not None:
            guarded(self.counts, self.on_frame, frame)
            self.drain()
        guarded(self.counts, self.learn, True)

    def _take_in(self) -> None:
        """The queued input, in the order it was received: what the core computes from it then
        depends on that order alone, not on when the loop found time for it."""
        for item in self._inputs:
            if not inputs.take_in(self.controller, item):
                self.counts.out_of_order += 1
        self._inputs.clear()
        self._taken_in = self._received

    # --- the period -----------------------------------------------------------------------
    def drain(self) -> None:
        """Every frame already queued, handed on as it comes: triggers answered, samples queued."""
        frame = self.port.recv(0.0)
        while frame is not None:
            guarded(self.counts, self.on_frame, frame)
            frame = self.port.recv(0.0)

    def tick(self, t_k: float) -> TickResult:
        t_k = round(t_k * 1e6) / 1e6  # on the microsecond grid of the trace's TickTime: a replay ticks the same
        # the frames that came in while the loop was late for this deadline are taken first, in
        # the order of their stamps against t_k, as offline: a late loop's commands would
        # otherwise be a period stale (docs/operation.md, "A late loop")
        self._due = t_k
        try:
            self.drain()
        finally:
            self._due = None
        try:
            self.learn()
            dropped = self.port.take_dropped()  # taken every tick: the status line counts them all
            inputs.lost(self.controller, self.codec, t_k, dropped if self.port.drops_are_consumed else 0)
            self.telemetry.supervision_changes(self.controller)
            inputs.fixed_demand(self.controller, self.codec, t_k)
            res = self.controller.tick(t_k)
            self.counts.ticks += 1
            # traced before the answers that waited for it: the trace keeps the order of computation
            last_u = self.controller.applied_force(t_k)
            self.tracer.page(Trace(t_k, 0.0, 0.0, 0.0, (0.0,) * 6, res.u_k, res.u_k1, last_u, res.r, self._last_hold),
                             last_u, TICK_PAGES, self._taken_in)
        finally:  # exactly one answer per trigger, even past a bug in the tick
            after, self._after_due = self._after_due, []
            for trig, held in after:
                guarded(self.counts, self.answer, trig, held)
        if self.counts.ticks % self.cfg.service.status_every == 0:
            self.telemetry.status(t_k, self.controller)
        self.telemetry.supervisor_status(t_k, self.controller)
        # in the tick's time, not in the next learn; the tick decided, a trigger is answered between pages
        self.tracer.flush(self.port, self.drain)
        self.controller.prepare()
        return res

    def _status_line(self) -> str:
        return self.telemetry.line(self.wall(), self.controller, self.cfg.controller.strategy)

    # --- the loop -------------------------------------------------------------------------
    def start(self) -> None:
        """Real-time policy, signals, the bus, the heap frozen: what the loop runs under."""
        svc = self.cfg.service
        for line in realtime.apply(svc.realtime_priority, svc.cpu, svc.lock_memory, self.inherited):
            log.info("real-time: %s", line)
        signal.signal(signal.SIGHUP, self.reloads.request)
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        if self.port.open():
            log.info("bus %s:%s open", self.cfg.bus.interface, self.cfg.bus.channel)
        if svc.freeze_gc:
            log.info("real-time: %s", realtime.freeze_gc())
        self.manager.start()

    def run(self) -> int:
        self.start()
        offset = self.offset = self.wall() - self.mono()
        next_deadline = self.mono() + self.cfg.controller.period
        while not self._stop:
            guarded(self.counts, self.rehearse)  # before the wait below, or before a tick that is due
            now = self.mono()
            if now >= next_deadline:
                h = self.cfg.controller.period
                skipped = int((now - next_deadline) // h)
                if skipped:
                    self.counts.overruns += skipped
                    next_deadline += skipped * h
                    log.warning("deadline overrun: %d period(s) skipped", skipped)
                t_k = next_deadline + offset
                guarded(self.counts, self.tick, t_k)
                next_deadline += h
                # at a period boundary: a reload's check started, or its result applied (reload.py)
                self.reloads.step(self.cfg.path, self._apply, self.manager.ready, self._status_line)
                self.manager.period(now, self.controller.mode(t_k), self._status_line)
                continue
            self._woken(self.port.recv(next_deadline - now))  # and what else is queued: answers first
            self.manager.ready_if(lambda: self.controller.mode(self.wall()) is Mode.ACTIVE, self._status_line)
        return self.shutdown()

    def shutdown(self) -> int:
        self.notifier.send("STOPPING=1")
        self.learn()
        cmd = self.controller.off(self.wall())
        sent = self.port.send(self.codec.pack(TorqueOut(cmd.u, int(Mode.OFF), self._last_event)))
        self.telemetry.stopped(sent, self._status_line(), self.notifier.dropped)
        self.port.close()
        return 0

"""The controller service: the only place that owns the bus, the clock and the signals.

One loop. SDC ticks fall on absolute deadlines of the monotonic clock; an overrun is
counted and whole periods are skipped, never burst through to catch up. Between deadlines
the loop receives frames with a timeout up to the next deadline and hands each to the
controller with its bus timestamp. A CrankTrigger is answered at once with exactly one
TorqueCommand; the trace follows the command, never before it.

Answer first, learn after: when the loop wakes it drains every frame already queued,
answering triggers on the spot and only queueing the rest (encoder samples, demand, the
actuator's reports); the Kalman steps and the trace frames, the slow part, run once the
socket is empty, and the queue is taken in in the order it was received. So a trigger never
waits behind a filter step or another answer's trace, and its answer is computed on the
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

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import (ActuatorReport, DemandSample, EncoderSample, Reason, Rejection,
                                     StatusOut, SupervisorStatusOut, TorqueOut, TraceCommandsOut, TraceInputOut,
                                     TraceTickOut, TraceTimingOut, TraceWeightsOut, Trigger)

from . import inputs, realtime
from .checks import Checked
from .config import Config, ConfigError
from .control.controller import Controller
from .control.design import Command, TickResult, Trace
from .control.safety import Fault, Mode
from .control.supervisor import rule_bits
from .counts import AnswerSplit, Counts, LatencyRing
from .notify import Notifier
from .reload import BackgroundCheck

log = logging.getLogger("ptdamp.daemon")

STATUS_NOTIFY_EVERY = 1.0  # s between STATUS= lines when nothing changes
SUPERVISOR_STATUS_EVERY = 1.0  # s between SupervisorStatus frames (its GenMsgCycleTime)


class Daemon:
    """The codec and the port are handed in (a BusPort on the configured bus, or a fake port in
    a test); the daemon opens, uses and closes the port but never builds one, so a reload
    cannot change the bus or its DBC."""

    def __init__(self, checked: Checked, port: BusPort, notifier: Notifier | None = None,
                 mono=time.monotonic, wall=time.time, inherited: realtime.Inherited | None = None):
        self.mono, self.wall = mono, wall
        self.inherited = inherited  # the policy it was started under (realtime.leave_inherited)
        self.codec, self.port = checked.codec, port
        # ptdamp's own frames the rig's bus carries (a production bus may have no room for them)
        self._sends = {r: self.codec.produces(r) for r in ("status", "trace", "supervisor_status")}
        self.notifier = notifier or Notifier()
        self.counts = Counts()
        self._stop = False
        self._reload = False
        self._ready = False
        self._last_event = 0
        self._last_hold = 0.0  # the predicted hold of the latest command, for the tick trace
        self._status_seen = (0, 0)  # send errors and overruns at the last ControllerStatus
        self._limited = Fault.NONE  # clamp and slew-limit bits of the commands since the last status
        self.latency = LatencyRing()
        self.offset = self.wall() - self.mono()  # maps the monotonic clock onto the bus clock
        self.split = AnswerSplit(0.0, 0.0)  # its limits come with the configuration, its counts stay
        self._supervised: set[str] = set()  # the supervisor rules active at the last tick
        self._supervisor_sent: float | None = None  # t_k of the last SupervisorStatus
        self._pending: BackgroundCheck | None = None  # a reload being checked beside the loop
        # validated, not yet given to the controller: samples, demand, the actuator's reports
        self._inputs: list[EncoderSample | DemandSample | ActuatorReport] = []
        # while a tick takes in the frames of a late loop: its t_k, and the triggers stamped after
        # it, which wait for it (tick)
        self._due: float | None = None
        self._after_due: list[tuple[Trigger, float]] = []
        self._outbox: list[Frame] = []  # trace frames waiting for a quiet moment
        self._received = 0  # frames handed to on_frame
        self._taken_in = 0  # ... of which the queue had been taken in at the last learn (page 4)
        self.controller = Controller(checked.design)
        self._configured(checked.cfg)

    # --- configuration ------------------------------------------------------------------
    @property
    def _unknowable(self) -> str:
        """What the mapping keeps from the service: frames with no protection, roles not on the bus."""
        m = self.codec.mapping
        none = m.unprotected()
        return ((f"; unprotected {', '.join(none)} (a stale frame cannot be told)" if none else "") +
                (f"; not on the bus {', '.join(m.absent)}" if m.absent else ""))

    def _configured(self, cfg: Config) -> None:
        self.split.late_after, self.split.missed_after = cfg.actuator.latch_delay, cfg.actuator.latch_window
        logging.getLogger("ptdamp").setLevel(cfg.service.log_level)
        self.cfg = cfg

    def _apply(self, checked: Checked) -> None:
        """Switch to a checked configuration (checks.check has built all that can fail), carrying
        the running state over: the estimate, the SDC state, the target, the command history."""
        if checked.cfg.bus != self.cfg.bus or checked.cfg.roles != self.cfg.roles:
            which = "[bus]" if checked.cfg.bus != self.cfg.bus else "[roles]"
            raise ConfigError(f"{checked.cfg.path}: {which} differs from the running configuration; a bus change "
                              f"needs a restart (systemctl restart ptdamp), not a reload")
        self.controller = Controller(checked.design, self.controller.state())
        self._configured(checked.cfg)

    def request_reload(self, *_):
        self._reload = True

    def request_stop(self, *_):
        self._stop = True

    def _start_reload(self) -> None:
        """SIGHUP: check and solve the file beside the loop (reload.py). Called at a period boundary."""
        self._reload = False
        self.notifier.send("RELOADING=1", f"MONOTONIC_USEC={int(time.clock_gettime(time.CLOCK_MONOTONIC) * 1e6)}")
        self._pending = BackgroundCheck(self.cfg.path)

    def _finish_reload(self) -> None:
        """Validated first; a bad file keeps everything as it runs."""
        pending, self._pending = self._pending, None
        path = self.cfg.path
        old_k = self.controller.design.sdc.k.ravel()
        try:
            self._apply(pending.result())
        except ConfigError as exc:
            self.counts.reloads_refused += 1
            for line in str(exc).splitlines():
                log.error("reload refused, running configuration kept: %s", line)
        except Exception:  # not a problem of the file: a bug, shown in full; the service goes on
            self.counts.reloads_refused += 1
            self.counts.internal_errors += 1
            log.exception("reload refused, running configuration kept: internal error")
        else:
            self.counts.reloads += 1
            k = self.controller.design.sdc.k.ravel()
            log.info("reloaded %s: strategy %s, period %g ms, K[X_B] %.4g -> %.4g", path,
                     self.cfg.controller.strategy, self.cfg.controller.period * 1e3, old_k[0], k[0])
        # the manager waits for READY=1 after RELOADING=1, but a service that was not ready before
        # the reload (no encoder yet) must not claim it now
        self.notifier.send(*(("READY=1",) if self._ready else ()), self._status_line())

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
        cmd = inputs.command_for(self.controller, trig)
        self._limited |= cmd.faults & (Fault.CLAMPED | Fault.SLEW_LIMITED)
        sent = None
        if self.port.send(self.codec.pack(TorqueOut(cmd.u, int(cmd.mode), trig.event))):
            self.counts.commands += 1
            sent = self.port.last_send_at
            self.latency.add(sent - trig.t)  # the stamps a log of the run holds
            inputs.answered(self.controller, self.codec, trig, sent - trig.t, sent)
            missed = self.split.add(trig.t, self.port.recv_began + self.offset, held, sent)
            if missed:
                n = sum(self.split.missed.values())
                if n <= 10 or n % 100 == 0:
                    log.warning("answer to event %d past the latch window (%.1f ms after its trigger): %s",
                                trig.event, 1e3 * (sent - trig.t),
                                ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in missed.items()))
        self._last_hold = cmd.trace.hold
        self._trace(cmd.trace, cmd.u, pages=(0, 1, 2, 4), answer_delay=None if sent is None else sent - trig.t)
        return cmd

    def _trace(self, tr: Trace, u_cmd: float, pages, answer_delay: float | None = None) -> None:
        """`answer_delay`: from the trigger to the command's send; None for a tick, or an answer
        that was not sent."""
        if not self._sends["trace"]:
            return
        page = (TraceCommandsOut(tr.u_k, tr.u_k1, u_cmd), TraceTimingOut(tr.t_star, tr.r), TraceWeightsOut(tr.weights),
                TraceTickOut(tr.t_k, tr.hold), TraceInputOut(self._taken_in, answer_delay))
        self._outbox.extend(self.codec.pack(page[n]) for n in pages)

    def learn(self) -> None:
        """The slow part, when nothing waits to be answered: the filter steps, then the trace."""
        self._take_in()
        for frame in self._outbox:
            self.port.send(frame)
        self._outbox.clear()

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
            self._guarded(self.on_frame, frame)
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
            # frames lost on the way: the consumed messages' alive-counter gaps, and on SocketCAN
            # the kernel's drops. A dropped frame of a consumed message is a gap as well, so the
            # larger of the two counts, never their sum; elsewhere the drops take in every other
            # ID on the channel and are shown in the status line only (docs/bus.md)
            dropped, gaps = self.port.take_dropped(), self.codec.take_lost()
            self.controller.lost(t_k, max(gaps, dropped) if self.port.drops_are_consumed else gaps)
            self._supervision_changes()
            inputs.fixed_demand(self.controller, self.codec, t_k)
            res = self.controller.tick(t_k)
            self.counts.ticks += 1
            # traced before the answers that waited for it: the trace keeps the order of computation
            last_u = self.controller.applied_force(t_k)
            self._trace(Trace(t_k, 0.0, 0.0, 0.0, (0.0,) * 6, res.u_k, res.u_k1, last_u, res.r, self._last_hold),
                        last_u, pages=(0, 1, 3, 4))
        finally:  # exactly one answer per trigger, even past a bug in the tick
            after, self._after_due = self._after_due, []
            for trig, held in after:
                self._guarded(self.answer, trig, held)
        if self.counts.ticks % self.cfg.service.status_every == 0:
            self._status(t_k)
        self._supervisor_status(t_k)
        return res

    def _supervision_changes(self) -> None:
        """Each rule the supervisor trips or clears goes to the journal, once."""
        active = set(self.controller.supervisor.active())
        for rule in sorted(active - self._supervised):
            log.warning("supervisor: %s rule tripped, %s (%s)", rule, self.controller.supervisor.degrade().name.lower(),
                        self._supervisor_counts())
        for rule in sorted(self._supervised - active):
            log.info("supervisor: %s rule cleared", rule)
        self._supervised = active

    def _supervisor_status(self, t: float) -> None:
        """Once a second on the bus: the supervisor's mode, the rules that hold and its counts,
        for a rig that reads the bus rather than the journal (docs/bus.md)."""
        if not self._sends["supervisor_status"] or (self._supervisor_sent is not None and
                                                     t - self._supervisor_sent < SUPERVISOR_STATUS_EVERY):
            return
        self._supervisor_sent = t
        sup = self.controller.supervisor
        self.port.send(self.codec.pack(SupervisorStatusOut(int(sup.degrade()), rule_bits(sup.active()), sup.counts["missed"],
                                                           sup.counts["late"], sup.counts["lost frames"])))

    def _supervisor_counts(self) -> str:
        sup = self.controller.supervisor
        trips = ", ".join(f"{k} {v}" for k, v in sorted(sup.trips.items())) or "none"
        seen = ", ".join(f"{k} {sup.counts[k]}" for k in ("missed", "late", "lost frames", "capped"))
        return f"{seen}; trips {trips}"

    def _rejected(self) -> dict[str, int]:
        return {r.value: self.codec.rejected[r] for r in Reason if self.codec.rejected[r]}

    def _status(self, t: float) -> None:
        rej = self.codec.rejected
        faults = self.controller.faults(t) | self._limited
        self._limited = Fault.NONE
        seen_now = (self.port.stats.send_errors, self.counts.overruns)
        if seen_now[0] != self._status_seen[0] or not self.port.up:
            faults |= Fault.BUS
        if seen_now[1] != self._status_seen[1]:
            faults |= Fault.OVERRUN
        self._status_seen = seen_now
        other = sum(rej[r] for r in Reason if r not in (Reason.CRC, Reason.COUNTER)) + self.counts.out_of_order
        if not self._sends["status"]:
            return
        self.port.send(self.codec.pack(StatusOut(int(self.controller.mode(t)), int(faults), rej[Reason.CRC],
                                                 rej[Reason.COUNTER], other, self.counts.overruns)))

    def _status_line(self) -> str:
        mode = self.controller.mode(self.wall()).name.lower()
        rej = ", ".join(f"{k} {v}" for k, v in self._rejected().items()) or "none"
        s = self.port.stats
        # the send errors by cause: a full transmit queue (ENOBUFS) and sends while the bus was
        # down ("down") are told apart, as they want different remedies (tests/fake_port.py's
        # stats have no causes)
        causes = ", ".join(f"{k} {v}" for k, v in sorted(s.send_failures.items()))
        send_errors = f"{s.send_errors} [{causes}]" if causes else f"{s.send_errors}"
        return (f"STATUS=mode {mode}; strategy {self.cfg.controller.strategy}; commands {self.counts.commands}; "
                f"rejected {rej}; overruns {self.counts.overruns}; internal errors {self.counts.internal_errors}; "
                f"reloads {self.counts.reloads} (refused {self.counts.reloads_refused}); supervisor "
                f"{self.controller.supervisor.degrade().name.lower()} ({self._supervisor_counts()}); bus "
                f"{'up' if self.port.up else 'down'} (send errors {send_errors}, receive errors "
                f"{s.receive_errors}, kernel drops {s.kernel_dropped if s.kernel_drops_available else 'n/a'}, "
                f"reopens {s.reopens}){self._unknowable}")

    # --- the loop -------------------------------------------------------------------------
    def run(self) -> int:
        svc = self.cfg.service
        for line in realtime.apply(svc.realtime_priority, svc.cpu, svc.lock_memory, self.inherited):
            log.info("real-time: %s", line)
        signal.signal(signal.SIGHUP, self.request_reload)
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        if self.port.open():
            log.info("bus %s:%s open", self.cfg.bus.interface, self.cfg.bus.channel)
        if svc.freeze_gc:
            log.info("real-time: %s", realtime.freeze_gc())
        watchdog = self.notifier.watchdog_interval()
        offset = self.offset = self.wall() - self.mono()
        next_deadline = self.mono() + self.cfg.controller.period
        last_watchdog = last_status = self.mono()
        last_mode = None
        while not self._stop:
            now = self.mono()
            if now >= next_deadline:
                h = self.cfg.controller.period
                skipped = int((now - next_deadline) // h)
                if skipped:
                    self.counts.overruns += skipped
                    next_deadline += skipped * h
                    log.warning("deadline overrun: %d period(s) skipped", skipped)
                self._guarded(self.tick, next_deadline + offset)
                next_deadline += h
                if self._pending is not None and self._pending.done():
                    self._finish_reload()
                elif self._reload and self._pending is None:
                    self._start_reload()
                if watchdog and now - last_watchdog >= watchdog:
                    self.notifier.send("WATCHDOG=1")
                    last_watchdog = now
                mode = self.controller.mode(next_deadline + offset - self.cfg.controller.period)
                if mode != last_mode or now - last_status >= STATUS_NOTIFY_EVERY:
                    if mode != last_mode:
                        log.info("mode %s", mode.name.lower())
                    self.notifier.send(self._status_line())
                    last_mode, last_status = mode, now
                continue
            frame = self.port.recv(next_deadline - now)
            if frame is not None:  # and what else is queued: answers first
                self._guarded(self.on_frame, frame)
                self.drain()
            self._guarded(self.learn)
            if not self._ready and self.controller.mode(self.wall()) is Mode.ACTIVE:
                self._ready = True
                log.info("ready: bus open and encoder frames valid")
                self.notifier.send("READY=1", self._status_line())
        return self.shutdown()

    def _guarded(self, fn, *args) -> None:
        """A bug met by one frame or one tick is logged and counted; the loop, its fallback and
        its record go on (the first ten in full, then every hundredth)."""
        try:
            fn(*args)
        except Exception:
            self.counts.internal_errors += 1
            n = self.counts.internal_errors
            if n <= 10 or n % 100 == 0:
                log.exception("internal error #%d in %s", n, fn.__name__)

    def shutdown(self) -> int:
        self.notifier.send("STOPPING=1")
        self.learn()
        cmd = self.controller.off(self.wall())
        sent = self.port.send(self.codec.pack(TorqueOut(cmd.u, int(Mode.OFF), self._last_event)))
        log.info("stopping: final off command %s; %s", "sent" if sent else "NOT sent", self._status_line()[7:])
        log.info("answer latency: %s; late answers: %s; frames received %d, sent %d", self.latency.summary(),
                 self.split.summary(), self.port.stats.received, self.port.stats.sent)
        if self.notifier.dropped:
            log.warning("%d sd_notify messages dropped (the manager read too slowly)", self.notifier.dropped)
        self.port.close()
        return 0

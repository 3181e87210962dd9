"""What the service tells the rig and the manager about itself: ControllerStatus and
SupervisorStatus on the bus, the STATUS= line for systemd, the supervisor's rules as they trip
and clear and the answers past the latch window, in the journal, and the answers' latencies at
the stop (docs/operation.md, "Reading the status").

The daemon owns the loop and hands in the instant, the controller of the moment and the port
it sends on; this only counts and encodes.
"""
from __future__ import annotations

import logging

from ptdamp.drivers.codec import Codec
from ptdamp.drivers.messages import Reason, StatusOut, SupervisorStatusOut

from .control.controller import Controller
from .control.design import Command
from .control.safety import Fault
from .control.supervisor import rule_bits
from .counts import AnswerSplit, Counts, LatencyRing

log = logging.getLogger("ptdamp.daemon")

SUPERVISOR_STATUS_EVERY = 1.0  # s between SupervisorStatus frames (its GenMsgCycleTime)


class Telemetry:
    def __init__(self, codec: Codec, port, counts: Counts):
        self.codec, self.port, self.counts = codec, port, counts
        self.latency = LatencyRing()
        self.split = AnswerSplit(0.0, 0.0)  # its limits come with the configuration, its counts stay
        # ptdamp's own frames the rig's bus carries (a production bus may have no room for them)
        self.sends = {r: codec.produces(r) for r in ("status", "supervisor_status")}
        self._limited = Fault.NONE  # clamp and slew-limit bits of the commands since the last status
        self._seen = (0, 0)  # send errors and overruns at the last ControllerStatus
        self._supervised: set[str] = set()  # the supervisor rules active at the last tick
        self._supervisor_sent: float | None = None  # t_k of the last SupervisorStatus
        m = codec.mapping
        none = m.unprotected()
        # what the mapping keeps from the service: frames with no protection, roles not on the bus
        self._unknowable = ((f"; unprotected {', '.join(none)} (a stale frame cannot be told)" if none else "") +
                            (f"; not on the bus {', '.join(m.absent)}" if m.absent else ""))

    def commanded(self, cmd: Command) -> None:
        self._limited |= cmd.faults & (Fault.CLAMPED | Fault.SLEW_LIMITED)

    def configured(self, actuator) -> None:
        """The latch delay and window of the configuration (a reload's too): the split's limits."""
        self.split.late_after, self.split.missed_after = actuator.latch_delay, actuator.latch_window

    def answered(self, event: int, arrived: float, turned: float, held: float, sent: float) -> None:
        """An answer sent (counts.AnswerSplit has the four instants). One past the latch window
        goes to the journal with where its time went: the first ten of a run, then every
        hundredth."""
        self.latency.add(sent - arrived)  # the stamps a log of the run holds
        parts = self.split.add(arrived, turned, held, sent)
        n = sum(self.split.missed.values())
        if parts and (n <= 10 or n % 100 == 0):
            log.warning("answer to event %d past the latch window (%.1f ms after its trigger): %s", event,
                        1e3 * (sent - arrived), ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in parts.items()))

    def stopped(self, off_sent: bool, status_line: str, notify_dropped: int) -> None:
        """The journal's last word on a run: the final off command, the status, the answers'
        latencies and where the late ones lost their time, the frames both ways."""
        s = self.port.stats
        log.info("stopping: final off command %s; %s", "sent" if off_sent else "NOT sent", status_line[7:])
        log.info("answer latency: %s; late answers: %s; frames received %d, sent %d", self.latency.summary(),
                 self.split.summary(), s.received, s.sent)
        if notify_dropped:
            log.warning("%d sd_notify messages dropped (the manager read too slowly)", notify_dropped)

    def supervision_changes(self, controller: Controller) -> None:
        """Each rule the supervisor trips or clears goes to the journal, once."""
        sup = controller.supervisor
        active = set(sup.active())
        for rule in sorted(active - self._supervised):
            log.warning("supervisor: %s rule tripped, %s (%s)", rule, sup.degrade().name.lower(),
                        self.supervisor_counts(controller))
        for rule in sorted(self._supervised - active):
            log.info("supervisor: %s rule cleared", rule)
        self._supervised = active

    def status(self, t: float, controller: Controller) -> None:
        """ControllerStatus: the fault bits of the commands, the sends and the deadlines since
        the last one."""
        rej = self.codec.rejected
        faults = controller.faults(t) | self._limited
        self._limited = Fault.NONE
        seen_now = (self.port.stats.send_errors, self.counts.overruns)
        if seen_now[0] != self._seen[0] or not self.port.up:
            faults |= Fault.BUS
        if seen_now[1] != self._seen[1]:
            faults |= Fault.OVERRUN
        self._seen = seen_now
        other = sum(rej[r] for r in Reason if r not in (Reason.CRC, Reason.COUNTER)) + self.counts.out_of_order
        if self.sends["status"]:
            self.port.send(self.codec.pack(StatusOut(int(controller.mode(t)), int(faults), rej[Reason.CRC],
                                                     rej[Reason.COUNTER], other, self.counts.overruns)))

    def supervisor_status(self, t: float, controller: Controller) -> None:
        """Once a second on the bus: the supervisor's mode, the rules that hold and its counts,
        for a rig that reads the bus rather than the journal (docs/bus.md)."""
        if not self.sends["supervisor_status"] or (self._supervisor_sent is not None and
                                                   t - self._supervisor_sent < SUPERVISOR_STATUS_EVERY):
            return
        self._supervisor_sent = t
        sup = controller.supervisor
        self.port.send(self.codec.pack(SupervisorStatusOut(int(sup.degrade()), rule_bits(sup.active()),
                                                           sup.counts["missed"], sup.counts["late"],
                                                           sup.counts["lost frames"])))

    @staticmethod
    def supervisor_counts(controller: Controller) -> str:
        sup = controller.supervisor
        trips = ", ".join(f"{k} {v}" for k, v in sorted(sup.trips.items())) or "none"
        seen = ", ".join(f"{k} {sup.counts[k]}" for k in ("missed", "late", "lost frames", "capped"))
        return f"{seen}; trips {trips}"

    def line(self, t: float, controller: Controller, strategy: str) -> str:
        """The STATUS= line (docs/operation.md, "Reading the status")."""
        mode = controller.mode(t).name.lower()
        rej = ", ".join(f"{r.value} {self.codec.rejected[r]}" for r in Reason if self.codec.rejected[r]) or "none"
        s, c = self.port.stats, self.counts
        # the send errors by cause: a full transmit queue (ENOBUFS) and sends while the bus was
        # down ("down") are told apart, as they want different remedies (tests/fake_port.py's
        # stats have no causes)
        causes = ", ".join(f"{k} {v}" for k, v in sorted(s.send_failures.items()))
        send_errors = f"{s.send_errors} [{causes}]" if causes else f"{s.send_errors}"
        return (f"STATUS=mode {mode}; strategy {strategy}; commands {c.commands}; "
                f"rejected {rej}; overruns {c.overruns}; internal errors {c.internal_errors}; "
                f"reloads {c.reloads} (refused {c.reloads_refused}); supervisor "
                f"{controller.supervisor.degrade().name.lower()} ({self.supervisor_counts(controller)}); bus "
                f"{'up' if self.port.up else 'down'} (send errors {send_errors}, receive errors "
                f"{s.receive_errors}, kernel drops {s.kernel_dropped if s.kernel_drops_available else 'n/a'}, "
                f"reopens {s.reopens}){self._unknowable}")

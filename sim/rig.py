"""The virtual rig on a bus: the physics of the offline loop, played in real time against
the controller service.

It paces the shared event schedule with absolute deadlines of the monotonic clock and
receives between events. At a crank event it sends a CrankTrigger; the actuator is the offline
loop's (sim/actuator.py, with the timing faults of `[actuator] faults`), and it sends each of
its reports as an ActuatorFeedback frame, as an engine ECU reports the torque it applies.

"Arrived" is judged as a log of the run shows it: the command's receive timestamp against the
trigger's send stamp (docs/bus.md, "Timestamps"), never the moment this process got round to
reading the frame. So `ptdamp report` on the rig's log counts the same missed updates. The
actuator acts on the plant's grid, at the instant the loop came round to it.

It measures how late it ran itself, so a result spoiled by an overloaded machine says so.
"""
from __future__ import annotations

import time

import numpy as np

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.codec import RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import (ActuatorFeedbackOut, CommandSample, DemandSample, EncoderSample, TraceTickOut,
                                     TraceTimingOut, TraceWeightsOut, Trigger)
from ptdamp.service.config import Config
from ptdamp.service.control.latches import Latch
from ptdamp.service.control.model import PlantParams

from .actuator import Actuator, Report
from .canary import CpuWatch

from .physics import DT, DEMAND, ENCODER, TRIGGER, RigPhysics, schedule
from .rig_report import RigReport
from .timing import crank_angles, crank_events, engine_speeds


SPOILED_US = 1000.0  # a rig event more than 1 ms late falsifies the timing the controller sees
SPOILED_FRACTION = 0.01
# ... and so does one stall of the rig longer than the latch window: the rig stands in for
# hardware and runs at real-time priority, so such a stall is the machine freezing, for longer
# than any answer may take. This VM does (bench/machine_latency.py: a bare SCHED_FIFO 1 kHz
# loop saw stalls of up to 9.8 ms in 6 s, 17 of them over 4 ms in one run, none in the next).


def _overlapping(windows: list[tuple[float, float]], stalls: list[tuple[float, float]]) -> int:
    """How many of the (from, to) windows some stall overlaps."""
    return sum(any(a < w1 and w0 < b for a, b in stalls) for w0, w1 in windows)


class VirtualRig:
    def __init__(self, cfg: Config, port: BusPort, events: np.ndarray, plant: PlantParams | None = None,
                 noise_seed: int = 0, plant_name: str = "nominal"):
        self.cfg = cfg
        self.port = port
        self.codec = Codec(RIG_RX, RIG_TX, mapping=cfg.mapping())
        self.events = events
        self.sched = schedule(cfg, events, ticks=False)
        self.physics = RigPhysics(cfg, plant, noise_seed, int(np.count_nonzero(self.sched[:, 1] == ENCODER)))
        self.plant_name = plant_name
        self.angles = crank_angles(events)
        self.speeds = engine_speeds(events)
        self.actuator = Actuator(cfg.actuator, len(events), noise_seed, self.physics.u)
        self._sent: dict[int, float] = {}  # event -> its trigger's send stamp (bus clock)
        self._unanswered: set[int] = set()  # events not answered yet
        self.lateness: list[float] = []
        self._stalls: list[tuple[float, float]] = []  # (from, to) on the bus clock, rig > SPOILED_US late
        # (trigger sent, window end) of updates the service missed (the plan's are counted apart)
        self._missed_windows: list[tuple[float, float]] = []
        # (trigger sent, answer received) of updates the service's late answers latched late
        self._late_windows: list[tuple[float, float]] = []
        self._tick_times: list[int] = []  # the service's t_k (us mod 2^32, bus clock) from its trace
        # (trigger sent, its way to the service, the service's answer back), from the answer's trace
        self.answer_split: list[tuple[float, float, float]] = []
        self._answered: tuple[float, float] | None = None
        self._closed: dict[int, float] = {}  # event -> trigger sent, of windows closed unanswered
        self._t_star: float | None = None
        self.rtt: list[float] = []  # trigger sent -> its command received, both stamps on the bus clock
        trace = self.codec.mapping.role("trace")
        self._trace_id = (trace.frame_id, trace.extended) if trace else None
        self.t0_wall = 0.0
        self._demand = self.codec.produces("driver_demand")

    @classmethod
    def for_scenario(cls, cfg: Config, port: BusPort, plant_name: str = "nominal",
                     plant: PlantParams | None = None) -> "VirtualRig":
        """The rig of the config's scenario: its case and seed give the crank timing and the
        encoder noise exactly as the study draws them; `plant_name` picks the true plant, or
        `plant` is it."""
        from . import study

        sc = cfg.scenario
        true = plant or cfg.plant.scaled(**study.PLANTS[plant_name])
        return cls(cfg, port, crank_events(sc.case, sc.duration, sc.seed), true,
                   noise_seed=study.noise_seed(sc.case, sc.seed), plant_name=plant_name)

    def _send(self, message) -> None:
        for frame in self.codec.frames(message):
            self.port.send(frame)

    def _on_frame(self, frame: Frame) -> None:
        if (frame.arbitration_id, frame.is_extended_id) == self._trace_id:
            self._on_trace(self.codec.read(frame))
            return
        got = self.codec.decode(frame)
        if not isinstance(got, CommandSample):
            return
        at = self.physics.index * DT
        if got.mode == 0:  # the controller signs off: the actuator lets go
            self.actuator.off()
            self.physics.u = self.actuator.u
            return
        event = self.actuator.answering(got.event)
        if event is None:  # answers no open update: one already answered, or closed as missed
            if got.event in self._closed:
                self._answered = (self._closed.pop(got.event), frame.timestamp)
            return
        sent = self._sent[event]
        self._unanswered.discard(event)
        self.rtt.append(frame.timestamp - sent)
        self._answered = (sent, frame.timestamp)  # the trace that follows says when the service heard it
        reports = self.actuator.command(event, got.torque, frame.timestamp, at)
        # a late latch of the service's own (not the plan's) goes into the stall accounting
        self._late_windows += [(sent, frame.timestamp) for r in reports if r.latch == Latch.LATE and not r.injected]
        self._play(reports)

    def _on_trace(self, page) -> None:
        """Page 3 (a tick) gives the service's t_k; page 1 then page 2 follow an answer, and its
        latch instant t* (s into the period of the last t_k) less the latch delay is the
        service's receive stamp of the trigger: the answer's round trip splits into the trigger's
        way to the service and the service's answer."""
        if isinstance(page, TraceTickOut):
            self._tick_times.append(int(round(page.t_k * 1e6)))
        elif isinstance(page, TraceTimingOut):
            self._t_star = page.t_star
        elif isinstance(page, TraceWeightsOut) and self._answered and self._tick_times and self._t_star is not None:
            now_us = int(time.time() * 1e6)
            t_k = (now_us - (now_us - self._tick_times[-1]) % 2**32) * 1e-6
            heard = t_k + self._t_star - self.cfg.actuator.latch_delay
            sent, received = self._answered
            self.answer_split.append((sent, heard - sent, received - heard))
            self._answered = self._t_star = None

    def _play(self, outcomes) -> None:
        """What the actuator did, played now: its force on the plant, its reports on the bus.
        A miss of the service's own (not the plan's) goes into the stall and cause accounting."""
        self.physics.u = self.actuator.u
        window = self.cfg.actuator.latch_window
        for r in outcomes:
            if not isinstance(r, Report):
                continue
            if r.latch == Latch.MISSED:
                if r.event in self._unanswered:
                    self._unanswered.discard(r.event)
                    self._closed[r.event] = self._sent[r.event]
                if not r.injected:
                    sent = self._sent[r.event]
                    self._missed_windows.append((sent, sent + window))
            if self.codec.produces("actuator_feedback"):
                # HeldFor on the rig's 0.1 ms grid, the plant's time (it pins at 0.655 s)
                self.port.send(self.codec.pack(ActuatorFeedbackOut(r.u, r.event, r.latch, r.held_for)))

    def _settle(self, until: float | None = None) -> None:
        """Take in every frame received so far, then let the actuator's time pass to then (all
        of it with `until` = inf). The loop passes here at every event of the schedule, the
        encoder's at least (every 1 ms at [encoder] rate = 1 kHz), and the waits between events
        end on the frames they receive: a late latch is taken at the first pass after its
        instant, at most about one encoder period after it (more only when the rig itself runs
        late, which its lateness records)."""
        now = time.time() if until is None else until
        while (frame := self.port.recv(0.0)) is not None:
            self._on_frame(frame)
        self._play(self.actuator.advance(now, at=self.physics.index * DT))

    def run(self) -> RigReport:
        act = self.cfg.actuator
        t0 = time.monotonic()
        self.t0_wall = time.time() - (time.monotonic() - t0)  # the rig's t = 0 on the bus clock
        n_trig = 0
        for index, kind in self.sched:
            t = index * DT
            deadline = t0 + t
            while (left := deadline - time.monotonic()) > 0:
                frame = self.port.recv(left)
                if frame is not None:
                    self.physics.advance_to(min(int((time.monotonic() - t0) / DT), index))
                    self._on_frame(frame)
            late = time.monotonic() - deadline
            self.lateness.append(late)
            if late > SPOILED_US * 1e-6:  # on the bus clock: the stretch the rig could not run
                self._stalls.append((self.t0_wall + t, self.t0_wall + t + late))
            self.physics.advance_to(index)
            self._settle()
            if kind == ENCODER:
                self._send(EncoderSample(t, self.physics.encoder(t)))
            elif kind == DEMAND:
                if self._demand:
                    self._send(DemandSample(t, self.physics.demand(t)))
            elif kind == TRIGGER:
                event = n_trig % 256
                self._send(Trigger(t, float(self.angles[n_trig]), float(self.speeds[n_trig]), act.latch_delay, event))
                self._sent[event] = self.port.last_send_at
                self._unanswered.add(event)
                self.actuator.trigger(n_trig, self.port.last_send_at)
                n_trig += 1
            else:  # the latch instant of the oldest trigger whose instant had not come
                self._play(self.actuator.latch_instant(t))
        # drain the last answers' window, then judge
        end = time.monotonic() + act.latch_window
        while (left := end - time.monotonic()) > 0:
            frame = self.port.recv(left)
            if frame is not None:
                self._on_frame(frame)
        self._settle(until=float("inf"))
        return self.report()

    def report(self, service_cpu: CpuWatch | None = None) -> RigReport:
        """With `service_cpu`, the watch kept on the service's CPU while the rig ran: its stalls
        excuse the misses they overlap, as the rig's own do. They do not spoil the run: that CPU
        runs only the service, so outside the windows they hit, the timing the controller sees
        is the rig's."""
        e2, e2_late = self.physics.norms()
        lat = np.array(self.lateness) * 1e6
        lateness = {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                    "max": float(lat.max()), "n": int(lat.size)}
        window = self.cfg.actuator.latch_window
        stalls = self._stalls + (service_cpu.stalls if service_cpu else [])
        spoiled = bool(np.mean(lat > SPOILED_US) > SPOILED_FRACTION or lat.max() > 1e6 * window)
        rejected = {r.value: n for r, n in self.codec.rejected.items()}
        sc = self.cfg.scenario
        rtt = np.array(self.rtt or [np.nan]) * 1e6
        n_trig = len(self.events)
        rtt_stats = {"p50": float(np.percentile(rtt, 50)), "p99": float(np.percentile(rtt, 99)),
                     "max": float(np.max(rtt)), "n": len(self.rtt)}
        # an answer later than the window misses; so does one that never came
        by_window = {w: int(np.sum(rtt > w * 1e3)) + (n_trig - len(self.rtt)) for w in (1, 2, 5)}
        tally = self.actuator.tally
        return RigReport(answer_rtt_us=rtt_stats, missed_at_window=by_window, case=sc.case, seed=sc.seed, plant=self.plant_name, e2=e2, e2_late=e2_late,
                         updates=tally.updates, missed=tally.missed, late_latches=tally.late, rejected=rejected,
                         faults=self.cfg.actuator.faults, injected_missed=tally.injected_missed,
                         injected_late=tally.injected_late,
                         missed_in_stalls=_overlapping(self._missed_windows, stalls),
                         late_in_stalls=_overlapping(self._late_windows, stalls),
                         service_cpu=(f"CPU {service_cpu.cpu}, max {1e6 * service_cpu.max_late_s:.0f} us late, "
                                      f"{service_cpu.priority}" if service_cpu else ""),
                         missed_by_cause=miss_causes(self.answer_split, self._missed_windows, tally.injected_missed),
                         zero_force_timeouts=tally.let_go, lateness_us=lateness, spoiled=spoiled,
                         controller_tick_phase=tick_phase(self._tick_times, self.t0_wall, self.cfg.controller.period))


def miss_causes(answer_split: list[tuple[float, float, float]], missed_windows: list[tuple[float, float]],
                injected: int) -> dict[str, int]:
    """Where the time of each of the service's own misses went, from the answer's trace."""
    split = {sent: (way, back) for sent, way, back in answer_split}
    causes = {"trigger late to the service": 0, "service answered late": 0, "no answer at all": 0,
              "injected by the fault plan": injected}
    for sent, _ in missed_windows:
        if sent not in split:
            causes["no answer at all"] += 1
        elif split[sent][0] > SPOILED_US * 1e-6:
            causes["trigger late to the service"] += 1
        else:
            causes["service answered late"] += 1
    return causes


def tick_phase(tick_times: list[int], t0_wall: float, h: float) -> float:
    """The service's tick phase against the rig's t = 0, from the t_k it publishes (trace
    page 3; rig and service share the host's clock). A circular mean, as ticks near a
    period boundary wrap."""
    if not tick_times:
        return 0.0
    t0_us = int(round(t0_wall * 1e6)) % 2**32
    since = ((np.array(tick_times, dtype=np.int64) - t0_us) % 2**32) * 1e-6
    angles = 2 * np.pi * (since % h) / h
    mean = np.angle(np.mean(np.exp(1j * angles)))
    return float((mean % (2 * np.pi)) / (2 * np.pi) * h)

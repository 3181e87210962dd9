"""What a run of the virtual rig (rig.py) comes to: its error norms, the updates it latched,
missed and latched late and why, how late the rig ran itself and whether that spoiled the run;
one line for a person, JSON for a file.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field


@dataclass
class RigReport:
    case: int
    seed: int
    plant: str
    e2: float
    e2_late: float
    updates: int
    missed: int  # all the updates the actuator missed: the service's and the fault plan's
    late_latches: int  # latched after trigger + latch_delay, within the window
    rejected: dict = field(default_factory=dict)
    zero_force_timeouts: int = 0
    lateness_us: dict = field(default_factory=dict)  # how late the rig ran its own events
    controller_tick_phase: float = 0.0  # s after the rig's t = 0 of the service's first SDC tick (mod h)
    answer_rtt_us: dict = field(default_factory=dict)  # trigger sent -> its command received
    missed_at_window: dict = field(default_factory=dict)  # latch window (ms) -> updates it would miss
    # the rig ran more than SPOILED_US late too often, or once for longer than the latch window,
    # for the result to hold
    spoiled: bool = False
    # missed updates whose latch window the rig itself, or the CPU the service ran on, spent
    # stalled (> SPOILED_US late): the machine froze the stand-in for hardware or the service's
    # CPU, so the miss is the machine's, not the service's
    missed_in_stalls: int = 0
    late_in_stalls: int = 0  # the same of the late latches the service's late answers made
    priority: str = ""  # the scheduling the rig ran under, as granted or not
    # the largest lateness of the watch on the service's CPU (sim/canary.py); "" if not watched
    service_cpu: str = ""
    # the missed updates by where the time went (trace pages 1-2): the trigger reached the
    # service more than SPOILED_US after it was sent; the service heard it in time but answered
    # too late (past the window, or after the rig had closed it); or no answer came at all
    missed_by_cause: dict = field(default_factory=dict)
    # the timing faults played ([actuator] faults) and what they did: updates the plan missed,
    # whatever the service answered (part of `missed`; missed - injected_missed are the
    # service's), and late latches the plan's delay made late (part of `late_latches`)
    faults: str = "none"
    injected_missed: int = 0
    injected_late: int = 0
    # the service's own account of its late answers, from its journal at stop: their count by
    # the part of the way that took longest, and each answer it sent past the latch window with
    # its parts (service/counts.py AnswerSplit); empty where no service answered (the echo)
    service_late: str = ""
    service_misses: list = field(default_factory=list)
    # when the service was killed mid-run (run_over_bus's kill_service_at), on the bus clock,
    # taken just before the signal: what its record lost is judged from here
    service_killed_at: float | None = None

    def line(self) -> str:
        lat = self.lateness_us
        injected = (f"; faults {self.faults}: {self.injected_missed} missed, {self.injected_late} late injected"
                    if self.faults != "none" else "")
        return (f"||e||_2 {self.e2:.4f} (t >= 2.5 s: {self.e2_late:.4f}); updates {self.updates}, "
                f"missed {self.missed} ({self.missed_in_stalls} while the machine stalled), late latches "
                f"{self.late_latches} ({self.late_in_stalls} while the machine stalled)"
                + (f" (missed: {', '.join(f'{k} {v}' for k, v in self.missed_by_cause.items() if v)})"
                   if self.missed else "") + injected + "; rejected frames "
                f"{sum(self.rejected.values())}; rig lateness p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, "
                f"max {lat['max']:.0f} us" + (f"; watch on the service's {self.service_cpu}" if self.service_cpu else "")
                + (f"; the service's late answers: {self.service_late}" if self.service_late else "")
                + "".join(f"; {m}" for m in self.service_misses[:3])
                + ("; SPOILED: the machine could not keep real time" if self.spoiled else ""))

    def json(self) -> str:
        return json.dumps(asdict(self), indent=1)

"""One offline run: the rig's physics and the shipped Controller, on the simulation's clock.

Events at the same instant are ordered by a fixed rule (physics.schedule): the encoder
samples first, then the demand, the SDC tick, a crank trigger, and last the actuator latch.
The actuator is sim/actuator.py's, the virtual rig's on the bus, with its timing faults; it
acts at the very instant each thing falls due, and its reports reach the controller as the
rig's ActuatorFeedback frames do: at the latch, or for a missed update when its window closes.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np

from ptdamp.service.config import Config
from ptdamp.service.control import strategies
from ptdamp.service.control.controller import Controller
from ptdamp.service.control.design import Command, ControllerDesign
from ptdamp.service.control.latches import Latch
from ptdamp.service.control.model import PlantParams
from ptdamp.service.control.safety import Fault

from .actuator import Actuator, LetGo, Report
from .oracle import ORACLE, TrueHoldLaw, true_holds
from .physics import DT, ENCODER, DEMAND, TICK, TRIGGER, RigPhysics, schedule
from .timing import crank_angles, engine_speeds

# every strategy of the controller, and two references: `ideal_timing`, `none` with the actuator
# updated at every t_k, a timing rather than a law (the paper's reference); and `oracle_hold`,
# timing_aware told each command's true hold (sim/oracle.py)
REFERENCES = ("ideal_timing", ORACLE)
METHODS = (*strategies.DAMPING, *REFERENCES)


@functools.lru_cache(maxsize=64)
def solved(plant: PlantParams, settings) -> ControllerDesign:
    """A design is solved once per process for each (plant, settings): the seeds and cases of a
    study share it, and a design is never changed by the controllers that run it."""
    return ControllerDesign.solve(plant, settings)


@dataclass
class RunResult:
    strategy: str
    e2: float  # ||y - r||_2 over 1 kHz samples of the whole run
    e2_late: float  # the same for t >= physics.LATE_FROM
    updates: int
    missed: int  # updates whose command the actuator never latched
    limited: int  # commands changed by the clamp or the slew limit
    late: int = 0  # updates latched after their latch instant
    # recorded only when asked: 1 kHz time series and the commands with their trace
    t: np.ndarray | None = None
    y: np.ndarray | None = None
    r: np.ndarray | None = None
    u: np.ndarray | None = None
    commands: list[Command] = field(default_factory=list)
    x_error: np.ndarray | None = None  # the filter's estimate less the true state, at each sample
    missed_at: list[float] = field(default_factory=list)  # planned latch instants of missed updates


def simulate(cfg: Config, method: str, events: np.ndarray, true_plant: PlantParams | None = None,
             noise_seed: int = 0, record: bool = False, tick_phase: float = 0.0, faults: str = "none",
             supervised: bool = True, feedback: bool = True) -> RunResult:
    """Run `method` (a controller strategy or a reference) on the crank `events`, with the
    actuator's timing `faults` drawn from `noise_seed`; `supervised` False switches the
    supervisor off, `feedback` False plays an actuator that sends no reports."""
    ideal, oracle = method == "ideal_timing", method == ORACLE
    settings = replace(cfg.controller, strategy="none" if ideal else "timing_aware" if oracle else method)
    if not supervised or oracle:
        settings = replace(settings, supervisor=replace(settings.supervisor, enabled=False))
    design = solved(cfg.plant, settings)
    sched = schedule(cfg, events, ideal, tick_phase=tick_phase)
    reports: list[tuple[int, int, Latch, float]] = []  # (grid index, event, latch kind, force), to come
    rig = RigPhysics(cfg, true_plant, noise_seed, int(np.count_nonzero(sched[:, 1] == ENCODER)))
    latch_delay = 0.0 if ideal else cfg.actuator.latch_delay
    # on the loop's own latch delay: the ideal timing latches at the tick itself
    spec = replace(cfg.actuator, latch_delay=latch_delay, faults="none" if ideal else faults)
    act = Actuator(spec, len(events), noise_seed, rig.u, grid=DT)
    if oracle:
        trig = sched[sched[:, 1] == TRIGGER, 0].tolist()
        fates = [act.plan.fate(n) for n in range(len(trig))]
        design = replace(design, law=TrueHoldLaw(cfg.plant, settings, true_holds(
            [(i + round(latch_delay / DT), None if f.missed else i + round(f.delay / DT)) for i, f in zip(trig, fates)],
            spec.command_timeout)))
    ctrl = Controller(design)
    # what each CrankTrigger frame carries; the ideal timing has no crank events
    crank = None if ideal else list(zip(crank_angles(events).tolist(), engine_speeds(events).tolist()))
    n_trig = 0
    commands: list[Command] = []
    x_error: list[np.ndarray] = []
    limited = 0

    def play(outcomes: list[LetGo | Report]) -> None:
        """The actuator's outcomes on the plant, each at its own instant, and its reports in
        the order the controller is to be told them."""
        for o in outcomes:
            if o.changes_force:
                rig.advance_to(o.t)
                rig.u = o.u
            if isinstance(o, Report):
                reports.append((o.t, o.event, o.latch, o.u))
        if outcomes:
            reports.sort()

    for index, kind in sched.tolist():
        play(act.advance(index))
        while feedback and reports and reports[0][0] <= index:
            at, event, how, u = reports.pop(0)
            ctrl.actuator(at * DT, event, u, how)
        rig.advance_to(index)
        t = index * DT
        if kind == ENCODER:
            ctrl.encoder(t, rig.encoder(t))
            if record:
                x_error.append(ctrl.estimator.x - rig.x)
        elif kind == DEMAND:
            ctrl.demand(t, rig.demand(t))
        elif kind == TICK:
            ctrl.tick(t)
        elif kind == TRIGGER:
            angle, speed = crank[n_trig] if crank else (None, None)
            cmd = ctrl.update(round((t + latch_delay) / DT) * DT, angle, speed, event=n_trig % 256)
            ctrl.answered(n_trig % 256, t, t)  # offline the answer takes no time
            act.trigger(n_trig, index)
            play(act.command(n_trig % 256, cmd.u, index))
            n_trig += 1
            limited += bool(cmd.faults & (Fault.CLAMPED | Fault.SLEW_LIMITED))
            if record:
                commands.append(cmd)
        else:
            play(act.latch_instant(index))
    e2, e2_late = rig.norms()
    result = RunResult(method, e2, e2_late, act.tally.updates, act.tally.missed, limited, act.tally.late)
    if record:
        n = rig.n
        result.t, result.y, result.r, result.u, result.commands = rig.t[:n], rig.y[:n], rig.r[:n], rig.u_log[:n], commands
        result.x_error, result.missed_at = np.array(x_error), [i * DT for i in act.missed_at]
    return result

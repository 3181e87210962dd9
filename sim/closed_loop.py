"""One offline run: the rig's physics and the shipped Controller, on the simulation's clock.

Events at the same instant are ordered by a fixed rule (physics.schedule): the encoder
samples first, then the demand, the SDC tick, a crank trigger, and last the actuator latch.
The actuator plays the timing faults of sim/actuator.py, as the virtual rig does on the bus,
and reports each update to the controller as the rig's ActuatorFeedback frame does: at the
latch instant, or for a missed update when its latch window closes.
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

from .actuator import FaultPlan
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
    act = cfg.actuator
    reports: list[tuple[int, int, int, float]] = []  # (grid index, event, latch kind, force)
    late: list[tuple[int, int, float]] = []  # (grid index, event, force) of late latches to come
    rig = RigPhysics(cfg, true_plant, noise_seed, int(np.count_nonzero(sched[:, 1] == ENCODER)))
    latch_delay = 0.0 if ideal else cfg.actuator.latch_delay
    # on the loop's own latch delay: the ideal timing latches at the tick itself
    plan = FaultPlan("none" if ideal else faults, len(events), noise_seed, latch_delay, act.latch_window)
    if oracle:
        trig = sched[sched[:, 1] == TRIGGER, 0].tolist()
        fates = [plan.fate(n) for n in range(len(trig))]
        design = replace(design, law=TrueHoldLaw(cfg.plant, settings, true_holds(
            [(i + round(latch_delay / DT), None if f.missed else i + round(f.delay / DT)) for i, f in zip(trig, fates)],
            act.command_timeout)))
    ctrl = Controller(design)
    # what each CrankTrigger frame carries; the ideal timing has no crank events
    crank = None if ideal else list(zip(crank_angles(events).tolist(), engine_speeds(events).tolist()))
    n_trig = 0
    pending: list[tuple[int, Command]] = []
    commands: list[Command] = []
    x_error: list[np.ndarray] = []
    missed_at: list[float] = []
    updates = limited = n_late = 0
    # the actuator lets go after command_timeout without a latch, as the rig's does: only a
    # fault plan's run of misses is that long
    timeout_ticks, last_latch = int(round(act.command_timeout / DT)), 0

    def latch(index: int, event: int, u: float, kind: Latch) -> None:
        nonlocal updates, n_late, last_latch
        rig.advance_to(index)
        rig.u = u
        last_latch = index
        updates += 1
        n_late += kind == Latch.LATE
        reports.append((index, event, kind, u))
        reports.sort()

    for index, kind in sched.tolist():
        while late and late[0][0] <= index:  # a late latch falls between two events
            latch(*late.pop(0), Latch.LATE)
        if index > last_latch + timeout_ticks and rig.u != 0.0:
            rig.advance_to(last_latch + timeout_ticks)
            rig.u = 0.0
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
            pending.append((n_trig, cmd))
            n_trig += 1
            limited += bool(cmd.faults & (Fault.CLAMPED | Fault.SLEW_LIMITED))
            if record:
                commands.append(cmd)
        else:  # the latch instant of the oldest open update: its fate says what happens
            n, cmd = pending.pop(0)
            fate = plan.fate(n)
            trig = index - int(round(latch_delay / DT))
            if fate.missed:  # reported when its window closes, with the force held
                missed_at.append(index * DT)
                reports.append((trig + int(round(act.latch_window / DT)), n % 256, Latch.MISSED, rig.u))
                reports.sort()
            elif fate.late(latch_delay):
                late.append((trig + int(round(fate.delay / DT)), n % 256, cmd.u))
                late.sort()
            else:
                latch(index, n % 256, cmd.u, Latch.ON_TIME)
    e2, e2_late = rig.norms()
    # a trigger whose command never reached the actuator, the ones still waiting for a latch
    # instant past the end of the run aside
    missed = n_trig - updates - len(pending) - len(late)
    result = RunResult(method, e2, e2_late, updates, missed, limited, n_late)
    if record:
        n = rig.n
        result.t, result.y, result.r, result.u, result.commands = rig.t[:n], rig.y[:n], rig.r[:n], rig.u_log[:n], commands
        result.x_error, result.missed_at = np.array(x_error), missed_at
    return result

"""One offline run: the rig's physics and the shipped Controller, on the simulation's clock.

Events at the same instant are ordered by a fixed rule (physics.schedule): the encoder
samples first, then the demand, the SDC tick, a crank trigger, and last the actuator latch.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ptdamp.service.config import Config
from ptdamp.service.control import strategies
from ptdamp.service.control.controller import Command, Controller
from ptdamp.service.control.model import PlantParams
from ptdamp.service.control.safety import Fault

from .physics import DT, ENCODER, DEMAND, TICK, TRIGGER, RigPhysics, schedule
from .timing import crank_angles, engine_speeds

# every strategy of the controller, and `ideal_timing`: `none` with the actuator updated at every
# t_k, a timing rather than a law (the paper's reference)
METHODS = (*strategies.NAMES, "ideal_timing")


@dataclass
class RunResult:
    strategy: str
    e2: float  # ||y - r||_2 over 1 kHz samples of the whole run
    e2_late: float  # the same for t >= physics.LATE_FROM
    updates: int
    missed: int  # updates whose command the actuator never latched
    limited: int  # commands changed by the clamp or the slew limit
    # recorded only when asked: 1 kHz time series and the commands with their trace
    t: np.ndarray | None = None
    y: np.ndarray | None = None
    r: np.ndarray | None = None
    u: np.ndarray | None = None
    commands: list[Command] = field(default_factory=list)


def simulate(cfg: Config, method: str, events: np.ndarray, true_plant: PlantParams | None = None,
             noise_seed: int = 0, record: bool = False, tick_phase: float = 0.0) -> RunResult:
    """Run `method` (a controller strategy or `ideal_timing`) on the crank `events`."""
    ideal = method == "ideal_timing"
    ctrl = Controller.from_settings(cfg.plant, replace(cfg.controller, strategy="none" if ideal else method))
    sched = schedule(cfg, events, ideal, tick_phase=tick_phase)
    rig = RigPhysics(cfg, true_plant, noise_seed, int(np.count_nonzero(sched[:, 1] == ENCODER)))
    latch_delay = 0.0 if ideal else cfg.actuator.latch_delay
    # what each CrankTrigger frame carries; the ideal timing has no crank events
    crank = None if ideal else list(zip(crank_angles(events).tolist(), engine_speeds(events).tolist()))
    n_trig = 0
    pending: list[Command] = []
    commands: list[Command] = []
    updates = limited = 0
    for index, kind in sched:
        rig.advance_to(index)
        t = index * DT
        if kind == ENCODER:
            ctrl.encoder(t, rig.encoder(t))
        elif kind == DEMAND:
            ctrl.demand(t, rig.demand(t))
        elif kind == TICK:
            ctrl.tick(t)
        elif kind == TRIGGER:
            angle, speed = crank[n_trig] if crank else (None, None)
            cmd = ctrl.update(round((t + latch_delay) / DT) * DT, angle, speed)
            n_trig += 1
            pending.append(cmd)
            limited += bool(cmd.faults & (Fault.CLAMPED | Fault.SLEW_LIMITED))
            if record:
                commands.append(cmd)
        else:  # the actuator latches the command answering its trigger
            rig.u = pending.pop(0).u
            updates += 1
    e2, e2_late = rig.norms()
    # a trigger whose command never reached the actuator, the ones still waiting for a latch
    # instant past the end of the run aside
    missed = n_trig - updates - len(pending)
    result = RunResult(method, e2, e2_late, updates, missed, limited)
    if record:
        n = rig.n
        result.t, result.y, result.r, result.u, result.commands = rig.t[:n], rig.y[:n], rig.r[:n], rig.u_log[:n], commands
    return result

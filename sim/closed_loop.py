"""One offline run: the true plant, the encoder, the actuator and the shipped Controller.

Time runs on an integer grid of 0.1 ms so that events at the same instant are ordered by a
fixed rule, never by float round-off: the encoder samples first, then the demand, the SDC
tick, a crank trigger, and last the actuator latch. The plant is advanced exactly between
events with the latched force held.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from service.config import Config
from service.control.controller import Command, Controller
from service.control.safety import Fault
from service.control.model import XB, ExactStepper, PlantParams, equilibrium
from service.control.reference import ReferenceModel

from . import scenario as scenario_mod

DT = 1e-4  # the plant's grid
LATE_FROM = 2.5  # s: the residual shuffle after the tip-in
METHODS = ("open_loop", "none", "prediction", "linear", "four_rule", "six_rule", "ideal_timing")

_ENCODER, _DEMAND, _TICK, _TRIGGER, _LATCH = range(5)


@dataclass
class RunResult:
    strategy: str
    e2: float  # ||y - r||_2 over 1 kHz samples of the whole run
    e2_late: float  # the same for t >= LATE_FROM
    updates: int
    missed: int
    limited: int  # commands changed by the clamp or the slew limit
    # recorded only when asked: 1 kHz time series and the commands with their trace
    t: np.ndarray | None = None
    y: np.ndarray | None = None
    r: np.ndarray | None = None
    u: np.ndarray | None = None
    commands: list[Command] = field(default_factory=list)


def error_norms(t: np.ndarray, y: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    e = y - r
    late = t >= LATE_FROM - 1e-9
    return float(math.sqrt(np.dot(e, e))), float(math.sqrt(np.dot(e[late], e[late])))


def _schedule(cfg: Config, events: np.ndarray, ideal: bool) -> np.ndarray:
    """(tick, kind) rows, sorted by tick then kind."""
    n_end = int(round(cfg.scenario.duration / DT))
    every = lambda period: np.arange(0, n_end, max(1, int(round(period / DT))))
    h_ticks = every(cfg.controller.period)
    rows = [np.column_stack([every(1.0 / cfg.encoder.rate), np.full(len(every(1.0 / cfg.encoder.rate)), _ENCODER)]),
            np.column_stack([every(1.0 / cfg.scenario.demand_rate),
                             np.full(len(every(1.0 / cfg.scenario.demand_rate)), _DEMAND)]),
            np.column_stack([h_ticks, np.full(len(h_ticks), _TICK)])]
    if ideal:
        trig = h_ticks
        latch = h_ticks
    else:
        trig = np.round(events / DT).astype(int)
        trig = trig[trig < n_end]
        latch = trig + int(round(cfg.actuator.latch_delay / DT))
    rows.append(np.column_stack([trig, np.full(len(trig), _TRIGGER)]))
    rows.append(np.column_stack([latch, np.full(len(latch), _LATCH)]))
    sched = np.vstack(rows).astype(int)
    sched = sched[sched[:, 0] < n_end]
    return sched[np.lexsort((sched[:, 1], sched[:, 0]))]


def simulate(cfg: Config, method: str, events: np.ndarray, true_plant: PlantParams | None = None,
             noise_seed: int = 0, record: bool = False) -> RunResult:
    """Run `method` (a controller strategy or `ideal_timing`) on the crank `events`."""
    ideal = method == "ideal_timing"
    settings = replace(cfg.controller, strategy="none" if ideal else method)
    ctrl = Controller(cfg.plant, settings)
    plant = true_plant or cfg.plant
    stepper = ExactStepper(plant, DT)
    spec = cfg.scenario
    rng = np.random.default_rng(noise_seed)
    q = cfg.encoder.resolution

    f0 = scenario_mod.demand(spec, 0.0)
    x = equilibrium(plant, f0)
    u_applied = f0
    target = ReferenceModel(plant.K_B, cfg.controller.reference_frequency)
    target.reset(0.0, f0)
    sched = _schedule(cfg, events, ideal)
    n_samples = int(np.count_nonzero(sched[:, 1] == _ENCODER))
    ts, ys, rs, us = (np.empty(n_samples) for _ in range(4))
    pending: list[Command] = []
    commands: list[Command] = []
    i_sample = 0
    updates = limited = 0
    tick_now = 0
    for tick, kind in sched:
        if tick > tick_now:
            x = stepper.advance(x, u_applied, tick - tick_now)
            tick_now = tick
        t = tick * DT
        if kind == _ENCODER:
            f_true = scenario_mod.demand(spec, t)
            target.demand(t, f_true)
            ts[i_sample], ys[i_sample], rs[i_sample], us[i_sample] = t, x[XB], target.at(t), u_applied
            i_sample += 1
            meas = x[XB] + rng.normal(0.0, cfg.encoder.noise)
            ctrl.encoder(t, round(meas / q) * q if q > 0 else meas)
        elif kind == _DEMAND:
            ctrl.demand(t, scenario_mod.demand(spec, t))
        elif kind == _TICK:
            ctrl.tick(t)
        elif kind == _TRIGGER:
            latch_t = t if ideal else t + cfg.actuator.latch_delay
            cmd = ctrl.update(round(latch_t / DT) * DT)
            pending.append(cmd)
            limited += bool(cmd.faults & (Fault.CLAMPED | Fault.SLEW_LIMITED))
            if record:
                commands.append(cmd)
        else:  # the actuator latches the command answering its trigger
            u_applied = pending.pop(0).u
            updates += 1
    e2, e2_late = error_norms(ts, ys, rs)
    result = RunResult(method, e2, e2_late, updates, 0, limited)
    if record:
        result.t, result.y, result.r, result.u, result.commands = ts, ys, rs, us, commands
    return result

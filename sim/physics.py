"""The rig's side of every run: the true plant, the body encoder, the test sequencer's demand
and the metric, on one integer grid of 0.1 ms.

The offline closed loop and the simulator on the bus both play the rig through this class
and the same event schedule, so a number over the bus and a number offline differ only by
what the bus and the real clock do to the controller.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from ptdamp.service.config import Config, ScenarioSpec
from ptdamp.service.control.model import XB, ExactStepper, PlantParams, equilibrium
from ptdamp.service.control.reference import ReferenceModel

from . import scenario

DT = 1e-4  # the plant's grid
LATE_FROM = 2.5  # s: the residual shuffle after the tip-in
JUMPS_AHEAD = 40  # whole jumps computed at once under a held force: about one crank period

ENCODER, DEMAND, TICK, TRIGGER, LATCH = range(5)  # the order of events at the same instant


def schedule(cfg: Config, events: np.ndarray, ideal: bool = False, ticks: bool = True,
             tick_phase: float = 0.0) -> np.ndarray:
    """(grid index, kind) rows sorted by time, then kind. With `ideal` the actuator updates at
    every SDC tick instead of at the crank events; `ticks` adds the controller's own ticks
    (the offline loop calls them; on the bus the daemon keeps its own clock), the first at
    `tick_phase`: a service on the bus ticks at whatever phase its start gave it."""
    n_end = int(round(cfg.scenario.duration / DT))

    def every(period: float, kind: int, start: int = 0) -> np.ndarray:
        idx = np.arange(start, n_end, max(1, int(round(period / DT))))
        return np.column_stack([idx, np.full(len(idx), kind)])

    h_idx = every(cfg.controller.period, TICK, int(round(tick_phase / DT)))[:, 0]
    rows = [every(1.0 / cfg.encoder.rate, ENCODER), every(1.0 / cfg.scenario.demand_rate, DEMAND)]
    if ticks:
        rows.append(np.column_stack([h_idx, np.full(len(h_idx), TICK)]))
    if ideal:
        trig = latch = h_idx
    else:
        trig = np.round(events / DT).astype(int)
        trig = trig[trig < n_end]
        latch = trig + int(round(cfg.actuator.latch_delay / DT))
    rows += [np.column_stack([trig, np.full(len(trig), TRIGGER)]),
             np.column_stack([latch, np.full(len(latch), LATCH)])]
    sched = np.vstack(rows).astype(int)
    sched = sched[sched[:, 0] < n_end]
    return sched[np.lexsort((sched[:, 1], sched[:, 0]))]


def error_norms(t: np.ndarray, y: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    e = y - r
    late = t >= LATE_FROM - 1e-9
    return float(math.sqrt(np.dot(e, e))), float(math.sqrt(np.dot(e[late], e[late])))


class RigPhysics:
    def __init__(self, cfg: Config, plant: PlantParams | None, noise_seed: int, n_samples: int):
        self.cfg = cfg
        self.plant = plant or cfg.plant
        self.stepper = ExactStepper(self.plant, DT)
        # the encoder's noise drawn at once: the stream of one draw per sample, bit for bit
        self.noise = np.random.default_rng(noise_seed).normal(0.0, cfg.encoder.noise, n_samples).tolist()
        f0 = scenario.demand(cfg.scenario, 0.0)
        self.x = equilibrium(self.plant, f0)
        self._u = f0
        # the states at the next whole jumps under the force held, computed a batch at a time
        # (ExactStepper.hold): the force changes only at latches, every 30 ms or so, and a
        # jump at a time was a sixth of a run's cost. (the index it starts from, the states)
        self._ahead: tuple[int, np.ndarray] | None = None
        self.index = 0
        self.t, self.y, self.u_log = (np.empty(n_samples) for _ in range(3))
        self.n = 0

    @property
    def u(self) -> float:
        """The force the actuator holds."""
        return self._u

    @u.setter
    def u(self, force: float) -> None:
        if force != self._u:
            self._u, self._ahead = force, None

    def advance_to(self, index: int) -> None:
        """Whole jumps on the jump grid come from the batch ahead; the pieces off that grid
        (a latch between two samples) are stepped as they come."""
        jump = self.stepper.max_jump
        while index > self.index:
            off_grid = -self.index % jump
            if off_grid or index - self.index < jump:
                n = min(index - self.index, off_grid or jump)
                self.x = self.stepper.advance(self.x, self._u, n)
                self.index += n
                self._ahead = None
                continue
            if self._ahead is None:  # dropped by any step off the batch and by a new force
                self._ahead = (self.index, self.stepper.hold(self.x, self._u, JUMPS_AHEAD))
            start, states = self._ahead
            taken = (self.index - start) // jump  # of the batch, before this call
            k = min((index - self.index) // jump, len(states) - taken)
            self.x = states[taken + k - 1]
            self.index += k * jump
            if taken + k == len(states):
                self._ahead = None

    def demand(self, t: float) -> float:
        return scenario.demand(self.cfg.scenario, t)

    def encoder(self, t: float) -> float:
        """Record the metric sample at t and return what the encoder reports: X_B with noise,
        quantised to its counts."""
        i, x_b = self.n, float(self.x[XB])
        self.t[i], self.y[i], self.u_log[i] = t, x_b, self._u
        self.n += 1
        q = self.cfg.encoder.resolution
        meas = x_b + self.noise[i]
        return round(meas / q) * q if q > 0 else meas

    @property
    def r(self) -> np.ndarray:
        """The metric's target at each sample taken (read-only)."""
        return target_track(self.cfg.scenario, self.plant.K_B, self.cfg.controller.reference_frequency,
                            self.t[:self.n].tobytes())

    def norms(self) -> tuple[float, float]:
        return error_norms(self.t[:self.n], self.y[:self.n], self.r)


@functools.lru_cache(maxsize=16)
def target_track(spec: ScenarioSpec, k_b: float, frequency: float, times: bytes) -> np.ndarray:
    """The target r at each sample instant, the demand sampled there as the controller's
    reference takes it.

    It is the scenario's alone, the same for every run of a study on one plant, so a worker
    computes it once instead of in every run (it was a sixth of a run's cost, sample by sample).
    """
    target = ReferenceModel(k_b, frequency)
    target.reset(0.0, scenario.demand(spec, 0.0))
    track = []
    for t in np.frombuffer(times).tolist():
        target.demand(t, scenario.demand(spec, t))
        track.append(target.at(t))
    out = np.array(track)
    out.flags.writeable = False
    return out

"""Identification where the truth is known: the virtual rig plays a plant the service's model
is not, an excitation run is recorded over the bus, `ptdamp identify`'s fit is judged against
the rig's plant, and a controller designed on it against one designed on the truth
(docs/identification.md, "How well it identifies"; bench/identify_accuracy.py prints it)."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import ActuatorFeedbackOut, EncoderSample, TorqueOut, Trigger
from ptdamp.drivers.record import Recorder
from ptdamp.service.config import Config
from ptdamp.service.control.latches import Latch
from ptdamp.service.control.model import PlantParams

from ..closed_loop import simulate
from ..demo import run_over_bus
from ..study import PLANTS, noise_seed
from ..timing import crank_events
from . import from_log, report
from .fit import FitSettings

# the study's robustness plants, and plants of this trial's own: each parameter the fit
# identifies moved by up to +-40 % from the model
OWN = {
    "mixed_A": {"M_B": 1.3, "M_E": 0.7, "K_D": 1.35, "K_B": 0.75, "C_B": 1.4, "C_D": 0.6, "delta": 0.6},
    "mixed_B": {"M_B": 0.65, "M_E": 1.4, "K_D": 0.7, "K_B": 1.25, "C_B": 0.65, "C_D": 1.4, "delta": 1.4},
    "mixed_C": {"M_B": 1.15, "M_E": 1.2, "K_D": 0.8, "K_B": 1.4, "C_B": 0.8, "C_D": 1.3, "delta": 0.75},
}
TRIAL_PLANTS = {**{k: v for k, v in PLANTS.items() if k != "nominal"}, **OWN}
# the bounds: relative for the masses, stiffnesses and the body damper, the shaft damper,
# and the play in encoder counts
TIGHT, LOOSE = ("M_B", "M_E", "K_D", "K_B", "C_B"), ("C_D",)
TIGHT_TOL, LOOSE_TOL = 0.03, 0.10


def excitation(cfg: Config, seed: int) -> Config:
    """The excitation run's configuration: a different plateau sequence and crank timing per seed."""
    return replace(cfg, controller=replace(cfg.controller, strategy="excite",
                                           excite=replace(cfg.controller.excite, seed=seed)),
                   scenario=replace(cfg.scenario, seed=seed))


def record(cfg: Config, truth: PlantParams, seed: int, workdir: Path, reuse: bool = False) -> Path:
    """An excitation run over udp_multicast against a rig playing `truth`: the service's own
    record (with `reuse`, the one an earlier trial left in `workdir`)."""
    workdir.mkdir(parents=True, exist_ok=True)
    log = workdir / f"excite-{seed}.log"
    if reuse and log.exists():
        return log
    run_over_bus(excitation(cfg, seed), "excite", "nominal", None, workdir, service_record=log, true_plant=truth)
    return log


@dataclass
class Judged:
    plant: str
    truth: PlantParams
    result: report.Identification
    seconds: float  # wall time of the identification

    def error(self, name: str) -> float:
        return getattr(self.result.fit.plant, name) / getattr(self.truth, name) - 1.0

    def inside(self, name: str) -> bool:
        u, fit = self.result.uncertainty, self.result.fit
        if name == "delta":
            lo, hi = self.result.play or (math.nan, math.nan)
        else:
            i = u.names.index(name)
            lo, hi = u.low[i], u.high[i]
        return bool(lo <= getattr(self.truth, name) <= hi)

    def play_counts(self, resolution: float) -> float:
        return (self.result.fit.plant.delta - self.truth.delta) / resolution

    def passes(self, resolution: float) -> dict[str, bool]:
        out = {n: abs(self.error(n)) <= TIGHT_TOL for n in TIGHT if n in self.result.fit.names}
        out.update({n: abs(self.error(n)) <= LOOSE_TOL for n in LOOSE if n in self.result.fit.names})
        if "delta" in self.result.fit.names:
            out["delta"] = abs(self.play_counts(resolution)) <= 1.0
        return out


def design_comparison(cfg: Config, truth: PlantParams, designs: dict[str, PlantParams], strategy: str,
                      cases, seeds: int) -> dict[str, np.ndarray]:
    """e2 of `strategy` on the true plant for each design, paired: the same crank timing, noise
    and tick phase per (case, seed)."""
    from ..study import RunSpec, tick_phase

    out = {name: [] for name in designs}
    for case in cases:
        for seed in range(seeds):
            events = crank_events(case, cfg.scenario.duration, seed)
            phase = tick_phase(RunSpec(strategy, case, seed, cfg.controller.period, "nominal"))
            for name, plant in designs.items():
                out[name].append(simulate(replace(cfg, plant=plant), strategy, events, truth,
                                          noise_seed(case, seed), tick_phase=phase).e2)
    return {k: np.array(v) for k, v in out.items()}


def paired_ratio(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """mean(a) / mean(b) - 1 with a 95 % interval of the paired mean difference, relative to mean(b)."""
    d = a - b
    half = 1.96 * float(np.std(d, ddof=1)) / math.sqrt(len(d))
    base = float(np.mean(b))
    return float(np.mean(d)) / base, (float(np.mean(d)) - half) / base, (float(np.mean(d)) + half) / base


def judge(cfg: Config, name: str, factors: dict[str, float], workdir: Path, settings: FitSettings = FitSettings(),
          estimation_seed: int = 1, validation_seed: int = 2, reuse: bool = False) -> Judged:
    import time

    truth = cfg.plant.scaled(**factors)
    logs = [record(cfg, truth, estimation_seed, workdir / name, reuse)]
    held_out = [record(cfg, truth, validation_seed, workdir / name, reuse)]
    t = time.monotonic()
    result = report.run([from_log.experiment(str(p), cfg) for p in logs], cfg, settings,
                        [from_log.experiment(str(p), cfg) for p in held_out])
    return Judged(name, truth, result, time.monotonic() - t)


T0 = 1_797_900_000.0  # an epoch stamp, as a log holds


def offline_log(path: Path, cfg: Config, truth, seed: int = 0, late_us: float = 300.0, drop: tuple[int, ...] = (),
                feedback: bool = True, triggers: bool = False, idle: bool = False, encoder: bool = True) -> Path:
    """The log of an excitation run of `cfg` on `truth` (offline, no timing faults): every
    encoder sample (but the `drop` ones) and one ActuatorFeedback per latch, each stamped late by
    an exponential lateness of mean `late_us`; optionally the crank triggers; `idle` sends the
    demand alone (an idle rig)."""
    rng = np.random.default_rng(seed + 99)
    run_cfg = replace(cfg, controller=replace(cfg.controller, strategy="open_loop" if idle else "excite"))
    res = simulate(run_cfg, run_cfg.controller.strategy, crank_events(cfg.scenario.case, cfg.scenario.duration, seed),
                   truth, noise_seed=seed, record=True)
    q, noise = cfg.encoder.resolution, cfg.encoder.noise
    y = np.round((res.y + rng.normal(0.0, noise, len(res.y))) / q) * q
    codec, service = Codec(RIG_RX, RIG_TX), Codec(CONTROLLER_RX, CONTROLLER_TX)
    out: list[tuple[float, Frame]] = []
    late = lambda: float(rng.exponential(late_us * 1e-6))
    if encoder:
        for i, (t, x) in enumerate(zip(res.t, y)):
            if i not in drop:
                out += [(T0 + t + late(), f) for f in codec.frames(EncoderSample(t, float(x)))]
    previous = 0.0
    for n, c in enumerate(res.commands):
        if feedback:
            fb = ActuatorFeedbackOut(c.u, n % 256, Latch.ON_TIME, round(c.t - previous, 4))
            out.append((T0 + c.t + late(), codec.pack(fb)))
        if triggers:
            t_trig = c.t - cfg.actuator.latch_delay
            out += [(T0 + t_trig + late(), f) for f in codec.frames(Trigger(t_trig, 0.0, 1000.0,
                                                                             cfg.actuator.latch_delay, n % 256))]
            out.append((T0 + t_trig + 3e-4 + late(), service.pack(TorqueOut(c.u, 1, n % 256))))
        previous = c.t
    rec = Recorder(str(path))
    for t, f in sorted(out, key=lambda x: x[0]):
        rec.write(replace(f, timestamp=round(t, 6)), rx=True)
    rec.close()
    return path

"""Bus logs for the identification tests, written as the rig's record would hold them, from an
offline excitation run: the encoder's frames and the actuator's reports, with the recorder's
lateness on their stamps. Fast and exact where a run over the bus is neither."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import ActuatorFeedbackOut, EncoderSample, TorqueOut, Trigger
from ptdamp.drivers.record import Recorder
from ptdamp.service.config import Config, load
from ptdamp.sim.closed_loop import simulate
from ptdamp.sim.timing import crank_events

ROOT = Path(__file__).resolve().parent.parent
EXCITE = ROOT / "configs" / "excite.toml"
T0 = 1_797_900_000.0  # an epoch stamp, as a log holds


def excite_config(seed: int = 0, duration: float | None = None) -> Config:
    cfg = load(EXCITE)
    x = replace(cfg.controller.excite, seed=seed, **({"duration": duration - 2.0} if duration else {}))
    sc = replace(cfg.scenario, seed=seed, **({"duration": duration} if duration else {}))
    return replace(cfg, controller=replace(cfg.controller, excite=x), scenario=sc)


def write_log(path: Path, cfg: Config, truth, seed: int = 0, late_us: float = 300.0, drop: tuple[int, ...] = (),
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
            fb = ActuatorFeedbackOut(c.u, n % 256, 0, round(c.t - previous, 4))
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

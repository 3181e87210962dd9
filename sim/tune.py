"""Automatic tuning: the design parameters the paper leaves to hand, fitted to the study.

The objective is the study's own number: the mean ||e||_2 over timing cases x robustness
plants x actuator timing faults (each cell averaged over its seeds first), with a penalty on
commands the safety limits had to change (clamped or slew-limited), a far heavier one on runs
that ran away into the limits, and, when faults are tuned on, one as heavy on every cell worse
than open loop: a design tuned fault-free alone met the misses with a gain three times stiffer
than the hand-tuned one and came out worse than no controller in a fault cell (docs/results.md, "Automatic
tuning"), which would break the supervisor's promise. An update the fault plan drops is the
actuator's, not the design's, so it is not penalised. Every candidate is run on the same seeds,
timings, noise and fault plans (common random numbers), so the objective is a deterministic
function Nelder-Mead can search. Knobs are searched in a unit cube (log-scaled where the range
spans decades).

The tuned design is then judged on seeds it was not fitted to, paired against the hand-tuned
one: the table says what the tuning bought outside its own training set, with its spread.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from statistics import mean

import numpy as np
from scipy.optimize import minimize

from ptdamp.service.config import Config, as_dict, from_dict
from ptdamp.service.control import strategies

from . import study

PENALTY = 10.0  # J = mean ||e||_2 x (1 + PENALTY x fraction of limited commands) ...
RUNAWAY_PENALTY = 100.0  # ... x (1 + RUNAWAY_PENALTY x fraction of runs that ran away)
# ... x (1 + OPEN_LOOP_PENALTY x the mean over cells of how far (relative) a cell is above open loop)
OPEN_LOOP_PENALTY = 100.0
VALIDATION_FIRST_SEED = 100  # validation seeds start here: never the ones tuned on
INITIAL_STEP = 0.1  # of the unit cube, for the first simplex
# A run with this share of its commands clamped or slew-limited has left linear control. The
# objective punishes it hard and the validation table names it: a tuned timing_aware that sat on
# this edge ran away in 10 of 336 study runs on seeds the search had not seen (docs/results.md).
RUNAWAY_LIMITED = 0.1


def ran_away(row: dict) -> bool:
    return row["limited"] >= RUNAWAY_LIMITED * max(row["updates"], 1)


@dataclass(frozen=True)
class Knob:
    section: str
    field: str
    low: float
    high: float
    log: bool

    def value(self, z: float) -> float:
        if z <= 0.0 or z >= 1.0:  # the bounds exactly, not a rounding error past them
            return self.low if z <= 0.0 else self.high
        if self.log:
            return float(math.exp(math.log(self.low) + z * (math.log(self.high) - math.log(self.low))))
        return float(self.low + z * (self.high - self.low))

    def unit(self, v: float) -> float:
        if self.log:
            z = (math.log(v) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        else:
            z = (v - self.low) / (self.high - self.low)
        return min(max(z, 0.0), 1.0)


# r_u stays at its value: the H2 problem is unchanged by scaling all three weights together.
KNOBS: dict[str, Knob] = {
    "v_max": Knob("controller", "v_max", 0.002, 0.5, True),
    "q_xb": Knob("weights", "q_xb", 1e5, 1e10, True),
    "q_vb": Knob("weights", "q_vb", 1.0, 1e7, True),
    "trust": Knob("timing_aware", "trust", 0.0, 1.0, False),
}
TUNABLE = strategies.TUNABLE
assert {k for s in TUNABLE for k in strategies.spec(s).knobs} <= KNOBS.keys(), "every strategy knob is a KNOB"


def knobs_for(strategy: str) -> tuple[str, ...]:
    """The strategy's own parameters (v_max for the fuzzy speed input, trust for timing_aware)
    and the H2 weights every feedback strategy shares, as the strategy table says."""
    return strategies.spec(strategy).knobs


@dataclass(frozen=True)
class TuneJob:
    strategy: str
    knobs: tuple[str, ...]
    cases: tuple[int, ...]
    seeds: int
    plants: tuple[str, ...]
    period: float
    maxfev: int
    validate_seeds: int
    faults: tuple[str, ...] = ("none",)

    @property
    def faulted(self) -> bool:
        """Timing faults are tuned on, so every cell is held to open loop."""
        return self.faults != ("none",)


@dataclass
class Evaluation:
    values: dict[str, float]
    objective: float
    mean_e2: float
    limited_fraction: float


@dataclass
class TuneResult:
    job: TuneJob
    before: Config
    after: Config
    history: list[Evaluation] = field(default_factory=list)
    validation: list[dict] = field(default_factory=list)
    runs: int = 0
    wall: float = 0.0  # s, the search and the validation


def with_values(cfg: Config, values: dict[str, float]) -> Config:
    """`cfg` with knob values set, validated like a file (a value out of range is an error)."""
    data = as_dict(cfg)
    for name, v in values.items():
        knob = KNOBS[name]
        data[knob.section][knob.field] = v
    return from_dict(data, cfg.path)


def current(cfg: Config, name: str) -> float:
    knob = KNOBS[name]
    return float(as_dict(cfg)[knob.section][knob.field])


def cell_means(rows: list[dict]) -> dict[tuple, float]:
    """Mean ||e||_2 per (plant, period, case, fault) cell, over its seeds."""
    cells: dict[tuple, list[float]] = {}
    for r in rows:
        cells.setdefault((r["plant"], r["period"], r["case"], r["fault"]), []).append(r["e2"])
    return {k: mean(v) for k, v in cells.items()}


def objective(rows: list[dict], open_loop: dict[tuple, float] | None = None) -> tuple[float, float, float]:
    """(J, mean ||e||_2 over the cells, fraction of limited commands). `open_loop`, the open-loop
    cell means on the same seeds, adds the penalty on cells above them."""
    cells = cell_means(rows)
    e2 = mean(cells.values())
    frac = sum(r["limited"] for r in rows) / max(sum(r["updates"] for r in rows), 1)
    runaway = sum(map(ran_away, rows)) / len(rows)
    above = mean(max(0.0, e / open_loop[k] - 1.0) for k, e in cells.items()) if open_loop else 0.0
    return (e2 * (1.0 + PENALTY * frac) * (1.0 + RUNAWAY_PENALTY * runaway) * (1.0 + OPEN_LOOP_PENALTY * above),
            e2, frac)


def _specs(job: TuneJob, seeds: int, first_seed: int, methods) -> list[study.RunSpec]:
    return study.specs(job.cases, seeds, [job.period], job.plants, methods, first_seed=first_seed, faults=job.faults)


def tune(cfg: Config, job: TuneJob, executor: Executor, log=print) -> TuneResult:
    started = time.perf_counter()
    before = replace(cfg, controller=replace(cfg.controller, strategy=job.strategy, period=job.period))
    train = _specs(job, job.seeds, 0, [job.strategy])
    result = TuneResult(job, before, before)
    cache: dict[tuple, float] = {}
    open_loop = None
    if job.faulted:  # the bar every fault cell must stay under, on the training seeds
        rows = study.run_study(before, _specs(job, job.seeds, 0, ["open_loop"]), executor, progress=False)
        result.runs += len(rows)
        open_loop = cell_means(rows)

    def f(z: np.ndarray) -> float:
        values = {k: KNOBS[k].value(float(zi)) for k, zi in zip(job.knobs, z)}
        key = tuple(round(min(max(float(zi), 0.0), 1.0), 9) for zi in z)  # a point Nelder-Mead revisits
        if key not in cache:
            rows = study.run_study(with_values(before, values), train, executor, progress=False)
            result.runs += len(rows)
            j, e2, frac = objective(rows, open_loop)
            cache[key] = j
            result.history.append(Evaluation(values, j, e2, frac))
            log(f"  {len(result.history):3d}  J {j:.5f}  mean ||e||_2 {e2:.5f}  limited {100 * frac:.2f} %  " +
                "  ".join(f"{k} {v:.4g}" for k, v in values.items()))
        return cache[key]

    z0 = np.array([KNOBS[k].unit(current(before, k)) for k in job.knobs])
    simplex = [z0] + [np.clip(z0 + INITIAL_STEP * (1 if z0[i] <= 0.5 else -1) * np.eye(len(z0))[i], 0, 1)
                      for i in range(len(z0))]
    minimize(f, z0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(z0),
             options={"maxfev": job.maxfev, "initial_simplex": np.array(simplex), "xatol": 0.005, "fatol": 1e-6})
    best = min(result.history, key=lambda e: e.objective)
    result.after = with_values(before, best.values)
    if job.validate_seeds:
        bar = ["open_loop"] if open_loop else []  # the bar of the fault cells, on the fresh seeds too
        check = _specs(job, job.validate_seeds, VALIDATION_FIRST_SEED, [job.strategy, f"{job.strategy}@tuned", *bar])
        result.validation = study.run_study(before, check, executor, variants={f"{job.strategy}@tuned": result.after},
                                            progress=False)
        result.runs += len(result.validation)
    result.wall = time.perf_counter() - started
    return result


def table(res: TuneResult) -> str:
    """Before/after on the validation seeds, per (plant, case, fault), with the paired spread,
    and, when faults were tuned on, the cells above open loop named."""
    job, s = res.job, res.job.strategy
    tuned = f"{s}@tuned"
    faulted = job.faulted
    first, last = res.history[0], min(res.history, key=lambda e: e.objective)
    guard = (f" x (1 + {OPEN_LOOP_PENALTY:g} x mean relative excess of a cell over open loop)" if faulted else "")
    out = [f"# Tuning {s}", "",
           f"Knobs {', '.join(job.knobs)}; objective J = mean ||e||_2 over cases {list(job.cases)} x plants "
           f"{list(job.plants)} x faults {list(job.faults)} ({job.seeds} seeds each, seeds 0-{job.seeds - 1}) "
           f"x (1 + {PENALTY:g} x fraction of limited commands) x (1 + {RUNAWAY_PENALTY:g} x fraction of runs with "
           f">= {100 * RUNAWAY_LIMITED:.0f} % limited){guard}; period {job.period * 1e3:g} ms; Nelder-Mead, "
           f"{len(res.history)} evaluations, {res.runs} runs, {res.wall:.0f} s wall.", "",
           "| | " + " | ".join(job.knobs) + " | J (training seeds) | limited |",
           "|---|" + "---|" * (len(job.knobs) + 2),
           "| hand-tuned | " + " | ".join(f"{first.values[k]:.4g}" for k in job.knobs) +
           f" | {first.objective:.5f} | {100 * first.limited_fraction:.2f} % |",
           "| tuned | " + " | ".join(f"{last.values[k]:.4g}" for k in job.knobs) +
           f" | {last.objective:.5f} | {100 * last.limited_fraction:.2f} % |", ""]
    if not res.validation:
        return "\n".join(out)
    rows = res.validation
    n = job.validate_seeds
    by = {m: cell_means([r for r in rows if r["method"] == m]) for m in (s, tuned, "open_loop")}
    out += [f"## Validation on {n} seeds never tuned on (seeds {VALIDATION_FIRST_SEED}-"
            f"{VALIDATION_FIRST_SEED + n - 1})", "",
            "||e||_2 whole run, mean over the seeds; difference tuned - hand-tuned with its 95 % t-interval "
            "(negative: the tuning helped).", "",
            "| plant | case | fault | hand-tuned | tuned | difference |" + (" open loop |" if faulted else ""),
            "|---|---|---|---|---|---|" + ("---|" if faulted else "")]
    for plant in job.plants:
        for case in job.cases:
            for fault in job.faults:
                key = (plant, job.period, case, fault)
                cell = [r for r in rows if r["plant"] == plant and r["case"] == case and r["fault"] == fault]
                d, hw, _ = study.paired(cell, tuned, s)
                out.append(f"| {plant} | {case} | {fault} | {by[s][key]:.4f} | {by[tuned][key]:.4f} | {d:+.4f}" +
                           ("" if math.isnan(hw) else f" ± {hw:.4f}") + " |" +
                           (f" {by['open_loop'][key]:.4f} |" if faulted else ""))
    for label, m in (("hand-tuned", s), ("tuned", tuned)):
        runaway = [r for r in rows if r["method"] == m and ran_away(r)]
        if runaway:
            out += ["", f"**{label}: {len(runaway)} run(s) ran away** (≥ {100 * RUNAWAY_LIMITED:.0f} % of the "
                    "commands limited): " + ", ".join(f"{r['plant']} case {r['case']} {r['fault']} seed {r['seed']} "
                                                    f"(||e||_2 {r['e2']:.3f})" for r in runaway)]
        above = [k for k, e in by[m].items() if faulted and e > by["open_loop"][k]]
        if above:
            out += ["", f"**{label}: {len(above)} cell(s) above open loop**: " +
                    ", ".join(f"{k[0]} case {k[2]} {k[3]} ({by[m][k] / by['open_loop'][k]:.2f}x)" for k in above)]
    bar = by["open_loop"] if faulted else None
    j_before = objective([r for r in rows if r["method"] == s], bar)
    j_after = objective([r for r in rows if r["method"] == tuned], bar)
    out += ["", f"Objective on the validation seeds: hand-tuned J {j_before[0]:.5f} (mean ||e||_2 "
            f"{j_before[1]:.5f}), tuned J {j_after[0]:.5f} (mean ||e||_2 {j_after[1]:.5f}): "
            f"{100 * (j_after[0] / j_before[0] - 1):+.1f} %.", ""]
    return "\n".join(out)

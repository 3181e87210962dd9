"""The offline study: every method on the same crank timings and encoder noise (paired),
over cases, seeds, periods and robustness plants, run in parallel processes.

A method's advantage is only reported with the spread of its paired differences, so a
reader can tell a real difference from the luck of a seed.
"""
from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from concurrent.futures import Executor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from statistics import mean, stdev

import numpy as np
from scipy import stats

from ptdamp.service.config import Config

from . import executors
from .actuator import FAULTS
from .closed_loop import METHODS, REFERENCES, simulate
from .oracle import ORACLE
from .timing import crank_events

# docs/parameters.md, "Robustness plants": the controller keeps the nominal values, the plant does not
PLANTS: dict[str, dict[str, float]] = {
    "nominal": {},
    "M_B+20%": {"M_B": 1.2},
    "K_D-20%": {"K_D": 0.8},
    "delta_x2": {"delta": 2.0},
    "all_three": {"M_B": 1.2, "K_D": 0.8, "delta": 2.0},
}
BASELINE = "six_rule"


@dataclass(frozen=True)
class RunSpec:
    method: str
    case: int
    seed: int
    period: float
    plant: str
    variant: str = ""  # a named other configuration (a tuned one), run beside the study's own
    fault: str = "none"  # the actuator's timing fault (sim/actuator.py)
    supervised: bool = True  # False: the supervisor switched off, to show what it does

    @property
    def configured(self) -> str:
        """The method and the configuration it runs on: `method@variant`, or the method alone."""
        return f"{self.method}@{self.variant}" if self.variant else self.method

    @property
    def label(self) -> str:
        return self.configured if self.supervised else self.configured + UNSUPERVISED


UNSUPERVISED = " unsupervised"  # the label suffix of a run without the supervisor


def specs(cases, seeds: int, periods, plants, methods, robust_period: float | None = None,
          first_seed: int = 0, faults=("none",), unsupervised: bool = False) -> list[RunSpec]:
    """The nominal plant at every period; perturbed plants at `robust_period` (the first period);
    every one under each timing fault. A method given as `method@variant` runs on that
    variant's configuration; with `unsupervised`, each also runs without the supervisor."""
    robust_period = periods[0] if robust_period is None else robust_period
    labels = [m.partition("@")[::2] for m in methods]
    out = []
    for plant in plants:
        for period in periods if plant == "nominal" else (robust_period,):
            for case in cases:
                for seed in range(first_seed, first_seed + seeds):
                    for fault in faults:
                        for sup in (True, False) if unsupervised else (True,):
                            out.extend(RunSpec(m, case, seed, period, plant, v, fault, sup) for m, v in labels
                                       if sup or m not in REFERENCES)
    return out


def noise_seed(case: int, seed: int) -> int:
    """The encoder noise of a (case, seed): the same for every method, offline and on the bus."""
    return 1000 * case + seed


def tick_phase(spec: RunSpec) -> float:
    """Where in its period the controller's clock stands when the first crank event comes.

    A service on the bus ticks at whatever phase its start gave it, and one run's result can
    move by a third with it (sim/demo: six_rule, case 3, seed 0, 0.053-0.076), so every seed
    draws one, the same for all methods.
    """
    return float(np.random.default_rng([spec.case, spec.seed, 7]).uniform(0.0, spec.period))


def run_one(cfg: Config, spec: RunSpec, record: bool = False, phase: float | None = None, feedback: bool = True):
    """One run of the study: for a (case, seed) every method sees the same crank timing, encoder
    noise and tick phase (the seed's own, unless `phase` is given). `feedback` False plays an
    actuator that sends no reports."""
    cfg = replace(cfg, controller=replace(cfg.controller, period=spec.period))
    events = crank_events(spec.case, cfg.scenario.duration, spec.seed)
    plant = cfg.plant.scaled(**PLANTS[spec.plant])
    phase = tick_phase(spec) if phase is None else phase
    return simulate(cfg, spec.method, events, plant, noise_seed(spec.case, spec.seed), record, phase,
                    faults=spec.fault, supervised=spec.supervised, feedback=feedback)


def _row(cfg: Config, spec: RunSpec) -> dict:
    res = run_one(cfg, spec)
    return {**asdict(spec), "method": spec.label, "e2": res.e2, "e2_late": res.e2_late, "updates": res.updates,
            "missed": res.missed, "late": res.late, "limited": res.limited}


def _progress(done: int, total: int) -> None:
    if sys.stderr.isatty():
        width = 40
        fill = int(width * done / total)
        sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {done}/{total} runs")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_study(cfg: Config, run_specs: list[RunSpec], executor: Executor | None = None,
              workers: int | None = None, variants: dict[str, Config] | None = None,
              progress: bool = True) -> list[dict]:
    """All runs through an executor (a local process pool unless one is given), in spec order.
    A spec with a variant runs on the configuration `variants[spec.configured]`, with or without
    the supervisor."""
    if executor is None:
        with executors.executor(workers=workers) as pool:
            return run_study(cfg, run_specs, pool, variants=variants, progress=progress)
    variants = variants or {}
    futures = [executor.submit(_row, variants[s.configured] if s.variant else cfg, s) for s in run_specs]
    rows = []
    for i, fut in enumerate(futures, 1):
        rows.append(fut.result())
        if progress:
            _progress(i, len(futures))
    return rows


def method_order(labels) -> list[str]:
    """The study's methods in METHODS order, each variant right after its method."""
    def key(label: str):
        bare = label.removesuffix(UNSUPERVISED)
        method, _, variant = bare.partition("@")
        return (METHODS.index(method) if method in METHODS else len(METHODS), variant, bare != label)
    return sorted(set(labels), key=key)


# --- statistics -------------------------------------------------------------------------

def paired(rows: list[dict], method: str, baseline: str, metric: str = "e2"):
    """(mean difference method - baseline, 95 % half-width or nan, n) over common (case, seed)."""
    a = {(r["case"], r["seed"]): r[metric] for r in rows if r["method"] == method}
    b = {(r["case"], r["seed"]): r[metric] for r in rows if r["method"] == baseline}
    diffs = [a[k] - b[k] for k in sorted(a.keys() & b.keys())]
    if not diffs:
        return math.nan, math.nan, 0
    if len(diffs) < 2:
        return diffs[0], math.nan, 1
    return mean(diffs), stats.t.ppf(0.975, len(diffs) - 1) * stdev(diffs) / math.sqrt(len(diffs)), len(diffs)


GOAL = 0.9  # issue 5: the best strategy should close 90 % of the none -> ideal_timing gap


def goal_margin(rows: list[dict], method: str, goal: float = GOAL):
    """Paired test of "closes at least `goal` of the gap": per (case, seed) the margin
    d = e(method) - [(1 - goal) e(none) + goal e(ideal_timing)], which is <= 0 exactly when that
    seed's result is at or below the goal line. Returns (mean d, 95 % half-width, n): a mean
    below zero by more than the half-width says the goal is met beyond the luck of the seeds."""
    by = defaultdict(dict)
    for r in rows:
        by[(r["case"], r["seed"])][r["method"]] = r["e2"]
    d = [v[method] - (1 - goal) * v["none"] - goal * v["ideal_timing"] for v in by.values()
         if {method, "none", "ideal_timing"} <= v.keys()]
    if len(d) < 2:
        return (d[0] if d else math.nan), math.nan, len(d)
    return mean(d), stats.t.ppf(0.975, len(d) - 1) * stdev(d) / math.sqrt(len(d)), len(d)


def gap_closed(means: dict[str, float], method: str) -> float:
    """Fraction of the none -> ideal_timing gap that `method` closes."""
    gap = means["none"] - means["ideal_timing"]
    return (means["none"] - means[method]) / gap if gap > 0 else math.nan


def _fmt(x: float, digits: int = 4) -> str:
    return "n/a" if math.isnan(x) else f"{x:.{digits}f}"


def _groups(rows: list[dict]):
    """The rows by (period, plant, timing fault), and the order the tables list those in."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["period"], r["plant"], r.get("fault", "none"))].append(r)
    order = lambda key: (key[1] != "nominal", key[0], list(PLANTS).index(key[1]) if key[1] in PLANTS else 99,
                         FAULTS.index(key[2]) if key[2] in FAULTS else 99)
    return groups, order


def headline(rows: list[dict]) -> str:
    """The overview and the timing faults' table: what docs/results.md shows of a study."""
    groups, order = _groups(rows)
    return "\n".join(overview(groups, order)[2:] + fault_summary(groups, order))


def summarise(rows: list[dict]) -> str:
    """results.md: per (period, plant, timing fault) the method x case means, paired differences
    and gap closed."""
    groups, order = _groups(rows)
    out = ["# Offline study", "",
           "`||e||_2 = sqrt(sum (X_B - r)^2)` over 1 kHz samples of the 6 s tip-in (m); "
           "`late` is the same for t >= 2.5 s. Every method ran on the same crank timings and "
           "encoder noise and controller tick phase for each (case, seed); the seed draws the noise "
           "and the phase, and for cases 3-6 also the crank timing (cases 1, 2 and 7 follow a fixed engine-speed "
           "profile). Paired differences are `method - six_rule` (negative: better than six_rule) with a "
           "95 % t-interval over the seeds.", ""]
    out += overview(groups, order)
    out += fault_summary(groups, order)
    for (period, plant, fault), grp in sorted(groups.items(), key=lambda kv: order(kv[0])):
        methods = method_order(r["method"] for r in grp)
        cases = sorted({r["case"] for r in grp})
        by_case = {c: [r for r in grp if r["case"] == c] for c in cases}
        compared = [m for m in methods if m not in ("none", "ideal_timing", "open_loop")]
        out += [f"## period {period * 1e3:.0f} ms, plant {plant}" + _fault_tag(fault), ""]
        for metric, title in (("e2", "||e||_2, whole run"), ("e2_late", "||e||_2, t >= 2.5 s")):
            out += _table(f"{title} (mean over seeds)", methods, cases,
                          lambda m, c, k=metric: _fmt(mean(r[k] for r in by_case[c] if r["method"] == m)))
        if BASELINE in methods:
            def vs_baseline(m, c):
                d, hw, n = paired(by_case[c], m, BASELINE)
                return f"{d:+.4f}" + ("" if math.isnan(hw) else f" ± {hw:.4f}") + f" (n={n})"
            out += _table("paired difference against six_rule, whole run (mean ± 95 % half-width, n)",
                          [m for m in methods if m != BASELINE], cases, vs_baseline)
        if {"none", "ideal_timing"} <= set(methods):
            def closed(m, c):
                means = {k: mean(r["e2"] for r in by_case[c] if r["method"] == k) for k in ("none", "ideal_timing", m)}
                return f"{100 * gap_closed(means, m):.0f} %"

            def margin(m, c):
                d, hw, _ = goal_margin(by_case[c], m)
                if math.isnan(hw):
                    return f"{d:+.4f}"
                return f"{d:+.4f} ± {hw:.4f}" + (" ✓" if d + hw < 0 else (" ✗" if d - hw > 0 else " ?"))
            out += _table("fraction of the none -> ideal_timing gap closed (from the means)", compared, cases, closed)
            out += _table(f"margin to the {100 * GOAL:.0f} % goal (paired, mean ± 95 % half-width; negative: goal met)",
                          compared, cases, margin)
            out += ["✓ met beyond the seeds' spread, ✗ missed beyond it, ? the spread cannot tell.", ""]
    return "\n".join(out)


def _table(title: str, methods: list[str], cases: list[int], cell) -> list[str]:
    """A method x case table under a heading; cell(method, case) -> text."""
    return [f"### {title}", "", "| method | " + " | ".join(f"case {c}" for c in cases) + " |",
            "|---|" + "---|" * len(cases), *(f"| {m} | " + " | ".join(cell(m, c) for c in cases) + " |"
                                              for m in methods), ""]


def overview(groups: dict, order) -> list[str]:
    """One line per (period, plant): each method's ||e||_2 averaged over the cases (each case
    weighted once, its seeds averaged first), and the share of the gap the paper's method and
    the timing-aware one close (tuned or not)."""
    methods = method_order(r["method"] for g in groups.values() for r in g)
    gap_of = [m for m in methods if m.partition("@")[0] in ("six_rule", "timing_aware")] \
        if {"none", "ideal_timing"} <= set(methods) else []
    head = "| period, plant | " + " | ".join(methods) + " |" + "".join(f" {m} gap closed |" for m in gap_of)
    lines = ["## Overview: ||e||_2 whole run, mean over cases", "", head,
             "|---|" + "---|" * (head.count("|") - 2)]
    for key in sorted(groups, key=order):
        grp = groups[key]
        cases = sorted({r["case"] for r in grp})
        means = {m: mean(mean(r["e2"] for r in grp if r["method"] == m and r["case"] == c) for c in cases)
                 for m in methods}
        cells = [_fmt(means[m]) for m in methods] + [f"{100 * gap_closed(means, m):.0f} %" for m in gap_of]
        lines.append(f"| {key[0] * 1e3:.0f} ms, {key[1]}{_fault_tag(key[2])} | " + " | ".join(cells) + " |")
    return lines + [""]


RUNAWAY = 0.1  # a run with this share of its commands limited has run away (issue 10)


def fault_summary(groups: dict, order) -> list[str]:
    """Under each timing fault, what issue 10 asks of it: the best method and the share of the
    fault-free none -> ideal_timing gap it still closes (ideal_timing never misses, so the gap
    is the fault-free one), and every method against open loop under the same fault, per
    case (seeds averaged): the worst ratio and how many cells are above 1. A cell's mean hides its
    tail: one run in twenty of case 3 under bursts (two bursts straddling the tip-in) was 2.3-4.7x
    its open-loop twin while the cell's mean was below it, so each run is also set against open
    loop's run on the same case and seed (the same crank timing, noise and fault plan): the worst
    ratio and how many runs are above 1. Runs with a tenth
    of their commands limited are counted as runaways. Where oracle_hold ran, the share it
    closes too: what knowing every hold would have been worth (sim/oracle.py)."""
    lines = []
    for key in sorted(groups, key=order):
        period, plant, fault = key
        clean = groups.get((period, plant, "none"), [])
        if fault == "none":
            continue
        grp = groups[key]
        cases = sorted({r["case"] for r in grp})
        cell = defaultdict(list)
        for r in grp:
            cell[(r["method"], r["case"])].append(r["e2"])
        cell = {k: mean(v) for k, v in cell.items()}
        ran = method_order(r["method"] for r in grp)
        methods = [m for m in ran if m not in ("open_loop", *REFERENCES)]
        if not methods:  # open loop or the references alone: no method to judge
            continue
        means = {m: mean(cell[(m, c)] for c in cases) for m in (*methods, *(m for m in ran if m == ORACLE))}
        best = min(methods, key=means.get)
        closed = oracle = "n/a"
        if {"none", "ideal_timing"} <= {r["method"] for r in clean}:
            free = {m: mean(mean(r["e2"] for r in clean if r["method"] == m and r["case"] == c) for c in cases)
                    for m in ("none", "ideal_timing")}
            share = lambda m: f"{100 * (free['none'] - means[m]) / (free['none'] - free['ideal_timing']):.0f} %"
            closed = share(best)
            oracle = share(ORACLE) if ORACLE in means else "n/a"
        ratios = {(m, c): cell[(m, c)] / cell[("open_loop", c)] for m in methods for c in cases
                  if ("open_loop", c) in cell}
        worst = max(ratios, key=ratios.get) if ratios else None
        worst_text = f"{ratios[worst]:.2f}× ({worst[0]}, case {worst[1]})" if worst else "n/a"
        above = sum(v > 1.0 for v in ratios.values())
        twin = {(r["case"], r["seed"]): r["e2"] for r in grp if r["method"] == "open_loop"}
        runs = [(r["e2"] / twin[(r["case"], r["seed"])], r["method"], r["case"], r["seed"]) for r in grp
                if r["method"] in methods and (r["case"], r["seed"]) in twin]
        worst_run = max(runs, default=None)
        worst_run_text = f"{worst_run[0]:.2f}× ({worst_run[1]}, case {worst_run[2]}, seed {worst_run[3]})" if runs else "n/a"
        runaways = sum(r["limited"] >= RUNAWAY * r["updates"] for r in grp if r["updates"] and r["method"] not in REFERENCES)
        lines.append(f"| {period * 1e3:.0f} ms, {plant}, {fault} | {best} | {_fmt(means[best])} | {closed} | "
                     f"{oracle} | {worst_text} | {above} of {len(ratios)} | {worst_run_text} | "
                     f"{sum(x[0] > 1.0 for x in runs)} of {len(runs)} | {runaways} |")
    if not lines:
        return []
    return ["## Timing faults: the best method, and every method against open loop", "",
            "| period, plant, faults | best method | its ||e||_2 | share of the fault-free none -> ideal_timing "
            f"gap it closes | the share {ORACLE} closes | worst cell against open loop | cells above open loop | "
            "worst run against its open-loop twin | runs above their twin | runs limited ≥ 10 % |",
            "|---|---|---|---|---|---|---|---|---|---|", *lines, ""]


def _fault_tag(fault: str) -> str:
    return "" if fault == "none" else f", faults {fault}"


def write(rows: list[dict], out_dir: Path) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    js, md = out_dir / "results.json", out_dir / "results.md"
    js.write_text(json.dumps(rows, indent=1))
    md.write_text(summarise(rows))
    return js, md

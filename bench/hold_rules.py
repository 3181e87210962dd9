"""The supervisor's held rule and authority bound against each other and against the other
candidates (issue 10).

    python bench/hold_rules.py [--workers 2] [--rules "shipped,without the held rule"]

On the fresh seeds 100-119 (`ptdamp study --first-seed 100 --seeds 20 --faults miss30,burst`)
no cell of the supervisor before the held rule was above open loop on its mean, but about one
run in thirty was above open loop's run of the same seed, and a few far above: case 4 seed 109
and case 3 seed 100 under bursts, 2-8x. In both, two bursts straddle the tip-in with a single
latch between them, and a feedback command is held 200 ms until the actuator lets go. With the
held rule the worst left was case 7 seed 108 under `miss30`: dense misses that never hold one
force for 0.19 s, and the held-input law's 10-15 N commands pumping the shuffle. Each variant
below gives the feedback up or bounds it on some evidence of an actuator that holds its commands
too long. This measures what each buys in the tail and costs in the mean on the same runs:
nominal plant, cases 3, 4 and 7 under `miss30` and bursts, seeds 100-119, every method on the
study's own run_one (same crank timing, noise, phase and fault plan per seed).

- shipped: configs/rig.toml's [supervisor]: the held rule (held_trip 0.19 s, held_clear 2
  latches in a row) and the authority bound (6 N from the demand in the expected-hold and
  gentle modes);
- without the authority bound, without the held rule, without either (the supervisor before
  both), and the bound at 4 N and at 8 N: settings of the shipped code;
- held at 0.15 s: held_trip 0.15 s, as the rule was first shipped (82f1b0c), here with the bound;
- held then gentle for 1 s: the shipped rule, and the gentle blend for recover_after after
  it clears (a prototype installed on supervisor.Supervisor in its worker process);
- window 0.4 and let-go / 1 s, prototypes on the supervisor without the held rule: the windowed
  share of missed updates reaches 0.4 (clears at 0.25); an update missed 0.19 s after the last
  latch (the actuator lets go at 0.2 s), cleared after 1 s with no update missed;
- half missed (gentle), prototypes on the shipped supervisor for the dense misses: the windowed
  share of missed updates reaches 0.5, the top of the held-input law's gain table (clears at
  0.25), and the commands are the demand alone, or the gentle blend.
"""
import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from statistics import mean

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp import configs  # noqa: E402
from ptdamp.service.config import Config, load  # noqa: E402
from ptdamp.service.control import supervisor as sup  # noqa: E402
from ptdamp.sim import study  # noqa: E402

METHODS = ("none", "six_rule", "timing_aware")
CELLS = [(case, fault) for fault in ("miss30", "burst") for case in (3, 4, 7)]
SEEDS = range(100, 120)
WITHOUT_HELD = {"held_trip": 60.0}
# name -> ([supervisor] fields over rig.toml's, prototype rule or None). A prototype is "share"
# (trip, clear) of the window's missed updates; "held", the time since the last latch at which a
# missed update trips, cleared by "quiet" seconds with no update missed; or "gentle_after", the
# gentle blend for recover_after once the shipped held rule clears. "mode" is the degraded mode
# a prototype's rule applies (feed-forward unless said)
UNBOUNDED = {"authority": 1e4}
RULES = {"shipped": ({}, None),
         "without the authority bound": (UNBOUNDED, None),
         "without the held rule": (WITHOUT_HELD, None),
         "without either": ({**WITHOUT_HELD, **UNBOUNDED}, None),
         "authority 4 N": ({"authority": 4.0}, None),
         "authority 8 N": ({"authority": 8.0}, None),
         "held at 0.15 s": ({"held_trip": 0.15}, None),
         "held then gentle for 1 s": ({}, {"gentle_after": True}),
         "window 0.4": (WITHOUT_HELD, {"share": (0.4, 0.25)}),
         "let-go / 1 s": (WITHOUT_HELD, {"held": 0.19, "quiet": 1.0}),
         "half missed": ({}, {"share": (0.5, 0.25)}),
         "half missed gentle": ({}, {"share": (0.5, 0.25), "mode": sup.Degrade.GENTLE})}


def install(rule: dict | None) -> None:
    """Wrap the Supervisor with a prototype rule's state (per instance), for this process."""
    if not rule:
        return
    outcome, degrade = sup.Supervisor.outcome, sup.Supervisor.degrade

    def judged(self, t: float, missed: bool, late: bool = False) -> None:
        was_held = self.rules["held"].active
        outcome(self, t, missed, late)
        st = self.__dict__.setdefault("_candidate", {"rule": sup.Hysteresis(), "latch": t})
        rule_state = st["rule"]
        if "gentle_after" in rule:
            if was_held and not self.rules["held"].active:
                rule_state.active, rule_state.good_since = True, None
            rule_state.update(t, False, True, self.s.recover_after)
        elif "share" in rule:  # the shipped timing rule's tests and hysteresis, at other shares
            trip, clear = rule["share"]
            s = replace(self.s, miss_trip=trip, miss_clear=clear)
            rule_state.update(t, sup.timing_bad(self.outcomes, s), sup.timing_good(self.outcomes, s), s.recover_after)
        else:
            rule_state.update(t, missed and t - st["latch"] >= rule["held"], not missed, rule["quiet"])
            if not missed:
                st["latch"] = t

    mode = rule.get("mode", sup.Degrade.GENTLE if "gentle_after" in rule else sup.Degrade.FEED_FORWARD)
    sup.Supervisor.outcome = judged
    sup.Supervisor.degrade = lambda self: max(
        degrade(self), mode if self.s.enabled and "_candidate" in self.__dict__
        and self._candidate["rule"].active else sup.Degrade.NONE)


def configured(cfg: Config, fields: dict) -> Config:
    c = cfg.controller
    return replace(cfg, controller=replace(c, supervisor=replace(c.supervisor, **fields)))


def runs(task: tuple[str | None, int, str]) -> dict[str, list[float]]:
    """||e||_2 of each seed of one cell: open loop (rule None) or every method under one rule."""
    rule, case, fault = task
    cfg = load(configs.path("rig.toml"))
    if rule:
        fields, prototype = RULES[rule]
        install(prototype)
        cfg = configured(cfg, fields)
    methods = METHODS if rule else ("open_loop",)
    return {m: [study.run_one(cfg, study.RunSpec(m, case, s, 0.03, "nominal", fault=fault)).e2 for s in SEEDS]
            for m in methods}


def against(e2: dict[str, list[float]], ol: list[float]) -> dict:
    """Per method: the mean against open loop's, the runs above open loop's run of the same seed,
    and the worst of them."""
    return {m: {"e2": round(mean(v), 4), "vs_open_loop": round(mean(v) / mean(ol), 3),
                "runs_above_twin": sum(x > o for x, o in zip(v, ol)),
                "worst_run": round(max(x / o for x, o in zip(v, ol)), 2)} for m, v in e2.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rules", default=",".join(RULES), help="comma-separated names of RULES")
    args = ap.parse_args()
    chosen = args.rules.split(",")
    unknown = set(chosen) - set(RULES)
    if unknown:
        ap.error(f"unknown rules {sorted(unknown)}; choose from {list(RULES)}")
    tasks = [(rule, case, fault) for rule in (None, *chosen) for case, fault in CELLS]
    # one task per process: a prototype is installed on the class for the life of its process
    with ProcessPoolExecutor(args.workers, max_tasks_per_child=1) as pool:
        done = dict(zip(tasks, pool.map(runs, tasks)))
    results = {}
    for rule in chosen:
        cells = {f"case {case}, {fault}": against(done[(rule, case, fault)], done[(None, case, fault)]["open_loop"])
                 for case, fault in CELLS}
        every = {m: [x for case, fault in CELLS for x in done[(rule, case, fault)][m]] for m in METHODS}
        overall = {m: {"e2": round(mean(every[m]), 4), "worst_run": max(c[m]["worst_run"] for c in cells.values()),
                       "runs_above_twin": sum(c[m]["runs_above_twin"] for c in cells.values())} for m in METHODS}
        results[rule] = {"cells": cells, "over the six cells": overall}
        print(f"{rule}:")
        for cell, by_method in cells.items():
            print(f"  {cell}: " + ", ".join(f"{m} {v['e2']:.4f} ({v['vs_open_loop']:.2f}x, {v['runs_above_twin']} runs "
                                            f"above their twin, worst {v['worst_run']:.2f}x)" for m, v in by_method.items()))
        print("  over the six cells: " + ", ".join(f"{m} {v['e2']:.4f} (worst {v['worst_run']:.2f}x, "
                                                   f"{v['runs_above_twin']} runs above their twin)"
                                                   for m, v in overall.items()))
    write("hold_rules", {"plant": "nominal", "seeds": f"{SEEDS[0]}-{SEEDS[-1]}", "rules": results})


if __name__ == "__main__":
    main()

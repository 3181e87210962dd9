"""Candidate supervisor rules against the tail the shipped supervisor lets through (issue 10).

    python bench/hold_rules.py [--workers 2]

On the fresh seeds 100-119 (`ptdamp study --first-seed 100 --seeds 20 --faults miss30,burst`)
no cell of the shipped supervisor is above open loop on its mean, but about one run in thirty
is above open loop's run of the same seed, and a few are far above: case 4 seed 109 and case 3
seed 100 under bursts, 2-8x. In both, two bursts straddle the tip-in with a single latch between
them, and a feedback command is held 200 ms until the actuator lets go. Each rule below gives
the feedback up (feed-forward, what open loop does) on some evidence of an actuator that holds
its commands too long, and clears on other evidence. None ships; this measures what each buys
in the tail and costs in the mean on the same runs: nominal plant, cases 3, 4 and 7 under
`miss30` and bursts, seeds 100-119. A rule is installed on supervisor.Supervisor in its own
worker process (a prototype, not a change of the shipped class), and every method runs on the
study's own run_one (same crank timing, noise, phase and fault plan per seed).

- window 0.4: the windowed share of missed updates reaches 0.4, clears at 0.25;
- held 0.15 s / 2 latches: an update is missed 0.15 s after the last latch, clears after two
  latches in a row;
- let-go / 1 s: an update is missed 0.19 s after the last latch (the actuator lets go at 0.2 s),
  clears after 1 s with no update missed.
"""
import argparse
import sys
from dataclasses import replace
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from statistics import mean

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp import configs  # noqa: E402
from ptdamp.service.config import load  # noqa: E402
from ptdamp.service.control import supervisor as sup  # noqa: E402
from ptdamp.sim import study  # noqa: E402

METHODS = ("none", "six_rule", "timing_aware")
CELLS = [(case, fault) for fault in ("miss30", "burst") for case in (3, 4, 7)]
SEEDS = range(100, 120)
# name -> the rule: "share" (trip, clear) of the window's missed updates; or "held", the time
# since the last latch at which a missed update trips, cleared by "latches" in a row or by
# "quiet" seconds with no update missed
RULES = {"shipped": {},
         "window 0.4": {"share": (0.4, 0.25)},
         "held 0.15 s / 2 latches": {"held": 0.15, "latches": 2},
         "let-go / 1 s": {"held": 0.19, "quiet": 1.0}}


def install(rule: dict | None) -> None:
    """Wrap the shipped Supervisor with `rule`'s feed-forward state (per instance)."""
    if not rule:
        return
    outcome, degrade = sup.Supervisor.outcome, sup.Supervisor.degrade

    def judged(self, t: float, missed: bool, late: bool = False) -> None:
        outcome(self, t, missed, late)
        st = self.__dict__.setdefault("_candidate", {"rule": sup.Hysteresis(), "latch": t, "run": 0})
        rule_state = st["rule"]
        if "share" in rule:  # the shipped timing rule's tests and hysteresis, at other shares
            trip, clear = rule["share"]
            s = replace(self.s, miss_trip=trip, miss_clear=clear)
            rule_state.update(t, sup.timing_bad(self.outcomes, s), sup.timing_good(self.outcomes, s), s.recover_after)
            return
        held = missed and t - st["latch"] >= rule["held"]
        st["run"] = 0 if missed else st["run"] + 1
        if not missed:
            st["latch"] = t
        if "latches" in rule:
            rule_state.active = held or (rule_state.active and st["run"] < rule["latches"])
        else:
            rule_state.update(t, held, not missed, rule["quiet"])

    sup.Supervisor.outcome = judged
    sup.Supervisor.degrade = lambda self: max(
        degrade(self), sup.Degrade.FEED_FORWARD if self.s.enabled and "_candidate" in self.__dict__
        and self._candidate["rule"].active
        else sup.Degrade.NONE)


def runs(task: tuple[str | None, int, str]) -> dict[str, list[float]]:
    """||e||_2 of each seed of one cell: open loop (rule None) or every method under one rule."""
    rule, case, fault = task
    install(RULES.get(rule))
    cfg = load(configs.path("rig.toml"))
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
    args = ap.parse_args()
    tasks = [(rule, case, fault) for rule in (None, *RULES) for case, fault in CELLS]
    # one task per process: a rule is installed on the class for the life of its process
    with ProcessPoolExecutor(args.workers, max_tasks_per_child=1) as pool:
        done = dict(zip(tasks, pool.map(runs, tasks)))
    results = {rule: {f"case {case}, {fault}": against(done[(rule, case, fault)], done[(None, case, fault)]["open_loop"])
                      for case, fault in CELLS} for rule in RULES}
    for name, cells in results.items():
        print(f"{name}:")
        for cell, by_method in cells.items():
            print(f"  {cell}: " + ", ".join(f"{m} {v['e2']:.4f} ({v['vs_open_loop']:.2f}x, {v['runs_above_twin']} runs "
                                            f"above their twin, worst {v['worst_run']:.2f}x)" for m, v in by_method.items()))
    write("hold_rules", {"plant": "nominal", "seeds": f"{SEEDS[0]}-{SEEDS[-1]}", "rules": results})


if __name__ == "__main__":
    main()

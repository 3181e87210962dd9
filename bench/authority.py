"""How far from the demand the loop's commands go: the figures behind [supervisor] authority.

    python bench/authority.py [--workers 2]

Per run, the largest |u - F| over its commands (u the command, F the demand at its latch
instant), nominal plant, cases 1-7, seeds 100-119, on the study's own run_one: fault-free with
the shipped config, and under `miss30` and bursts with the bound off (authority 1e4 N), so the
figure is what the law asks for, not what the bound lets through. The bound only acts in the
supervisor's degraded modes, which a fault-free run never enters; it has to lie above what the
fault-free loop uses and below the commands that, held for several intervals, pump the shuffle.
"""
import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp import configs  # noqa: E402
from ptdamp.service.config import load  # noqa: E402
from ptdamp.service.control import controller  # noqa: E402
from ptdamp.sim import study  # noqa: E402

METHODS = ("none", "six_rule", "timing_aware")
FAULTS = ("none", "miss30", "burst")
SEEDS = range(100, 120)


def largest_deviation(task: tuple[str, int, str]) -> list[float]:
    """The largest |u - F| of each seed's run of one method, case and fault."""
    method, case, fault = task
    cfg = load(configs.path("rig.toml"))
    if fault != "none":
        c = cfg.controller
        cfg = replace(cfg, controller=replace(c, supervisor=replace(c.supervisor, authority=1e4)))
    update = controller.Controller.update
    seen: list[float] = []

    def recorded(self, t, *args, **kwargs):
        cmd = update(self, t, *args, **kwargs)
        seen.append(abs(cmd.u - self.demand_at(t)))
        return cmd

    controller.Controller.update = recorded  # this worker process only
    out = []
    for seed in SEEDS:
        seen.clear()
        study.run_one(cfg, study.RunSpec(method, case, seed, 0.03, "nominal", fault=fault))
        out.append(max(seen))
    controller.Controller.update = update
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    tasks = [(m, case, f) for f in FAULTS for m in METHODS for case in range(1, 8)]
    with ProcessPoolExecutor(args.workers) as pool:
        done = dict(zip(tasks, pool.map(largest_deviation, tasks)))
    figures = {}
    for f in FAULTS:
        for m in METHODS:
            runs = np.array([x for case in range(1, 8) for x in done[(m, case, f)]])
            figures[f"{m}, {f}"] = {"runs": int(runs.size), "max_N": round(float(runs.max()), 2),
                                    "p90_N": round(float(np.percentile(runs, 90)), 2),
                                    "median_N": round(float(np.median(runs)), 2)}
            print(f"{m:13s} {f:7s}: largest |u - F| per run, median {figures[f'{m}, {f}']['median_N']:.1f} N, "
                  f"p90 {figures[f'{m}, {f}']['p90_N']:.1f} N, max {figures[f'{m}, {f}']['max_N']:.1f} N")
    write("authority", {"plant": "nominal", "seeds": f"{SEEDS[0]}-{SEEDS[-1]}", "largest deviation per run": figures})


if __name__ == "__main__":
    main()

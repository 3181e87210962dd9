"""How well the controller knows the plant right after a missed update, with the actuator's
reports and without them (issue 10: "the estimator's error after a miss, before and after").

Without reports the controller believes that each of its commands was applied, and its filter
integrates a force the engine never held until the encoder samples pull the estimate back.
With them it integrates the force really held from the report on, which comes when the missed
update's latch window closes. The figure is the rms of the filter's error over the AFTER
seconds that follow each missed latch instant, offline (sim/closed_loop.py: the shipped
controller on the rig's physics), pooled over cases and seeds; for `none`, over the whole of
the fault-free runs.

    python -m ptdamp.sim.miss_estimate
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from ptdamp.options import add_config
from ptdamp.service.config import Config, load
from ptdamp.service.control.model import VE, XB, XE

from .study import RunSpec, run_one

AFTER = 0.1  # s after a missed latch instant
UM = 1e6


@dataclass(frozen=True)
class MissError:
    fault: str
    feedback: bool
    misses: int
    x_b_um: float  # rms of the filter's X_B error after the misses, um
    x_e_um: float  # ... of the engine position X_E, um
    v_e_mm_s: float  # ... of the engine speed V_E, mm/s


def after_misses(cfg: Config, fault: str, feedback: bool, cases=(3, 7), seeds: int = 3,
                 strategy: str = "six_rule") -> MissError:
    errors, misses = [], 0
    for case in cases:
        for seed in range(seeds):
            spec = RunSpec(strategy, case, seed, cfg.controller.period, "nominal", fault=fault)
            res = run_one(cfg, spec, record=True, feedback=feedback)
            window = np.zeros(len(res.t), dtype=bool) if fault != "none" else np.ones(len(res.t), dtype=bool)
            for t in res.missed_at:
                window |= (res.t >= t) & (res.t < t + AFTER)
            errors.append(res.x_error[window])
            misses += len(res.missed_at)
    err = np.concatenate(errors)
    rms = np.sqrt(np.mean(err ** 2, axis=0)) if len(err) else np.full(err.shape[1], np.nan)
    return MissError(fault, feedback, misses, rms[XB] * UM, rms[XE] * UM, rms[VE] * 1e3)


def table(rows: list[MissError]) -> str:
    out = ["| faults | actuator reports | misses | X_B error, um rms | X_E error, um rms | V_E error, mm/s rms |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r.fault} | {'yes' if r.feedback else 'no'} | {r.misses} | {r.x_b_um:.1f} | {r.x_e_um:.1f} "
                   f"| {r.v_e_mm_s:.1f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ptdamp.sim.miss_estimate", description=__doc__.split("\n\n")[0])
    add_config(ap)
    ap.add_argument("--faults", default="none,miss10,miss30,burst",
                    help="none: the error over the whole of fault-free runs, for comparison")
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = load(args.config)
    rows = [after_misses(cfg, f, fb, seeds=args.seeds) for f in args.faults.split(",")
            for fb in ((True,) if f == "none" else (False, True))]
    print(f"The filter's error over the {AFTER * 1e3:.0f} ms after each missed latch instant "
          f"(cases 3 and 7, {args.seeds} seeds, six_rule, nominal plant, supervised):\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

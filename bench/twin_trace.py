"""One run of the study beside its open-loop twin: where a run above its twin loses.

    python bench/twin_trace.py --method none --case 4 --seed 109 --plant K_D-20% --fault burst

The twin is open loop on the same seed (same crank timing, noise and fault plan), so its
commands are the demand at the same instants and its misses are the same. For each update in
the window it prints the command, its distance from the demand, whether the actuator latched
it, and the mode the supervisor allowed, with both body errors; then when the run's excess
error energy over its twin built up (the instants by which 10 %, 50 % and 90 % of it had
accumulated). Without --from/--to the window runs from a shuffle period (0.25 s) before the
10 % instant, where the cause usually is, to the 90 % instant. It drives the study's own run_one, so what it shows is the shipped code.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp import configs  # noqa: E402
from ptdamp.service.config import load  # noqa: E402
from ptdamp.service.control.supervisor import Degrade  # noqa: E402
from ptdamp.sim import study  # noqa: E402


def excess_instants(t, e_run, e_twin, shares=(0.1, 0.5, 0.9)) -> dict[str, float]:
    """The instants by which these shares of the run's total excess squared error were reached."""
    excess = np.cumsum(e_run**2 - e_twin**2)
    total = excess[-1]
    if total <= 0:
        return {}
    return {f"{s:.0%}": float(t[np.argmax(excess >= s * total)]) for s in shares}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(configs.path("rig.toml")))
    ap.add_argument("--method", required=True)
    ap.add_argument("--case", type=int, required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--plant", default="nominal")
    ap.add_argument("--fault", default="none")
    ap.add_argument("--period", type=float, default=0.03)
    ap.add_argument("--from", dest="t0", type=float)
    ap.add_argument("--to", dest="t1", type=float)
    a = ap.parse_args()
    cfg = load(a.config)
    spec = study.RunSpec(a.method, a.case, a.seed, a.period, a.plant, fault=a.fault)
    run = study.run_one(cfg, spec, record=True)
    twin = study.run_one(cfg, study.RunSpec("open_loop", a.case, a.seed, a.period, a.plant, fault=a.fault),
                         record=True)
    e_run, e_twin = run.y - run.r, twin.y - twin.r
    built = excess_instants(run.t, e_run, e_twin)
    t0 = a.t0 if a.t0 is not None else built.get("10%", 0.25) - 0.25
    t1 = a.t1 if a.t1 is not None else built.get("90%", float(run.t[-1]))
    missed = {round(float(x), 3) for x in run.missed_at}
    demand = {round(c.t, 3): c.u for c in twin.commands}
    print(f"{spec.configured}, case {a.case} seed {a.seed}, {a.plant}, {a.fault}: ||e||_2 {run.e2:.4f}, "
          f"open loop {twin.e2:.4f}, {run.e2 / twin.e2:.2f}x")
    print("  update    u (N)  u-F (N)  latched  applied (N)  mode            e run (mm)  e twin (mm)")
    updates = []
    for c in run.commands:
        if not t0 <= c.t <= t1:
            continue
        i = min(np.searchsorted(run.t, c.t), len(run.t) - 1)
        row = {"t": round(c.t, 3), "u": c.u, "u_minus_demand": c.u - demand.get(round(c.t, 3), np.nan),
               "latched": round(c.t, 3) not in missed, "applied": float(run.u[min(i + 1, len(run.u) - 1)]),
               "mode": Degrade(c.trace.degrade).name.lower(),
               "e_run_mm": float(e_run[i] * 1e3), "e_twin_mm": float(e_twin[i] * 1e3)}
        updates.append(row)
        print(f"  {row['t']:6.3f} {row['u']:8.2f} {row['u_minus_demand']:8.2f}  {'yes' if row['latched'] else 'MISSED':7s}"
              f"  {row['applied']:11.2f}  {row['mode']:14s} {row['e_run_mm']:10.2f} {row['e_twin_mm']:12.2f}")
    print("excess error energy over the twin reached", ", ".join(f"{k} by {v:.3f} s" for k, v in built.items())
          or "nothing: the run is at or below its twin")
    write("twin_trace", {"spec": {**vars(a), "config": a.config}, "e2": run.e2, "e2_twin": twin.e2,
                         "ratio": run.e2 / twin.e2, "excess_built_by_s": built, "updates": updates})


if __name__ == "__main__":
    main()

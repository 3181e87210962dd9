"""CPU cost of one 6 s closed-loop run, this tree against an older commit, side by side.

    taskset -c 1 python bench/sim_speed.py [--base 58ac93a] [--runs 15] [--strategies six_rule,timing_aware]

Costs measured in different sessions of a shared machine differ by more than the changes they
are to judge, so both trees run in one bench, each in a worker process of its own (both are
the package `ptdamp`), and the bench alternates between them run by run (ABBA, so a drift of
the machine falls on both alike). The older commit runs from `git archive` (bench/_baseline.py).
Each worker reports the process CPU time of `simulate` (case 3, the given seed, no faults) and
the run's e2, so the table also says how far apart the two trees computed the run.

Then, in this process, the Kalman step per sample: the estimator's written-out one against
filterpy's KalmanFilter on the same matrices, alternating, the reason the estimator has its
own (docs/control.md, §4).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import ROOT, package_of, short  # noqa: E402
from _report import write  # noqa: E402
from ptdamp.sim.results_doc import commit  # noqa: E402

WORKER = r"""
import json, sys, time
import ptdamp
from ptdamp.service.config import Config
from ptdamp.sim import closed_loop
from ptdamp.sim.timing import crank_events
root = sys.argv[1]
if not closed_loop.__file__.startswith(root):
    raise SystemExit(f"imported {closed_loop.__file__}, not the tree under {root}")
cfg = Config()
case, seed = int(sys.argv[2]), int(sys.argv[3])
events = crank_events(case, cfg.scenario.duration, seed)
for line in sys.stdin:
    strategy = line.strip()
    t = time.process_time()
    res = closed_loop.simulate(cfg, strategy, events, noise_seed=seed)
    cpu = time.process_time() - t
    print(json.dumps({"cpu_s": cpu, "e2": repr(res.e2), "e2_late": repr(res.e2_late)}), flush=True)
"""


class Worker:
    """One tree's simulate() in a process of its own: REV's from `path_dir` (bench/_baseline.py),
    this tree's from its editable install where `path_dir` is None."""

    def __init__(self, path_dir: Path | None, case: int, seed: int):
        env = dict(os.environ, PYTHONPATH=str(path_dir)) if path_dir else dict(os.environ)
        root = str(path_dir or ROOT)
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER, root, str(case), str(seed)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd="/")

    def run(self, strategy: str) -> dict:
        self.proc.stdin.write(strategy + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker ended (exit {self.proc.wait()})")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def filter_step_us(rounds: int = 7, steps: int = 2000) -> dict:
    """Best-of-`rounds` cost of one predict + update at the encoder's 1 ms, in us: the
    estimator's own, filterpy's KalmanFilter on its cached matrices, and filterpy's functional
    predict/update on the same matrices (the form its authors give for a fixed model)."""
    from filterpy.kalman import KalmanFilter
    from filterpy.kalman import predict as fp_predict, update as fp_update
    from ptdamp.service.config import Config
    from ptdamp.service.control.estimator import SwitchedKalman
    from ptdamp.service.control.model import input_matrix, noise_matrix, system_matrix, zoh
    from ptdamp.service.control.sdc import noise_integral
    cfg = Config()
    p, noise = cfg.plant, cfg.controller.estimator
    ours = SwitchedKalman(p, noise)
    ours.reset(0.0, -0.02)
    clock = iter(range(1, 10 ** 9))
    phi, gam = zoh(system_matrix(p, 1), input_matrix(p), 1e-3)
    q = noise_integral(system_matrix(p, 1), noise_matrix(p), noise.intensity, 1e-3)
    kf = KalmanFilter(dim_x=6, dim_z=1, dim_u=2)
    kf.H, kf.R, kf.inv = np.eye(1, 6, 0), np.array([[noise.encoder]]), np.reciprocal
    kf.x, kf.P = ours.x.copy(), ours.P.copy()
    u, z = np.array([-3.0, 0.0]), np.array([-0.02])
    fx, fP = ours.x.copy(), ours.P.copy()

    def functional():
        nonlocal fx, fP
        fx, fP = fp_predict(fx, fP, F=phi, Q=q, u=u, B=gam)
        fx, fP = fp_update(fx, fP, z, kf.R, H=kf.H)

    steps_of = {"written_out": lambda: ours.step(next(clock) * 1e-3, -0.02, -3.0),
                "filterpy": lambda: (kf.predict(u=u, B=gam, F=phi, Q=q), kf.update(z)),
                "filterpy_functional": functional}
    best = dict.fromkeys(steps_of, float("inf"))
    for _ in range(rounds):
        for name, fn in steps_of.items():
            best[name] = min(best[name], timeit.timeit(fn, number=steps) / steps * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="58ac93a", help="the older commit")
    ap.add_argument("--runs", type=int, default=15, help="timed runs per strategy and tree")
    ap.add_argument("--strategies", default="six_rule,timing_aware")
    ap.add_argument("--case", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    strategies = args.strategies.split(",")
    base = short(args.base)
    head = commit()
    with tempfile.TemporaryDirectory(prefix="sim_speed_") as tmp:
        workers = {}
        try:
            workers = {"base": Worker(package_of(base, Path(tmp)), args.case, args.seed),
                       "this": Worker(None, args.case, args.seed)}
            for w in workers.values():  # the designs and gain tables are solved once per process
                for strategy in strategies:
                    w.run(strategy)
            cpu = {(side, s): [] for side in workers for s in strategies}
            e2 = {}
            for i in range(args.runs):
                for strategy in strategies:
                    order = ("base", "this") if i % 2 == 0 else ("this", "base")
                    for side in order:
                        out = workers[side].run(strategy)
                        cpu[side, strategy].append(out["cpu_s"])
                        e2[side, strategy] = (out["e2"], out["e2_late"])
        finally:
            for w in workers.values():
                w.close()

    figures = {"base": base, "this": head, "case": args.case, "seed": args.seed, "runs": args.runs,
               "cpu": "process CPU time of one simulate() call, s"}
    print(f"{'strategy':<14}{base + ' median':>16}{'this median':>14}{'ratio':>8}   min {base} / this   e2 apart (rel.)")
    for strategy in strategies:
        b, t = cpu["base", strategy], cpu["this", strategy]
        ratio = statistics.median(b) / statistics.median(t)
        (e_b, _), (e_t, _) = e2["base", strategy], e2["this", strategy]
        apart = abs(float(e_t) - float(e_b)) / float(e_b)
        print(f"{strategy:<14}{statistics.median(b):>16.3f}{statistics.median(t):>14.3f}{ratio:>7.2f}x"
              f"   {min(b):.3f} / {min(t):.3f}   {apart:.1e}")
        figures[strategy] = {"base_median_s": statistics.median(b), "this_median_s": statistics.median(t),
                             "base_min_s": min(b), "this_min_s": min(t), "ratio_of_medians": ratio,
                             "e2_relative_difference": apart, "e2": e_t, "e2_base": e_b}
    figures["kalman_step_us"] = step = filter_step_us()
    rows = [f"| `{s}` | {figures[s]['base_median_s']:.3f} s | {figures[s]['this_median_s']:.3f} s | "
            f"**{figures[s]['ratio_of_medians']:.2f}×** | {figures[s]['e2_relative_difference']:.0e} |" for s in strategies]
    table = "\n".join([
        f"| one 6 s run of case {args.case}, seed {args.seed} | `{base}` (CPU, median of {args.runs}) | this tree | "
        "faster by | e2 apart (relative) |", "|---|---|---|---|---|", *rows, "",
        f"The Kalman step per sample, best of 7 × 2000: {step['written_out']:.1f} µs written out, "
        f"{step['filterpy']:.1f} µs through filterpy's `KalmanFilter` on the same matrices, "
        f"{step['filterpy_functional']:.1f} µs through its functional `predict`/`update` on them."])
    write("sim_speed", figures, table)


if __name__ == "__main__":
    main()

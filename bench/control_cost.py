"""Cost of the control core: one 6 s closed-loop six_rule run, and each Controller call.

    python bench/control_cost.py [--runs N]

Target (issue 2): one run in <= 0.2 s of one core (30x real time). Per-call costs come
from the same run with the Controller's methods timed one by one, for six_rule and for
timing_aware, whose update (latch-instant prediction + interpolated gain) sits on the
daemon's answer path (issue 5: it must stay within the service's latency target).
"""
import argparse
import statistics
import time
from dataclasses import replace

import ptdamp  # noqa: F401,E402  (sets single-threaded BLAS before numpy)
from _report import percentiles, write  # noqa: E402

from ptdamp.service.config import Config  # noqa: E402
from ptdamp.service.control import timing_aware  # noqa: E402
from ptdamp.service.control.controller import Controller  # noqa: E402
from ptdamp.sim.closed_loop import simulate  # noqa: E402
from ptdamp.sim.timing import crank_events  # noqa: E402


TARGET_RUN_S = 0.2  # issue 2: 30x real time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=10)
    args = ap.parse_args()
    cfg = Config()
    ev = crank_events(3, cfg.scenario.duration, 0)
    simulate(cfg, "six_rule", ev)  # warm caches
    cpu = []
    for _ in range(args.runs):
        t = time.process_time()
        simulate(cfg, "six_rule", ev)
        cpu.append(time.process_time() - t)

    samples = {"encoder": [], "tick": [], "update": [], "answer": []}  # answer: update's half before the send
    originals = {name: getattr(Controller, name) for name in samples}

    def timed(name):
        fn = originals[name]

        def wrapper(self, *a, **kw):
            t0 = time.perf_counter()
            out = fn(self, *a, **kw)
            samples[name].append(time.perf_counter() - t0)
            return out
        return wrapper

    for name in samples:
        setattr(Controller, name, timed(name))
    for seed in range(3):
        simulate(cfg, "six_rule", crank_events(3, cfg.scenario.duration, seed))
    per_update = {"six_rule": samples["update"]}
    per_answer = {"six_rule": samples["answer"]}
    samples["update"], samples["answer"] = [], []
    for seed in range(3):
        simulate(cfg, "timing_aware", crank_events(3, cfg.scenario.duration, seed))
    per_update["timing_aware"] = samples.pop("update")
    per_answer["timing_aware"] = samples.pop("answer")
    for name, fn in originals.items():
        setattr(Controller, name, fn)
    timing_aware.gain_table.cache_clear()  # the runs above solved it: time a solve, not the cache
    t = time.perf_counter()
    Controller.from_settings(cfg.plant, replace(cfg.controller, strategy="timing_aware"))
    startup_timing_aware = time.perf_counter() - t
    # one SDC period of estimator work: the samples that arrive in it plus the tick
    per_period = cfg.controller.period * cfg.encoder.rate
    run_s = statistics.median(cpu)
    per_period_us = statistics.median(samples["encoder"]) * 1e6 * per_period + statistics.median(samples["tick"]) * 1e6
    calls = {"encoder sample (Kalman step)": percentiles(samples["encoder"]),
             "tick (SDC + 31-step predictor)": percentiles(samples["tick"]),
             "update six_rule (compensation + safety + trace)": percentiles(per_update["six_rule"]),
             "of which before the send (Controller.answer), six_rule": percentiles(per_answer["six_rule"]),
             "update timing_aware (latch-instant prediction + interpolated gain + safety)":
                 percentiles(per_update["timing_aware"]),
             "of which before the send (Controller.answer), timing_aware": percentiles(per_answer["timing_aware"])}
    table = "\n".join([
        "| what | measured | target |", "|---|---|---|",
        f"| one 6 s closed-loop `six_rule` run (CPU, median of {args.runs}) | {run_s:.3f} s "
        f"({cfg.scenario.duration / run_s:.0f}× real time) | ≤ {TARGET_RUN_S} s (30×): "
        f"{'met' if run_s <= TARGET_RUN_S else '**missed**'} |",
        *(f"| {what} | p50 {p['p50_us']:.0f} µs, p99 {p['p99_us']:.0f} µs | |" for what, p in calls.items()),
        f"| `timing_aware` start-up (its gain table; at a SIGHUP reload solved beside the loop) | "
        f"{startup_timing_aware:.2f} s | |",
        f"| estimator + predictor + SDC per {cfg.controller.period * 1e3:.0f} ms period | {per_period_us / 1e3:.2f} ms "
        f"({100 * per_period_us / (cfg.controller.period * 1e6):.1f} % of one core) | |"])
    write("control_cost", {
        "run_6s_six_rule_cpu_s": {"median": run_s, "min": min(cpu), "runs": args.runs},
        "realtime_factor": cfg.scenario.duration / run_s,
        "target_run_cpu_s": TARGET_RUN_S,
        **calls,
        "timing_aware start-up (controller with its gain grid), s": startup_timing_aware,
        "estimator+predictor+SDC per period, median us": per_period_us,
    }, table)


if __name__ == "__main__":
    main()

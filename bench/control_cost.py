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

    samples = {"encoder": [], "tick": [], "update": []}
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
    samples["update"] = []
    for seed in range(3):
        simulate(cfg, "timing_aware", crank_events(3, cfg.scenario.duration, seed))
    per_update["timing_aware"] = samples.pop("update")
    for name, fn in originals.items():
        setattr(Controller, name, fn)
    timing_aware.gain_table.cache_clear()  # the runs above solved it: time a solve, not the cache
    t = time.perf_counter()
    Controller.from_settings(cfg.plant, replace(cfg.controller, strategy="timing_aware"))
    startup_timing_aware = time.perf_counter() - t
    # one SDC period of estimator work: the samples that arrive in it plus the tick
    per_period = cfg.controller.period * cfg.encoder.rate
    write("control_cost", {
        "run_6s_six_rule_cpu_s": {"median": statistics.median(cpu), "min": min(cpu), "runs": args.runs},
        "realtime_factor": cfg.scenario.duration / statistics.median(cpu),
        "target_run_cpu_s": 0.2,
        "encoder_sample (Kalman step)": percentiles(samples["encoder"]),
        "tick (SDC + predictor)": percentiles(samples["tick"]),
        "update six_rule (compensation + safety)": percentiles(per_update["six_rule"]),
        "update timing_aware (latch-instant prediction + gain + safety)": percentiles(per_update["timing_aware"]),
        "timing_aware start-up (controller with its gain grid), s": startup_timing_aware,
        "estimator+predictor+SDC per period, median us":
            statistics.median(samples["encoder"]) * 1e6 * per_period + statistics.median(samples["tick"]) * 1e6,
    })


if __name__ == "__main__":
    main()

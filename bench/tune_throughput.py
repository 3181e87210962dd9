"""A tuning job's wall time and throughput, on local processes and through a Dask LocalCluster.

    python bench/tune_throughput.py [--workers 2] [--maxfev 8]

The same job both ways (six_rule, knobs q_xb and v_max, cases 3 and 7, plants nominal and
all_three, 2 training and 2 validation seeds): wall time, runs, and simulated seconds per
wall second. The cluster's result must equal the local one (the figures say whether it did).
"""
import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import ptdamp  # noqa: F401,E402  (single-threaded BLAS before numpy)
from _report import write  # noqa: E402

from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim import executors, tune  # noqa: E402


def timed(cfg, job, scheduler=None, workers=None) -> tuple[tune.TuneResult, float]:
    t = time.perf_counter()
    with executors.executor(scheduler, workers) as pool:
        res = tune.tune(cfg, job, pool, log=lambda line: None)
    return res, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--maxfev", type=int, default=8)
    args = ap.parse_args()
    from distributed import LocalCluster

    cfg = Config()
    job = tune.TuneJob("six_rule", ("q_xb", "v_max"), (3, 7), 2, ("nominal", "all_three"), 0.03, args.maxfev, 2)
    local, wall_local = timed(cfg, job, workers=args.workers)
    t = time.perf_counter()
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cl:
        cluster_start = time.perf_counter() - t
        remote, wall_remote = timed(cfg, job, scheduler=cl.scheduler_address)
    sim_s = local.runs * cfg.scenario.duration
    same = [(e.values, e.objective) for e in local.history] == [(e.values, e.objective) for e in remote.history] \
        and local.after == remote.after
    write("tune_throughput", {
        "job": {"strategy": job.strategy, "knobs": job.knobs, "cases": job.cases, "plants": job.plants,
                "seeds": job.seeds, "validate_seeds": job.validate_seeds, "maxfev": job.maxfev},
        "runs": local.runs, "simulated_s": sim_s, "workers": args.workers,
        "local_processes": {"wall_s": round(wall_local, 2), "simulated_s_per_s": round(sim_s / wall_local, 1)},
        "dask_localcluster": {"cluster_start_s": round(cluster_start, 2), "wall_s": round(wall_remote, 2),
                              "simulated_s_per_s": round(sim_s / wall_remote, 1)},
        "cluster_result_equals_local": same,
    })


if __name__ == "__main__":
    main()

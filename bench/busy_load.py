"""The closed loop over the bus while other work loads the machine (issue 10's load test).

    python bench/busy_load.py [--loads 0,2,4] [--priorities default,configured] [--rounds 3]
                              [--strategies six_rule,timing_aware,none,open_loop] [--config FILE]

(another --config than the shipped rig.toml writes bench/results/busy_load.STEM.json)

For each N in --loads, N busy loops (plain processes at the default priority, on any CPU) run
while the virtual rig plays the tip-in against the service on udp_multicast, with the service
at the default priority ([service] realtime_priority = 0) and at its configured SCHED_FIFO
priority. The rig runs at SCHED_FIFO 50 where allowed, as hardware keeps real time. Each run
is judged against open loop under the same load and priority, and against the offline run with
the same timing (same case, seed, noise and tick phase). The bus runs carry the actuator's
ActuatorFeedback, so the supervisor sees each miss. A run the rig flags SPOILED is reported as
such: it is not a result about the controller's timing. What a spoiled run still says is
whether the service's commands were its core's for what it received: each run's own log is
replayed (`ptdamp replay`), and the count of commands that differ is printed and kept.

A starved service misses a different share of its updates in each run, and one run per
strategy compared runs starved to different degrees: in one round six_rule scored 0.79 against
open loop's 0.51, in the next 0.08 against 0.27 (2026-12-17, 4 loops, default priority, a
scratch loop of these calls before the rounds were here). So the strategies run in rounds, one run each,
their order turned by one per round so that none always runs first after the loops start, and
each is judged against the open-loop run of its own round: the ratio's geometric mean over
the rounds, with a 95 % t-interval on its logarithm.

A run worse than its round's open loop, or more than 10 % above its offline twin at the
configured priority (the two bars of issue 10), keeps its record: the service's journal (with
its account of late answers) and the rig's bus log (`ptdamp report` reads it) go to
bench/results/busy_load.kept/LOAD-PRIORITY-rROUND-STRATEGY/ (emptied at the start of a run). A starved timing_aware run of
2026-12-18 could not be explained because its journal went with the temporary folder.
"""
import argparse
import shutil
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import RESULTS, write  # noqa: E402
from ptdamp import configs  # noqa: E402
from ptdamp.service.config import load  # noqa: E402
from ptdamp.sim import demo, replay  # noqa: E402

BUSY = "while True: pass"


VS_OFFLINE_BAR = 10.0  # %, at the configured priority


def run(cfg, strategy: str, workdir: Path) -> dict:
    """One run in its own `workdir`, which then holds the service's journal, its own bus log and
    the rig's. The service's log is replayed (sim/replay.py): however starved, every command it
    sent must be its core's for what it received; `replay_differ` counts those that are not."""
    workdir.mkdir(parents=True)
    rep = demo.run_over_bus(cfg, strategy, "nominal", workdir / "rig.log", workdir,
                            service_record=workdir / "service.log")
    off = demo.offline(cfg, strategy, "nominal", rep.controller_tick_phase)
    again = replay.replay(str(workdir / "service.log"), replace(cfg, controller=replace(cfg.controller,
                                                                                        strategy=strategy)))
    return {"e2": round(rep.e2, 5), "offline_e2": round(off, 5), "vs_offline_percent": round(100 * (rep.e2 - off) / off, 1),
            "updates": rep.updates, "missed": rep.missed, "missed_in_stalls": rep.missed_in_stalls,
            "answer_rtt_p99_us": round(rep.answer_rtt_us["p99"]), "spoiled": rep.spoiled, "rig": rep.priority,
            "service_late": rep.service_late, "replayed": again.commands,
            "replay_differ": len(again.mismatches) + again.unmatched}


def keep(run_dir: Path, kept: Path) -> None:
    """Copy a run's record: its regular files (journal, bus log, config). The service's sd_notify
    socket is in the same folder and cannot be copied (a run of 2026-12-18 crashed on it and lost
    the whole table)."""
    shutil.copytree(run_dir, kept, dirs_exist_ok=True,
                    ignore=lambda folder, names: [n for n in names if not (Path(folder, n).is_file() or Path(folder, n).is_dir())])


def bad(row: dict, priority: str) -> bool:
    """Worse than open loop of its round, or at the configured priority off its offline twin."""
    return (row["vs_open_loop"] or 0.0) > 1.0 or (priority == "configured" and row["vs_offline_percent"] > VS_OFFLINE_BAR)


def ratio_summary(ratios: list[float]) -> dict:
    """The geometric mean of per-round ratios and its 95 % t-interval (None with one round)."""
    logs = np.log(ratios)
    mean = float(np.exp(logs.mean()))
    if len(logs) < 2:
        return {"geomean": round(mean, 3), "ci95": None}
    half = stats.t.ppf(0.975, len(logs) - 1) * logs.std(ddof=1) / np.sqrt(len(logs))
    return {"geomean": round(mean, 3), "ci95": [round(float(np.exp(logs.mean() - half)), 3),
                                                 round(float(np.exp(logs.mean() + half)), 3)]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--loads", default="0,2,4", help="numbers of busy loops")
    ap.add_argument("--priorities", default="default,configured")
    ap.add_argument("--rounds", type=int, default=3, help="runs of each strategy, in turned order")
    ap.add_argument("--strategies", default="six_rule,timing_aware,none,open_loop")
    ap.add_argument("--config", default=str(configs.path("rig.toml")))
    args = ap.parse_args()
    base = load(args.config)
    strategies = args.strategies.split(",")
    priorities = {"default": 0, "configured": base.service.realtime_priority}
    results = {}
    # another configuration's figures go beside the shipped one's, not over them
    stem = Path(args.config).stem
    name = "busy_load" if stem == "rig" else f"busy_load.{stem.removeprefix('rig.')}"
    kept = RESULTS / f"{name}.kept"
    shutil.rmtree(kept, ignore_errors=True)
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.loads.split(",")):
            busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]
            try:
                for prio_name in args.priorities.split(","):
                    prio = priorities[prio_name]
                    cfg = replace(base, service=replace(base.service, realtime_priority=prio))
                    rounds = []
                    for k in range(args.rounds):
                        order = strategies[k % len(strategies):] + strategies[:k % len(strategies)]
                        label = f"{n}-{prio_name}-r{k}"
                        rows = {s: run(cfg, s, Path(tmp) / f"{label}-{s}") for s in order}
                        ol = rows.get("open_loop", {}).get("e2")
                        for s in strategies:
                            r = rows[s]
                            r["vs_open_loop"] = round(r["e2"] / ol, 3) if ol else None
                            if bad(r, prio_name):
                                r["kept"] = str(kept / f"{label}-{s}")
                                keep(Path(tmp) / f"{label}-{s}", Path(r["kept"]))
                            print(f"busy {n}, service priority {prio_name} ({prio}), round {k}: {s:>12} ||e||_2 "
                                  f"{r['e2']:.4f} (offline {r['offline_e2']:.4f}, {r['vs_offline_percent']:+.1f} %; "
                                  f"{r['vs_open_loop']}x open loop), missed {r['missed']}/{r['updates'] + r['missed']} "
                                  f"({r['missed_in_stalls']} in stalls), rtt p99 {r['answer_rtt_p99_us']} us, "
                                  f"replayed {r['replayed']} commands, {r['replay_differ']} differ"
                                  f"{', SPOILED' if r['spoiled'] else ''}{', kept in ' + r['kept'] if 'kept' in r else ''}",
                                  flush=True)
                        rounds.append(rows)
                    summary = {s: {"e2": [r[s]["e2"] for r in rounds], "missed": [r[s]["missed"] for r in rounds],
                                   "spoiled": sum(r[s]["spoiled"] for r in rounds),
                                   "replay_differ": sum(r[s]["replay_differ"] for r in rounds)} for s in strategies}
                    if "open_loop" in strategies:
                        for s in strategies:
                            summary[s]["vs_open_loop"] = ratio_summary([r[s]["vs_open_loop"] for r in rounds])
                            print(f"busy {n}, service priority {prio_name}: {s:>12} against open loop over "
                                  f"{args.rounds} rounds: {summary[s]['vs_open_loop']}", flush=True)
                    results[f"busy {n}, service {prio_name} priority"] = {"rounds": rounds, "summary": summary}
            finally:
                for p in busy:
                    p.kill()
                    p.wait()
    write(name, {"config": args.config, "case": base.scenario.case, "seed": base.scenario.seed,
                 "rounds": args.rounds, "runs": results})


if __name__ == "__main__":
    main()

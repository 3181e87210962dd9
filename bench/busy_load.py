"""The closed loop over the bus while other work loads the machine (issue 10's load test).

    python bench/busy_load.py [--loads 0,2,4] [--strategies six_rule,timing_aware,none,open_loop] [--config FILE]

(another --config than the shipped rig.toml writes bench/results/busy_load.STEM.json)

For each N in --loads, N busy loops (plain processes at the default priority, on any CPU) run
while the virtual rig plays the tip-in against the service on udp_multicast, once with the
service at the default priority ([service] realtime_priority = 0) and once at its configured
SCHED_FIFO priority. The rig runs at SCHED_FIFO 50 where allowed, as hardware keeps real
time. Each run is judged against open loop under the same load and priority, and against the
offline run with the same timing (same case, seed, noise and tick phase). The bus runs carry
the actuator's ActuatorFeedback, so the supervisor sees each miss. A run the rig flags
SPOILED is reported as such: it is not a result about the controller.
"""
import argparse
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp import configs  # noqa: E402
from ptdamp.service.config import load  # noqa: E402
from ptdamp.sim import demo  # noqa: E402

BUSY = "while True: pass"


def run(cfg, strategy: str, workdir: Path) -> dict:
    rep = demo.run_over_bus(cfg, strategy, "nominal", None, workdir)
    off = demo.offline(cfg, strategy, "nominal", rep.controller_tick_phase)
    return {"e2": round(rep.e2, 5), "offline_e2": round(off, 5), "vs_offline_percent": round(100 * (rep.e2 - off) / off, 1),
            "updates": rep.updates, "missed": rep.missed, "missed_in_stalls": rep.missed_in_stalls,
            "answer_rtt_p99_us": round(rep.answer_rtt_us["p99"]), "spoiled": rep.spoiled, "rig": rep.priority}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--loads", default="0,2,4", help="numbers of busy loops")
    ap.add_argument("--strategies", default="six_rule,timing_aware,none,open_loop")
    ap.add_argument("--config", default=str(configs.path("rig.toml")))
    args = ap.parse_args()
    base = load(args.config)
    strategies = args.strategies.split(",")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in args.loads.split(",")):
            busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]
            try:
                for prio_name, prio in (("default", 0), ("configured", base.service.realtime_priority)):
                    cfg = replace(base, service=replace(base.service, realtime_priority=prio))
                    rows = {s: run(cfg, s, Path(tmp)) for s in strategies}
                    ol = rows.get("open_loop", {}).get("e2")
                    for s, r in rows.items():
                        r["vs_open_loop"] = round(r["e2"] / ol, 3) if ol else None
                        print(f"busy {n}, service priority {prio_name} ({prio}): {s:>12} ||e||_2 {r['e2']:.4f} "
                              f"(offline {r['offline_e2']:.4f}, {r['vs_offline_percent']:+.1f} %; "
                              f"{r['vs_open_loop']}x open loop), missed {r['missed']}/{r['updates'] + r['missed']} "
                              f"({r['missed_in_stalls']} in stalls), rtt p99 {r['answer_rtt_p99_us']} us"
                              f"{', SPOILED' if r['spoiled'] else ''}", flush=True)
                    results[f"busy {n}, service {prio_name} priority"] = rows
            finally:
                for p in busy:
                    p.kill()
                    p.wait()
    # another configuration's figures go beside the shipped one's, not over them
    stem = Path(args.config).stem
    name = "busy_load" if stem == "rig" else f"busy_load.{stem.removeprefix('rig.')}"
    write(name, {"config": args.config, "case": base.scenario.case, "seed": base.scenario.seed, "runs": results})


if __name__ == "__main__":
    main()

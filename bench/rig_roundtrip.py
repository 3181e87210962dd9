"""Trigger-to-command round trip as the virtual rig sees it, its own lateness, and the
updates that latch windows of 1, 2 and 5 ms would miss.

    python bench/rig_roundtrip.py [--runs 3] [--interface udp_multicast|socketcan] [--channel vcan0]

On vcan0 inside User-Mode Linux: tests/vcan/run.sh bench/rig_roundtrip.py --interface socketcan
"""
import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim import demo  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default=None)
    args = ap.parse_args()
    cfg = Config()
    reports = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            rep = demo.run_over_bus(cfg, "six_rule", "nominal", None, Path(tmp), args.interface, args.channel)
            print(f"run {i + 1}: {rep.line()}; round trip {rep.answer_rtt_us}", flush=True)
            reports.append(rep)
    rtt = {k: float(np.median([r.answer_rtt_us[k] for r in reports])) for k in ("p50", "p99")}
    rtt["max"] = float(max(r.answer_rtt_us["max"] for r in reports))
    lat = {"p50": float(np.median([r.lateness_us["p50"] for r in reports])),
           "p99": float(np.median([r.lateness_us["p99"] for r in reports])),
           "max": float(max(r.lateness_us["max"] for r in reports))}
    triggers = sum(r.updates + r.missed for r in reports)
    write(f"rig_roundtrip_{args.interface}", {
        "interface": args.interface, "channel": args.channel or cfg.bus.channel, "runs": args.runs,
        "triggers": triggers,
        "round_trip_us (median of runs' p50/p99, max of max)": rtt,
        "missed_with_latch_window_ms": {w: sum(r.missed_at_window[w] for r in reports) for w in (1, 2, 5)},
        "missed_at_configured_window": sum(r.missed for r in reports),
        "rig_lateness_us": lat,
        "spoiled_runs": sum(r.spoiled for r in reports),
        "e2_per_run": [round(r.e2, 5) for r in reports],
    })


if __name__ == "__main__":
    main()

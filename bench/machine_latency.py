"""How well this machine keeps time by itself: a bare 1 kHz sleep loop, nothing else, at the
rig's real-time priority where allowed. Its stalls are the floor under every real-time figure
of the rig and the service; a run with a stall longer than the latch window is one the rig
flags as spoiled (sim/rig.py).

    python bench/machine_latency.py [--runs 3] [--seconds 6] [--priority 50] [--cpu N]

With --cpu it runs pinned to that CPU and writes machine_latency.cpuN.json: started on each CPU at
once, it shows whether the host freezes the CPUs together or each on its own (sim/canary.py).
"""
import os
import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import percentiles, write  # noqa: E402
from ptdamp.service import realtime  # noqa: E402


def one_run(seconds: float) -> list[float]:
    late, t = [], time.monotonic()
    end = t + seconds
    while t < end:
        t += 0.001
        if (left := t - time.monotonic()) > 0:
            time.sleep(left)
        late.append(time.monotonic() - t)
    return late


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--priority", type=int, default=50)
    ap.add_argument("--cpu", type=int, default=-1, help="pin to this CPU; -1: do not pin")
    args = ap.parse_args()
    if args.cpu >= 0:
        os.sched_setaffinity(0, {args.cpu})
    runs = []
    with realtime.fifo(args.priority) as granted:
        for _ in range(args.runs):
            late = one_run(args.seconds)
            us = [x * 1e6 for x in late]
            row = {**percentiles(late), "over_1ms": sum(x > 1000 for x in us), "over_4ms": sum(x > 4000 for x in us),
                   "over_5ms": sum(x > 5000 for x in us)}
            print(row, flush=True)
            runs.append(row)
    steal = int(Path("/proc/stat").read_text().split("\n")[0].split()[8])
    write("machine_latency" + (f".cpu{args.cpu}" if args.cpu >= 0 else ""), {"priority": granted, "cpu": args.cpu,
                              "seconds_per_run": args.seconds, "lateness_us_per_run": runs,
                              "cpu_steal_ticks_since_boot": steal})


if __name__ == "__main__":
    main()

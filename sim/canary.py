"""A watch on the CPU the service runs on, kept beside it while the rig runs.

On a VM the host freezes each virtual CPU on its own: two 1 kHz sleepers at SCHED_FIFO 50, one
pinned to each CPU of this 2-core VM for 30 s at once, saw 8.4 ms and 7.1 ms stalls on one CPU
while the other ran on time, and an 8.7 ms stall on the other at a third moment (`python
bench/machine_latency.py --cpu 0` and `--cpu 1` started together). The rig's own lateness
measures only the CPU the rig runs on; a service frozen on the other one misses its latch
window with the rig on time (CI, once in each of two runs: an answer later than 5 ms with the
rig at most 1.9 ms late). So the service is pinned to one CPU, the rig to the others, and this
sleeper to the service's CPU at a priority above the service's: the service's own work cannot
delay it, only the machine can.

It runs as its own process (`python -m ptdamp.sim.canary`), never as a thread of the rig's:
a thread would wait for the interpreter lock while the rig computes, and report the rig's work
as the machine's stalls.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

from ptdamp.service import realtime

STALL_S = 1e-3  # as the rig's SPOILED_US: a stall longer than this falsifies the timing
PERIOD_S = 1e-3


@dataclass
class CpuWatch:
    cpu: int
    priority: str  # the scheduling the sleeper ran under, as granted or not
    stalls: list[tuple[float, float]] = field(default_factory=list)  # (from, to), time.time()
    max_late_s: float = 0.0


def watch(stop) -> tuple[list[tuple[float, float]], float]:
    """Sleep to each millisecond until `stop()`; the stretches it woke more than STALL_S late,
    on the wall clock the bus stamps frames with, and its largest lateness."""
    mono0, wall0 = time.monotonic(), time.time()
    stalls, worst, t = [], 0.0, mono0
    while not stop():
        t += PERIOD_S
        if (left := t - time.monotonic()) > 0:
            time.sleep(left)
        late = time.monotonic() - t
        worst = max(worst, late)
        if late > STALL_S:
            start = wall0 + (t - mono0)
            stalls.append((start, start + late))
            t = time.monotonic()  # one stall, not a run of catch-up wakes
    return stalls, worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cpu", type=int, required=True)
    ap.add_argument("--priority", type=int, required=True)
    args = ap.parse_args()
    granted = "; ".join(realtime.apply(args.priority, args.cpu, lock_memory=False))
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    print("watching", flush=True)
    stalls, worst = watch(lambda: bool(stopping))
    print(json.dumps({"priority": granted, "stalls": stalls, "max_late_s": worst}), flush=True)


@contextmanager
def watching(cpu: int, priority: int):
    """The sleeper on `cpu` while the block runs; yields the CpuWatch it fills in at the end."""
    proc = subprocess.Popen([sys.executable, "-m", "ptdamp.sim.canary", "--cpu", str(cpu), "--priority", str(priority)],
                            stdout=subprocess.PIPE, text=True)
    result = CpuWatch(cpu, "not started")
    try:
        if proc.stdout.readline().strip() != "watching":
            raise RuntimeError(f"the CPU watch on CPU {cpu} did not start")
        yield result
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        if out.strip():
            got = json.loads(out.strip().splitlines()[-1])
            result.priority, result.max_late_s = got["priority"], got["max_late_s"]
            result.stalls = [tuple(s) for s in got["stalls"]]


@contextmanager
def pinned(cpus: set[int]):
    """The calling thread on `cpus` while the block runs, then where it could run before."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


if __name__ == "__main__":
    main()

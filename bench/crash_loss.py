"""What a crash costs the service's live record, and what keeping it costs the service.

    python bench/crash_loss.py [--runs 6] [--strategy six_rule] [--folder DIR]

Each run is the demo's (`ptdamp run` and the virtual rig as two processes on udp_multicast),
the service killed with SIGKILL at an instant drawn from 1.5-5.5 s into the tip-in. Per run:
how long before the kill the record's last frame is stamped, and the commands the rig
received before the kill that the record lacks, with the oldest of them (how far back a crash
reached). Then the price of the flushing (drivers/record.py) on the disk under DIR (default:
the checkout's): the flush the loop does when it waits, and the data sync the record's thread
does after it, each on 50 ms of the service's lines. A power cut loses what a SIGKILL does plus
what the sync had not finished: one sync at most.
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import percentiles, write  # noqa: E402
from ptdamp.drivers.codec import Codec  # noqa: E402
from ptdamp.drivers.record import FLUSH_EVERY, read_log  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim import demo  # noqa: E402


def crash(workdir: Path, strategy: str, at: float) -> dict:
    rig_log, service_log = workdir / "rig.log", workdir / "service.log"
    rep = demo.run_over_bus(Config(), strategy, "nominal", rig_log, workdir, service_record=service_log,
                            kill_service_at=at)
    killed = rep.service_killed_at
    torque = Codec().frame_id("torque_command")
    kept = list(read_log(str(service_log)))
    kept_commands = {f.data for f in kept if f.arbitration_id == torque}
    received = [f for f in read_log(str(rig_log)) if f.arbitration_id == torque and f.timestamp <= killed]
    lost = [killed - f.timestamp for f in received if f.data not in kept_commands]
    return {"killed_at_s": at, "frames_kept": len(kept), "last_frame_before_kill_ms": 1e3 * (killed - kept[-1].timestamp),
            "commands_received_by_rig": len(received), "commands_lost": len(lost),
            "oldest_lost_before_kill_ms": 1e3 * max(lost) if lost else 0.0,
            "lines_per_s": len(kept) / (kept[-1].timestamp - kept[0].timestamp), "spoiled": rep.spoiled}


def cost(folder: Path, lines: int, samples: int) -> dict:
    """The loop's flush and the thread's data sync of `lines` lines of a record's length,
    `samples` times, in a file of their own under `folder`."""
    line = "(1797917624.123456) vcan0 110#0011223344556677 R\n"
    flushes, syncs = [], []
    with tempfile.TemporaryDirectory(dir=folder) as tmp, open(Path(tmp) / "cost.log", "w") as f:
        for _ in range(samples):
            f.write(line * lines)
            t0 = time.perf_counter()
            f.flush()
            t1 = time.perf_counter()
            os.fdatasync(f.fileno())
            syncs.append(time.perf_counter() - t1)
            flushes.append(t1 - t0)
            time.sleep(FLUSH_EVERY)  # as often as the record: the disk's cache between syncs as in a run
    return {"lines": lines, "flush": percentiles(flushes), "fdatasync": percentiles(syncs)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--strategy", default="six_rule")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--folder", default=str(ROOT), help="where the cost is measured: the record's disk")
    ap.add_argument("--samples", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    runs = []
    for n in range(args.runs):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(crash(Path(tmp), args.strategy, float(rng.uniform(1.5, 5.5))))
        r = runs[-1]
        print(f"run {n}: killed at {r['killed_at_s']:.2f} s; record's last frame {r['last_frame_before_kill_ms']:.1f} ms "
              f"before; {r['commands_lost']} of {r['commands_received_by_rig']} commands lost, the oldest "
              f"{r['oldest_lost_before_kill_ms']:.1f} ms before{' (SPOILED)' if r['spoiled'] else ''}", flush=True)
    rate = float(np.median([r["lines_per_s"] for r in runs]))
    paid = cost(Path(args.folder), round(rate * FLUSH_EVERY), args.samples)
    write("crash_loss", {
        "flush_every_s": FLUSH_EVERY, "runs": runs,
        "worst_last_frame_before_kill_ms": max(r["last_frame_before_kill_ms"] for r in runs),
        "worst_oldest_lost_ms": max(r["oldest_lost_before_kill_ms"] for r in runs),
        "commands_lost": [r["commands_lost"] for r in runs],
        "record_lines_per_s": rate, "cost_on": args.folder, "cost": paid})


if __name__ == "__main__":
    main()

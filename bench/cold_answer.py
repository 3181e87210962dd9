"""What an idle moment costs the next answer, and what the loop's warm-up (Daemon.rehearse) wins
back: a trigger's way from the daemon's hands to its command's send (decode, answer, pack), in
process on a fake port, after the loop has been idle for a while.

    python bench/cold_answer.py [--cycles 300]

Each cycle feeds 30 ms of encoder samples and a tick, as the rig does, then idles for the row's
time (asleep, as the loop is in its wait) and hands the daemon a trigger. The cycles alternate:
"cold", nothing runs between the tick and the trigger; "warmed", Daemon.rehearse runs just
before the idle, as the loop runs it before every wait. So the two share the machine's moment,
cycle by cycle. The loop waits at most about 1 ms on a rig (the encoder's 1 kHz); the longer
idles show how fast the machine forgets the path. The same computations every time: what moves
is where the path's code and data are when the trigger comes.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp.drivers.codec import RIG_TX, Codec  # noqa: E402
from ptdamp.service import checks  # noqa: E402
from ptdamp.service.daemon import Daemon  # noqa: E402
from tests.fake_port import FakePort  # noqa: E402

IDLES_MS = (0.0, 1.0, 5.0, 20.0)
WARM_UP = 20  # cycles of each row not counted


def measure(idle: float, cycles: int) -> dict[str, list[float]]:
    """Seconds from the trigger handed to the daemon to its command handed to the port, for the
    cold cycles and the warmed ones, which alternate."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "rig.toml").write_text("")
        clock, port, rig = [100.0], FakePort(), Codec(produce=RIG_TX, consume=())
        daemon = Daemon(checks.check(str(Path(tmp) / "rig.toml")), port, wall=lambda: clock[0])
        sent = []
        send = port.send
        port.send = lambda frame: sent.append(time.perf_counter()) or send(frame)
        frame = lambda name, signals, t: replace(rig.encode(name, signals), timestamp=t)  # noqa: E731
        took = {"cold": [], "warmed": []}
        for n in range(cycles):
            base = 100.0 + 0.03 * n
            for k in range(30):
                daemon.on_frame(frame("BodyEncoder", {"Position": -0.02 + 1e-4 * (k % 7)}, base + k * 1e-3))
            daemon.on_frame(frame("DriverDemand", {"Force": -3.0}, base))
            clock[0] = port.now = base + 0.030
            daemon.learn()
            daemon.tick(base + 0.030)
            trigger = frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                             "Event": n % 256}, base + 0.0301)
            clock[0] = port.now = base + 0.0301
            warm = n % 2 == 1
            if warm:
                daemon.rehearse()
            if idle:
                time.sleep(idle)
            t0 = time.perf_counter()
            daemon.on_frame(trigger)
            if n >= WARM_UP:
                took["warmed" if warm else "cold"].append(sent[-1] - t0)
            daemon.learn()
        return took


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=300)
    args = ap.parse_args()
    figures = {}
    for idle in IDLES_MS:
        for kind, took in measure(idle * 1e-3, args.cycles).items():
            us = sorted(x * 1e6 for x in took)
            figures[f"{idle:g} ms {kind}"] = {"p50_us": statistics.median(us), "p99_us": us[int(0.99 * (len(us) - 1))],
                                              "n": len(us)}
            print(f"idle {idle:g} ms, {kind}: {figures[f'{idle:g} ms {kind}']}", flush=True)
    hot = figures["0 ms cold"]["p50_us"]

    def cell(idle, kind):
        f = figures[f"{idle:g} ms {kind}"]
        return f"{f['p50_us']:.0f} / {f['p99_us']:.0f} µs ({f['p50_us'] / hot:.1f}×)"
    n = figures["0 ms cold"]["n"]
    table = "\n".join([f"| idle before the trigger ({n} triggers of each kind a row) | cold: p50 / p99 (p50 over the "
                       "hot one, cold at 0 ms) | warmed just before the idle |", "|---|---|---|",
                       *(f"| {idle:g} ms | {cell(idle, 'cold')} | {cell(idle, 'warmed')} |" for idle in IDLES_MS)])
    write("cold_answer", {"cycles": args.cycles, "figures": figures}, table)


if __name__ == "__main__":
    main()

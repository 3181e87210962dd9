"""What the bus port adds to python-can's own receive, on udp_multicast, against an earlier
revision's port: the port's share of the answer path's "to the loop".

    .venv/bin/python bench/port_receive.py [--baseline REV] [--rounds N] [--frames N]

In one process, a sender puts a CrankTrigger on a multicast group that a BusPort (with the
codec's filters, as the service opens it) and a bare python-can bus both listen to; after each
frame and a pause of 0.3 ms (so each receive is the first after a wait, as a trigger's is),
the two receive it, in turns that alternate which goes first. Per process: the median of each,
and the port's excess over python-can. Each round runs this checkout and the baseline in turn,
each in a fresh process (the baseline from `git archive REV`, bench/_baseline.py).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import rounds as in_rounds  # noqa: E402
from _report import write  # noqa: E402

GROUP, PORT = "239.74.163.9", 43199  # a group of its own: a service or rig running beside it is not heard


def measure(frames: int) -> dict:
    """µs per receive, median: through the port and through python-can, in this process's ptdamp."""
    from ptdamp.drivers.bus import BusPort
    from ptdamp.drivers.codec import Codec
    from ptdamp.drivers.frame import Frame
    from ptdamp.drivers.open_bus import open_bus

    codec = Codec()
    port = BusPort("udp_multicast", GROUP, codec.filters(), PORT, tx_ids=codec.tx_ids())
    sender = BusPort("udp_multicast", GROUP, None, PORT)
    port.open(), sender.open()
    bare = open_bus("udp_multicast", GROUP, None, PORT)  # python-can's bus, as the port opens it
    trigger = Frame(codec.frame_id("crank_trigger"), bytes(8))
    spans: dict[str, list[float]] = {"port": [], "python-can": []}
    try:
        for k in range(frames):
            sender.send(trigger)
            time.sleep(0.0003)
            turns = (("port", port.recv), ("python-can", bare.recv))
            for name, recv in turns if k % 2 else turns[::-1]:
                t0 = time.perf_counter()
                got = recv(0.0)
                spans[name].append(time.perf_counter() - t0)
                if got is None:
                    raise SystemExit(f"{name} received nothing within the pause")
    finally:
        sender.close()
        bare.shutdown()
        port.close()
    out = {name: statistics.median(v) * 1e6 for name, v in spans.items()}
    out["excess"] = out["port"] - out["python-can"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="d8d9e78")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4000)
    args = ap.parse_args()
    rounds = in_rounds("port_receive", f"measure({args.frames})", args.baseline, args.rounds)
    figures = {"baseline": args.baseline, "rounds": args.rounds, "frames": args.frames,
               "this tree": {k: statistics.median(now[k] for now, _ in rounds) for k in rounds[0][0]},
               "baseline tree": {k: statistics.median(then[k] for _, then in rounds) for k in rounds[0][1]},
               "excess, each round (this tree, baseline)": [(now["excess"], then["excess"]) for now, then in rounds]}
    write("port_receive", figures)


if __name__ == "__main__":
    main()

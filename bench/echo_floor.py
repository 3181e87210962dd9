"""The service's trigger-to-command round trip against the floor under it: the bare
python-can echo (drivers/echo.py) answering the same rig on the same bus, on the same CPU and
priority, in alternating runs of one bench run, so the machine's state is shared. The ratio
is what the controller's work and the service's own plumbing add to what the bus and the
interpreter cost anyway.

    python bench/echo_floor.py [--pairs 3] [--interface udp_multicast|socketcan] [--channel vcan0] [--monitor] [--base REV]

With --base, each round also runs an older commit's service (bench/_baseline.py) against the
same rig and echo: the before and after of a change to the answer path in one bench run.

With --monitor, each round also runs the service with `ptdamp monitor` beside it on the same bus
and one page reading its updates, the monitor kept off the service's CPU as on a rig PC whose
service has a core of its own: the service's answer latency with and without it.

On vcan0 inside User-Mode Linux: tests/vcan/run.sh bench/echo_floor.py --interface socketcan --channel vcan0
"""
import argparse
import os
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _baseline import config_fields, package_of, short  # noqa: E402
from _report import write  # noqa: E402
from ptdamp.service.config import Config, to_toml  # noqa: E402
from ptdamp.sim import demo  # noqa: E402
from ptdamp.sim.monitor_process import MonitorProcess, pages_on  # noqa: E402
from ptdamp.sim.results_doc import commit  # noqa: E402


def summary(reports) -> dict:
    """Median of the runs' p50 and p99, the largest max, the updates missed at 1/2/5 ms windows
    and at the configured one (and of those, how many in the machine's stalls)."""
    return {"p50_us": float(np.median([r.answer_rtt_us["p50"] for r in reports])),
            "p99_us": float(np.median([r.answer_rtt_us["p99"] for r in reports])),
            "max_us": float(max(r.answer_rtt_us["max"] for r in reports)),
            "answers": sum(r.answer_rtt_us["n"] for r in reports),
            "missed_with_latch_window_ms": {w: sum(r.missed_at_window[w] for r in reports) for w in (1, 2, 5)},
            "missed_at_configured_window": sum(r.missed for r in reports),
            "missed_in_machine_stalls": sum(r.missed_in_stalls for r in reports),
            "e2_per_run": [round(r.e2, 5) for r in reports],
            "spoiled_runs": sum(r.spoiled for r in reports),
            "rig_lateness_p99_us": float(np.median([r.lateness_us["p99"] for r in reports]))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default=None)
    ap.add_argument("--monitor", action="store_true", help="also the service with `ptdamp monitor` beside it")
    ap.add_argument("--base", help="also an older commit's service, e.g. b4bd2df")
    args = ap.parse_args()
    cfg = Config()
    runs = {"echo": [], "service": [], **({"service_base": []} if args.base else {}),
            **({"service_with_monitor": []} if args.monitor else {})}
    with tempfile.TemporaryDirectory() as tmp:
        # the older service from outside both trees (-P: not the working folder's bare ptdamp/)
        base_pkg = package_of(short(args.base), Path(tmp)) if args.base else None
        base_python = ["env", f"PYTHONPATH={base_pkg}", sys.executable, "-P"] if args.base else None
        base_fields = config_fields(base_pkg) if args.base else None
        for i in range(args.pairs):
            for kind in runs:
                with watched(kind, cfg, Path(tmp), args.interface, args.channel) as port:
                    rep = demo.run_over_bus(cfg, "six_rule", "nominal", None, Path(tmp), args.interface, args.channel,
                                            peer=kind.split("_")[0], port=port,
                                            interpreter=base_python if kind == "service_base" else None,
                                            written=partial(to_toml, known=base_fields) if kind == "service_base"
                                            else to_toml)
                print(f"pair {i + 1}, {kind}: round trip {rep.answer_rtt_us}; {rep.line()}", flush=True)
                runs[kind].append(rep)
    floor, service = summary(runs["echo"]), summary(runs["service"])
    older = {"service_base": summary(runs["service_base"]), "base": short(args.base)} if args.base else {}
    beside = {}
    if args.monitor:
        with_monitor = summary(runs["service_with_monitor"])
        beside = {"service_with_monitor": with_monitor,
                  "with_monitor_over_without_p50": with_monitor["p50_us"] / service["p50_us"],
                  "with_monitor_over_without_p99": with_monitor["p99_us"] / service["p99_us"]}
    write(f"echo_floor_{args.interface}{'_monitor' if args.monitor else ''}", {
        "interface": args.interface, "channel": args.channel or cfg.bus.channel, "pairs": args.pairs,
        "priority": runs["service"][0].priority, "service_cpu_watch": runs["service"][0].service_cpu,
        "echo": floor, "service": service,
        "ratio_p50": service["p50_us"] / floor["p50_us"], "ratio_p99": service["p99_us"] / floor["p99_us"],
        "goal": "ratio <= 1.2 at p50, <= 1.5 at p99", **beside, **older,
    }, table(floor, {"this tree": service, **({f"`{older['base']}`": older["service_base"]} if older else {}),
                     **({"this tree, the monitor beside it": beside["service_with_monitor"]} if beside else {})},
             args.pairs))


def table(floor: dict, services: dict[str, dict], pairs: int) -> str:
    """The echo and each service's round trip, and the service's over the echo's."""
    head = commit()
    rows = [f"| the bare echo | {floor['p50_us']:.0f} / {floor['p99_us']:.0f} µs | | {floor['spoiled_runs']} of {pairs} |"]
    for name, s in services.items():
        name = f"the service, {name}" + (f" (`{head}`)" if name == "this tree" else "")
        rows.append(f"| {name} | {s['p50_us']:.0f} / {s['p99_us']:.0f} µs | **{s['p50_us'] / floor['p50_us']:.2f}× / "
                    f"{s['p99_us'] / floor['p99_us']:.2f}×** | {s['spoiled_runs']} of {pairs} |")
    return "\n".join(["| six_rule's trigger to command (median of the runs' p50 / p99) | round trip | "
                      "over the echo (goal 1.2× / 1.5×) | runs the rig called SPOILED |", "|---|---|---|---|", *rows])


@contextmanager
def watched(kind: str, cfg: Config, tmp: Path, interface: str, channel: str | None):
    """The bus port of the run (None: a fresh one), with the monitor and a page on it for the
    runs that have one."""
    if kind != "service_with_monitor":
        yield None
        return
    port = demo.free_udp_port()
    bus = replace(cfg.bus, interface=interface, port=port, channel=channel or cfg.bus.channel)
    mon = MonitorProcess(tmp, replace(cfg, bus=bus))
    plan = demo.cpu_plan(cfg.service.cpu)
    if plan:  # off the service's CPU, as on a rig PC that gives the service a core of its own
        os.sched_setaffinity(mon.pid, plan[1])
    try:
        with pages_on(mon.url, ["reader"]):
            yield port
    finally:
        mon.stop()


if __name__ == "__main__":
    main()

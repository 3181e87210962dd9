"""A one-off trace of the service's answer path: where the time goes between a CrankTrigger's
arrival and its TorqueCommand's send, step by step, over the bus with the virtual rig.

    python bench/answer_trace.py [--runs 2] [--interface udp_multicast|socketcan] [--channel vcan0]

The service runs under bench/_answer_stamps.py, which stamps each step on the bus clock, in
runs that take turns with the loop's warm-up of the answer path on and off ([service]
warm_answer, docs/operation.md "A warm answer path"). Per answer (µs, p50 and p99 over the
runs' answers):

- "loop busy": the trigger was in the socket while the loop was on other work, and on what
  (the filter's steps, the trace's sends, a tick, another frame's decode, the warm-up of the
  answer path that the loop runs before each wait);
- "to the loop": from its arrival, or from when the loop turned to the bus if later, to its
  frame in the daemon's hands (the wake-up, python-can's receive, the port's filtering);
- "decode", "update" (the controller's answer: its update up to the command), "pack", "send" (python-can's send);
- "after the send": what the loop does for that answer once it is on its way (the controller
  told of the send, the answer split, the trace pages), which the next frame waits behind.

The round trip as the rig sees it, and its ratio to the bare echo, is bench/echo_floor.py's.
"""
import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim import demo  # noqa: E402

STAMPS = str(Path(__file__).with_name("_answer_stamps.py"))
STEPS = (("loop busy", "arrived", "turned"), ("to the loop", None, "entered"), ("decode", "entered", "decoded"),
         ("update", "decoded", "computed"), ("pack", "computed", "packed"), ("send", "sent", "send_returned"),
         ("trigger to send", "arrived", "send_returned"), ("after the send", "send_returned", "returned"))


def parts(a: dict) -> dict[str, float]:
    """One answer's steps in µs."""
    out = {}
    for name, begin, end in STEPS:
        start = max(a["arrived"], a["turned"]) if begin is None else a[begin]
        out[name] = max(0.0, a[end] - start) * 1e6
    return out


def summary(answers: list[dict]) -> tuple[dict, dict]:
    """Each step's p50 and p99, and what the triggers that waited in the socket waited behind."""
    steps = [parts(a) for a in answers]
    table = {name: {"p50_us": float(np.percentile([s[name] for s in steps], 50)),
                    "p99_us": float(np.percentile([s[name] for s in steps], 99))} for name, _, _ in STEPS}
    causes: dict[str, list[float]] = {}
    for a in answers:
        for what, span in a["busy_with"].items():
            causes.setdefault(what, []).append(span * 1e6)
    waited = {what: {"answers": len(v), "mean_us": float(np.mean(v)), "max_us": float(max(v))}
              for what, v in sorted(causes.items())}
    return table, waited


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=2, help="runs of each kind, the kinds in turn")
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default=None)
    args = ap.parse_args()
    cfg = Config()
    kinds = {"warmed": [], "cold": []}  # [service] warm_answer true and false, run by run in turn
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for kind, answers in kinds.items():
                out = Path(tmp) / f"stamps{i}{kind}.json"
                run_cfg = replace(cfg, service=replace(cfg.service, warm_answer=kind == "warmed"))
                rep = demo.run_over_bus(run_cfg, "six_rule", "nominal", None, Path(tmp), args.interface, args.channel,
                                        interpreter=[sys.executable, STAMPS, str(out)])
                print(f"run {i + 1}, {kind}: round trip {rep.answer_rtt_us}; {rep.line()}", flush=True)
                answers += json.loads(out.read_text())
    results = {kind: summary(answers) for kind, answers in kinds.items()}
    for kind, (table, waited) in results.items():
        for name, row in table.items():
            print(f"{kind:>6} {name:>16}: p50 {row['p50_us']:7.1f} us, p99 {row['p99_us']:7.1f} us")
        for what, row in waited.items():
            print(f"{kind:>6}   waited behind {what}: {row['answers']} of {len(kinds[kind])} answers, "
                  f"mean {row['mean_us']:.0f} us")
    rows = [f"| {name} | " + " | ".join(f"{results[k][0][name]['p50_us']:.0f} / {results[k][0][name]['p99_us']:.0f} µs"
                                        for k in kinds) + " |" for name, _, _ in STEPS]
    busy = [f"{kind} ({len(kinds[kind])} answers): " + (", ".join(
        f"{what} in {row['answers']} ({row['mean_us']:.0f} µs on average)" for what, row in results[kind][1].items())
        or "nothing") for kind in kinds]
    doc = "\n".join([f"| step of one answer (six_rule, {args.runs} runs of each, {args.interface}) | p50 / p99, the "
                      "path warmed before each wait | p50 / p99, not warmed (`warm_answer = false`) |", "|---|---|---|",
                      *rows, "", "What a trigger waited behind in the socket, when it waited: " + "; ".join(busy) + "."])
    write(f"answer_trace_{args.interface}", {"interface": args.interface,
                                             **{kind: {"answers": len(kinds[kind]), "steps": results[kind][0],
                                                       "loop_busy_with": results[kind][1]} for kind in kinds}}, doc)


if __name__ == "__main__":
    main()

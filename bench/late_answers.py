"""Where the service's late answers lose their time, over runs of the virtual rig on a real
bus: the service's own split of each answer later than the latch delay (service/counts.py
AnswerSplit: the loop busy, the kernel's delivery, the controller's answering), beside the
rig's count of the updates missed and of those inside the machine's stalls.

    python bench/late_answers.py [--runs 8] [--strategy timing_aware] [--interface udp_multicast]

Compare versions by running it on each, one after the other on the same machine: the counts
move with the machine's load as much as with the code.
"""
import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.service.counts import AnswerSplit  # noqa: E402
from ptdamp.sim import demo  # noqa: E402

LINE = re.compile(r"after the latch delay (\d+)(?: \(([^)]*)\))?, of them past the latch window "
                  r"(\d+)(?: \(([^)]*)\))?")


def by_part(text: str | None) -> dict[str, int]:
    got = dict(re.findall(r"([a-z ]+) (\d+)", text or ""))
    return {part: int(got.get(part, 0)) for part in AnswerSplit.PARTS}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--strategy", default="timing_aware")
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default=None)
    args = ap.parse_args()
    total = {"late": dict.fromkeys(AnswerSplit.PARTS, 0), "missed": dict.fromkeys(AnswerSplit.PARTS, 0)}
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            rep = demo.run_over_bus(Config(), args.strategy, "nominal", None, Path(tmp), args.interface, args.channel)
            found = LINE.fullmatch(rep.service_late)
            late, missed = (by_part(found.group(2)), by_part(found.group(4))) if found else ({}, {})
            for part in AnswerSplit.PARTS:
                total["late"][part] += late.get(part, 0)
                total["missed"][part] += missed.get(part, 0)
            runs.append({"spoiled": rep.spoiled, "rig_missed": rep.missed, "rig_missed_in_stalls": rep.missed_in_stalls,
                         "rig_missed_by_cause": rep.missed_by_cause, "service_late": late, "service_missed": missed,
                         "service_misses": rep.service_misses,
                         "rig_lateness_p99_us": rep.lateness_us["p99"]})
            print(f"run {i + 1}: {rep.line()}", flush=True)
    write(f"late_answers_{args.strategy}", {
        "strategy": args.strategy, "interface": args.interface, "runs": args.runs,
        "spoiled_runs": sum(r["spoiled"] for r in runs), "service_late_by_part": total["late"],
        "service_past_the_window_by_part": total["missed"],
        "rig_missed": sum(r["rig_missed"] for r in runs),
        "rig_missed_outside_stalls": sum(r["rig_missed"] - r["rig_missed_in_stalls"] for r in runs),
        "per_run": runs})


if __name__ == "__main__":
    main()

"""The cost of one frame through the codec, both ways, on the shipped contract and on the mapped
buses of configs/examples/, against the codec of an earlier revision (by default 58ac93a, the
last before mappings): does a mapping cost the answer path anything?

    .venv/bin/python bench/codec_cost.py [--baseline REV] [--rounds N]

Each round runs this checkout and the baseline in turn, each in a fresh process, and the ratios
are taken round by round (the machine's speed drifts; a pair of neighbours shares it). Per
frame: the controller's decode of an encoder frame and of a crank trigger (CRC or checksum,
counter, ranges, the typed sample), and its encode of a torque command. The baseline runs from
`git archive REV` (bench/_baseline.py).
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

FRAMES = 4096  # a multiple of every alive counter's modulus: the list repeats without a counter error
REPEATS = 5  # passes over the frames in one process; the fastest counts (the others met a preemption)


def measure() -> dict:
    """ns per frame of each operation, in this process's ptdamp (this checkout or the baseline)."""
    from ptdamp import configs
    from ptdamp.drivers.codec import RIG_RX, RIG_TX, Codec
    from ptdamp.drivers.messages import TorqueOut

    from ptdamp.drivers.messages import EncoderSample, Trigger
    from ptdamp.service.config import load

    buses = {"contract": None}
    if configs.path("examples").is_dir():  # a revision with mappings: its worked examples too
        for name in ("j1939", "classic_p5"):
            buses[name] = load(str(configs.path("examples") / name / "ptdamp.toml")).mapping()
    out = {}
    for name, mapping in buses.items():
        ctrl, rig = (Codec(), Codec(RIG_RX, RIG_TX)) if mapping is None else \
            (Codec(mapping=mapping), Codec(RIG_RX, RIG_TX, mapping=mapping))
        if mapping is None:  # the contract: frames by their DBC names, as every revision can make them
            enc = [rig.encode("BodyEncoder", {"Position": 1e-5 * (k % 200 - 100)}) for k in range(FRAMES)]
            trig = [rig.encode("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                                "Event": k % 256}) for k in range(FRAMES)]
        else:
            enc = [rig.frames(EncoderSample(0.0, 1e-5 * (k % 200 - 100)))[-1] for k in range(FRAMES)]
            trig = [rig.frames(Trigger(0.0, 0.0, 800.0, 0.002, k % 256)) for k in range(FRAMES)]
            trig = [f for pair in trig for f in pair][-FRAMES:]  # EEC1 beside the crank frame, where mapped
        cmds = [TorqueOut(0.01 * (k % 100), 1, k % 256) for k in range(FRAMES)]
        out[name] = {"decode_encoder_ns": best(lambda: [ctrl.decode(f) for f in enc]),
                     "decode_trigger_ns": best(lambda: [ctrl.decode(f) for f in trig]),
                     "encode_command_ns": best(lambda: [ctrl.pack(c) for c in cmds])}
    return out


def best(work) -> float:
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter_ns()
        work()
        times.append((time.perf_counter_ns() - t0) / FRAMES)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="58ac93a")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    rounds = in_rounds("codec_cost", "measure()", args.baseline, args.rounds)
    figures: dict = {"baseline": args.baseline, "rounds": args.rounds, "frames": FRAMES}
    ops = list(rounds[0][0]["contract"])
    for bus in rounds[0][0]:
        figures[bus] = {op: statistics.median(now[bus][op] for now, _ in rounds) for op in ops}
        # against the baseline's contract, round by round: what this bus costs against what was
        figures[bus]["vs_baseline_contract"] = {
            op: statistics.median(now[bus][op] / then["contract"][op] for now, then in rounds) for op in ops}
    figures["baseline_contract"] = {op: statistics.median(then["contract"][op] for _, then in rounds) for op in ops}
    write("codec_cost", figures)


if __name__ == "__main__":
    main()

"""The offline loop's fingerprint against an earlier revision's: did a change to the core move
any number of a study?

    .venv/bin/python bench/offline_fingerprint.py [--base REV]

Every method of the study × every actuator timing fault × cases 1 and 3 on the nominal plant
and case 7 on `all_three` (123 runs of 6 s, seed 0), on this checkout and on REV (from `git
archive`, bench/_baseline.py), each tree in a process of its own. Per run the counts (updates,
missed, limited, late) must be equal; the table says how many differ, and how far apart e2 and
e2 after 2.5 s are at worst (relative).

Equal counts with e2 apart at about 1e-13 need not be a change of logic: numpy's dot products
can differ in the last bit with the addresses of their arrays (its summation takes another path
on other alignments), and one tree allocates them elsewhere than another.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _baseline import outcome, package_of, short, start  # noqa: E402
from _report import write  # noqa: E402

CASES = ((1, "nominal"), (3, "nominal"), (7, "all_three"))


def fingerprint() -> list[list]:
    """[method, fault, case, plant, e2, e2_late, updates, missed, limited, late] per run, in this
    process's ptdamp."""
    from ptdamp import configs
    from ptdamp.service.config import ACTUATOR_FAULTS, load
    from ptdamp.sim.closed_loop import METHODS
    from ptdamp.sim.study import RunSpec, run_one

    cfg = load(str(configs.path("rig.toml")))
    out = []
    for method in METHODS:
        for fault in ACTUATOR_FAULTS:
            if method == "ideal_timing" and fault != "none":
                continue
            for case, plant in CASES:
                r = run_one(cfg, RunSpec(method, case, 0, 0.03, plant, fault=fault))
                out.append([method, fault, case, plant, r.e2, r.e2_late, r.updates, r.missed, r.limited, r.late])
    return out


def compare(a: list[list], b: list[list]) -> dict:
    assert [r[:4] for r in a] == [r[:4] for r in b], "the two trees ran different runs"
    worst = max(abs(x[i] - y[i]) / abs(x[i]) for x, y in zip(a, b) for i in (4, 5))
    return {"runs": len(a), "counts differ": sum(x[6:] != y[6:] for x, y in zip(a, b)),
            "e2 bitwise equal": sum(x[4:6] == y[4:6] for x, y in zip(a, b)), "worst relative e2 difference": worst}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="57242ee")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = package_of(args.base, Path(tmp))
        procs = {"this tree": start("offline_fingerprint", "fingerprint()", None),  # two cores: both at once
                 args.base: start("offline_fingerprint", "fingerprint()", base)}
        got = {k: outcome(p, f"the fingerprint of {k}") for k, p in procs.items()}
    rows = {f"this tree against {args.base}": compare(got["this tree"], got[args.base])}
    table = "\n".join(["| compared | runs | counts that differ | e2 bitwise equal | worst relative e2 difference |",
                       "|---|---|---|---|---|",
                       *(f"| {k} | {v['runs']} | {v['counts differ']} | {v['e2 bitwise equal']} of {v['runs']} | "
                         f"{v['worst relative e2 difference']:.1e} |" for k, v in rows.items())])
    print(table)
    write("offline_fingerprint", {"base": short(args.base), "compared": rows})


if __name__ == "__main__":
    main()

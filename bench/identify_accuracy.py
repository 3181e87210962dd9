"""How well `ptdamp identify` finds a plant the service's model is not, on the virtual rig.

    python bench/identify_accuracy.py [--plants all_three,mixed_A] [--seeds 3] [--out DIR [--reuse]]

For each plant (the study's robustness plants and sim/identify/trial.py's own, each fitted
parameter off by up to 40 %): an excitation run over udp_multicast against a rig playing it
(the service's own record, 30 s), a second one held out, the identification, and its numbers
against the truth. Then six_rule designed on the identified plant, on the truth and on the
nominal model, each run on the true plant over cases 1-7 x --seeds (paired). Prints the tables
(docs/identification.md takes them as they are printed) and writes bench/results/identify_accuracy.json.
"""
import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import write  # noqa: E402

from ptdamp.service.config import load  # noqa: E402
from ptdamp.sim.identify import trial  # noqa: E402

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
EXCITE, RIG = str(CONFIGS / "excite.toml"), str(CONFIGS / "rig.toml")


def compare(args):
    cfg, truth, identified, seeds = args
    designs = {"identified": identified, "truth": truth, "nominal": cfg.plant}
    e2 = trial.design_comparison(cfg, truth, designs, "six_rule", range(1, 8), seeds)
    return {"mean_e2": {k: float(v.mean()) for k, v in e2.items()},
            "identified_vs_truth": trial.paired_ratio(e2["identified"], e2["truth"]),
            "identified_vs_nominal": trial.paired_ratio(e2["identified"], e2["nominal"])}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", default=",".join(trial.TRIAL_PLANTS))
    ap.add_argument("--seeds", type=int, default=3, help="seeds per case of the design comparison")
    ap.add_argument("--out", default="", help="keep the logs here (default: a temporary folder)")
    ap.add_argument("--reuse", action="store_true", help="identify the logs an earlier run left in --out again")
    args = ap.parse_args()
    cfg = load(EXCITE)
    names = [p for p in args.plants.split(",") if p]
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ptdamp-identify-"))
    judged = [trial.judge(cfg, n, trial.TRIAL_PLANTS[n], work, reuse=args.reuse) for n in names]
    q = cfg.encoder.resolution
    fit_names = judged[0].result.fit.names
    rows, inside = [], []
    print("| plant | " + " | ".join(f"{n} error" for n in fit_names) + " | within bounds | truth in 95 % interval "
          "| held-out fit (ceiling) | identify (s) |")
    print("|---" * (len(fit_names) + 5) + "|")
    for j in judged:
        errs = [f"{j.play_counts(q):+.2f} counts" if n == "delta" else f"{100 * j.error(n):+.2f} %" for n in fit_names]
        ok = j.passes(q)
        ins = {n: j.inside(n) for n in fit_names}
        inside += list(ins.values())
        (val_name, (pct, ceil, _)), = j.result.validation.items()
        print(f"| {j.plant} | " + " | ".join(errs) + f" | {sum(ok.values())}/{len(ok)} | {sum(ins.values())}/{len(ins)} "
              f"| {pct:.2f} % ({ceil:.2f} %) | {j.seconds:.1f} |")
        rows.append({"plant": j.plant, "errors": {n: j.error(n) for n in fit_names}, "play_counts": j.play_counts(q),
                     "within": ok, "inside": ins, "validation_fit": pct, "ceiling": ceil, "seconds": j.seconds,
                     "identified": {n: getattr(j.result.fit.plant, n) for n in fit_names},
                     "report": j.result.lines()})
    print(f"\ntruth inside the 95 % interval: {sum(inside)} of {len(inside)} parameter-cases "
          f"({100 * sum(inside) / len(inside):.1f} %)")
    tip_in = load(RIG)  # the study's scenario, not the excitation's
    with ProcessPoolExecutor(2) as pool:
        compared = list(pool.map(compare, [(tip_in, j.truth, j.result.fit.plant, args.seeds) for j in judged]))
    print(f"\nsix_rule on the true plant, designed on each plant; cases 1-7 x {args.seeds} seeds, paired")
    print("| plant | e2 designed on identified | on truth | on nominal | identified vs truth (95 %) "
          "| identified vs nominal (95 %) |")
    print("|---|---|---|---|---|---|")
    for j, c, row in zip(judged, compared, rows):
        m, (a, alo, ahi), (b, blo, bhi) = c["mean_e2"], c["identified_vs_truth"], c["identified_vs_nominal"]
        print(f"| {j.plant} | {m['identified']:.4f} | {m['truth']:.4f} | {m['nominal']:.4f} "
              f"| {100 * a:+.2f} % [{100 * alo:+.2f}, {100 * ahi:+.2f}] | {100 * b:+.2f} % [{100 * blo:+.2f}, {100 * bhi:+.2f}] |")
        row["design"] = c
    write("identify_accuracy", {"plants": rows, "inside_share": sum(inside) / len(inside), "logs": str(work)})


if __name__ == "__main__":
    main()

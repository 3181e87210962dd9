"""The study's bookkeeping: specs and variants, the paired statistics against an independent
computation, the method order, and variants running on their own configuration."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy import stats

from ptdamp.service.config import Config
from ptdamp.sim import study, tune


def test_specs_pair_every_method_on_the_same_case_and_seed():
    sp = study.specs([3, 7], 2, [0.03, 0.04], ["nominal", "all_three"], ["none", "six_rule@tuned"], first_seed=5)
    assert {s.seed for s in sp} == {5, 6}
    assert {(s.period, s.plant) for s in sp} == {(0.03, "nominal"), (0.04, "nominal"), (0.03, "all_three")}
    tuned = [s for s in sp if s.variant]
    assert tuned and all(s.method == "six_rule" and s.label == "six_rule@tuned" for s in tuned)
    assert len(sp) == 2 * 2 * 3 * 2


def test_paired_difference_and_interval_match_scipy():
    rng = np.random.default_rng(1)
    a, b = rng.normal(0.06, 0.01, 8), rng.normal(0.065, 0.01, 8)
    rows = [{"case": 3, "seed": i, "method": "x", "e2": v} for i, v in enumerate(a)] + \
           [{"case": 3, "seed": i, "method": "y", "e2": v} for i, v in enumerate(b)]
    d, hw, n = study.paired(rows, "x", "y")
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert n == 8 and d == pytest.approx(np.mean(a - b))
    assert (d - hw, d + hw) == (pytest.approx(ci.low), pytest.approx(ci.high))


def test_method_order_puts_each_variant_after_its_method():
    got = study.method_order(["ideal_timing", "six_rule@tuned", "timing_aware", "none", "six_rule",
                              "timing_aware@tuned"])
    assert got == ["none", "six_rule", "six_rule@tuned", "timing_aware", "timing_aware@tuned", "ideal_timing"]


@pytest.mark.study
def test_a_variant_runs_on_its_own_configuration_through_any_executor():
    cfg = Config()
    other = tune.with_values(cfg, {"q_xb": 1e8})
    sp = study.specs([7], 1, [0.03], ["nominal"], ["six_rule", "six_rule@tuned"], faults=("miss30",),
                     unsupervised=True)
    with ThreadPoolExecutor(2) as pool:
        rows = study.run_study(cfg, sp, pool, variants={"six_rule@tuned": other}, progress=False)
    by = {r["method"]: r["e2"] for r in rows}
    assert by["six_rule"] == study.run_one(cfg, sp[0]).e2
    assert by["six_rule@tuned"] == study.run_one(other, sp[1]).e2 != by["six_rule"]
    # without the supervisor, the variant still runs on its own configuration
    assert by["six_rule@tuned unsupervised"] == study.run_one(other, sp[3]).e2 != by["six_rule unsupervised"]
    md = study.summarise(rows)
    assert "| six_rule@tuned |" in md and "| six_rule |" in md


def test_goal_margin_is_zero_on_the_goal_line_and_signs_each_side():
    rows = []
    for seed in range(6):
        none, ideal = 0.07 + 0.001 * seed, 0.045 + 0.0005 * seed
        line = 0.1 * none + 0.9 * ideal
        rows += [{"case": 3, "seed": seed, "method": "none", "e2": none},
                 {"case": 3, "seed": seed, "method": "ideal_timing", "e2": ideal},
                 {"case": 3, "seed": seed, "method": "on", "e2": line},
                 {"case": 3, "seed": seed, "method": "better", "e2": line - 0.002 - 0.0001 * seed}]
    d, hw, n = study.goal_margin(rows, "on")
    assert n == 6 and d == pytest.approx(0.0, abs=1e-15) and hw == pytest.approx(0.0, abs=1e-12)
    d, hw, _ = study.goal_margin(rows, "better")
    assert d + hw < 0
    # closing exactly 90 % from the means agrees with the margin's zero
    means = {m: np.mean([r["e2"] for r in rows if r["method"] == m]) for m in ("none", "ideal_timing", "on")}
    assert study.gap_closed(means, "on") == pytest.approx(0.9)


def test_the_fault_summary_gives_the_best_method_its_share_of_the_fault_free_gap_and_open_loops_ratio():
    """Hand-made rows: fault-free, none 0.08 and ideal_timing 0.04 (gap 0.04). Under miss30
    six_rule is best at 0.06, half the gap; none is 1.2x open loop in case 2, and one run of it
    has 10 of its 100 commands limited. oracle_hold, lower still at 0.044, is a reference: it
    gets its own column (90 % of the gap), is never the best method, and its runaways and
    ratios are not counted."""
    def row(method, case, fault, e2, limited=0):
        return {"method": method, "case": case, "seed": 0, "period": 0.03, "plant": "nominal", "fault": fault,
                "e2": e2, "e2_late": e2, "updates": 100, "missed": 0, "late": 0, "limited": limited}
    rows = [row(m, c, "none", e) for c in (1, 2) for m, e in (("open_loop", 0.1), ("none", 0.08),
                                                                ("ideal_timing", 0.04), ("six_rule", 0.07))]
    rows += [row("open_loop", c, "miss30", 0.1) for c in (1, 2)] + [row("ideal_timing", c, "miss30", 0.04) for c in (1, 2)]
    rows += [row("six_rule", 1, "miss30", 0.05), row("six_rule", 2, "miss30", 0.07)]
    rows += [row("none", 1, "miss30", 0.09), row("none", 2, "miss30", 0.12, limited=10)]
    md = study.summarise(rows)
    line = next(x for x in md.splitlines() if x.startswith("| 30 ms, nominal, miss30 |"))
    assert line == ("| 30 ms, nominal, miss30 | six_rule | 0.0600 | 50 % | n/a | 1.20× (none, case 2) | 1 of 4 | "
                    "1.20× (none, case 2, seed 0) | 1 of 4 | 1 |")
    rows += [row("oracle_hold", c, "none", 0.035) for c in (1, 2)]  # a study runs every method under each fault
    rows += [row("oracle_hold", 1, "miss30", 0.044, limited=10), row("oracle_hold", 2, "miss30", 0.044)]
    line = next(x for x in study.summarise(rows).splitlines() if x.startswith("| 30 ms, nominal, miss30 |"))
    assert line == ("| 30 ms, nominal, miss30 | six_rule | 0.0600 | 50 % | 90 % | 1.20× (none, case 2) | 1 of 4 | "
                    "1.20× (none, case 2, seed 0) | 1 of 4 | 1 |")
    assert "| 30 ms, nominal, none |" not in md.partition("## Timing faults")[2].partition("\n## ")[0]


def test_the_fault_summary_sets_each_run_against_open_loops_run_of_the_same_seed():
    """A cell below open loop on its mean can hold a run far above open loop's run of the same
    seed: open loop 0.2 and 0.1 on seeds 0 and 1, six_rule 0.1 and 0.13. The cell is 0.77x, the
    run of seed 1 1.30x its twin (against the cell's open-loop mean it would be 0.87x)."""
    def row(method, seed, e2):
        return {"method": method, "case": 3, "seed": seed, "period": 0.03, "plant": "nominal", "fault": "burst",
                "e2": e2, "e2_late": e2, "updates": 100, "missed": 0, "late": 0, "limited": 0}
    rows = [row("open_loop", 0, 0.2), row("open_loop", 1, 0.1), row("six_rule", 0, 0.1), row("six_rule", 1, 0.13)]
    line = next(x for x in study.summarise(rows).splitlines() if x.startswith("| 30 ms, nominal, burst |"))
    assert line.split(" | ")[5:9] == ["0.77× (six_rule, case 3)", "0 of 1", "1.30× (six_rule, case 3, seed 1)", "1 of 2"]


@pytest.mark.study
def test_the_study_command_runs_the_seeds_it_is_given_from_the_first_seed(tmp_path):
    """--first-seed 100 is where ptdamp tune's validation starts: the seeds it was not trained on."""
    import json

    from ptdamp.cli import main

    assert main(["study", "--cases", "7", "--seeds", "2", "--first-seed", "100", "--periods", "30", "--plants",
                 "nominal", "--strategies", "open_loop", "--faults", "burst", "--out", str(tmp_path), "--workers", "1"]) == 0
    rows = json.loads((tmp_path / "results.json").read_text())
    assert sorted(r["seed"] for r in rows) == [100, 101] and {r["fault"] for r in rows} == {"burst"}
    fresh = study.run_one(Config(), study.RunSpec("open_loop", 7, 101, 0.03, "nominal", fault="burst"))
    assert [r["e2"] for r in rows if r["seed"] == 101] == [pytest.approx(fresh.e2)]


@pytest.mark.study
def test_the_study_writes_its_overview_into_the_block_it_is_given_and_refuses_one_missing(tmp_path):
    """The results document gets the study's own overview line for line (that is what it prints
    in out/study/results.md); a misspelt block is refused before any run."""
    from ptdamp.cli import main

    doc = tmp_path / "docs" / "results.md"
    doc.parent.mkdir()
    doc.write_text("# R\n<!-- begin study -->\nretyped\n<!-- end study -->\n")
    args = ["study", "--cases", "7", "--seeds", "1", "--periods", "30", "--plants", "nominal", "--strategies",
            "open_loop,none", "--no-figures", "--out", str(tmp_path), "--workers", "1", "--results-doc", str(doc)]
    assert main(args + ["--results-block", "study"]) == 0
    made = (tmp_path / "results.md").read_text()
    overview = made.split("## Overview: ||e||_2 whole run, mean over cases\n\n")[1].split("\n\n")[0]
    block = doc.read_text().split("<!-- begin study -->\n")[1]
    assert block.startswith(overview + "\n\nmade by `ptdamp study --cases 7 ") and "retyped" not in block
    with pytest.raises(SystemExit, match="no block 'studdy'"):
        main(args + ["--results-block", "studdy"])

"""Automatic tuning: the knob scales, the objective, a search that must find a better design,
the command line, and the same job on a Dask cluster giving the local result."""
import math
from statistics import mean

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ptdamp.service.config import Config, ConfigError, from_dict, load
from ptdamp.sim import executors, tune


@given(name=st.sampled_from(sorted(tune.KNOBS)), z=st.floats(0.0, 1.0))
def test_knob_scale_round_trips_and_stays_in_range(name, z):
    knob = tune.KNOBS[name]
    v = knob.value(z)
    assert knob.low * (1 - 1e-12) <= v <= knob.high * (1 + 1e-12)
    assert knob.unit(v) == pytest.approx(z, abs=1e-9)


def test_knob_scales_are_log_where_the_range_spans_decades():
    q = tune.KNOBS["q_xb"]
    assert q.value(0.5) == pytest.approx(math.sqrt(q.low * q.high))
    assert tune.KNOBS["trust"].value(0.25) == pytest.approx(0.25)
    assert q.value(-1.0) == q.low and q.value(2.0) == q.high  # the search may step outside: clipped


def test_with_values_sets_the_fields_and_validates_like_a_file():
    cfg = tune.with_values(Config(), {"q_xb": 3e7, "v_max": 0.1, "trust": 0.5})
    assert (cfg.controller.weights.q_xb, cfg.controller.v_max, cfg.controller.timing.trust) == (3e7, 0.1, 0.5)
    assert cfg.controller.weights.q_vb == Config().controller.weights.q_vb
    with pytest.raises(ConfigError, match=r"\[timing_aware\] trust = 3: allowed range"):
        tune.with_values(Config(), {"trust": 3})


def test_objective_averages_cells_then_penalises_limited_commands():
    row = {"plant": "nominal", "period": 0.03, "case": 1, "fault": "none", "updates": 100, "limited": 0, "missed": 0}
    rows = [{**row, "e2": 0.1}, {**row, "e2": 0.3},
            {**row, "plant": "all_three", "e2": 0.4, "limited": 6, "missed": 2}]
    j, e2, frac = tune.objective(rows)
    assert e2 == pytest.approx(0.3)  # cells (0.2, 0.4), each once
    assert frac == pytest.approx(6 / 300)  # a missed update is the actuator's, not the design's
    assert j == pytest.approx(0.3 * (1 + tune.PENALTY * 6 / 300))
    rows[2]["limited"] = 40  # 40 of 100 commands limited: that run ran away
    j, _, frac = tune.objective(rows)
    assert j == pytest.approx(0.3 * (1 + tune.PENALTY * 40 / 300) * (1 + tune.RUNAWAY_PENALTY / 3))


def test_a_fault_is_a_cell_of_its_own_and_a_cell_above_open_loop_is_penalised_by_its_excess():
    row = {"plant": "nominal", "period": 0.03, "case": 1, "updates": 100, "limited": 0, "missed": 0}
    rows = [{**row, "fault": "none", "e2": 0.04}, {**row, "fault": "none", "e2": 0.06},
            {**row, "fault": "miss30", "e2": 0.15, "missed": 30}]
    bar = {("nominal", 0.03, 1, "none"): 0.1, ("nominal", 0.03, 1, "miss30"): 0.12}
    j, e2, frac = tune.objective(rows, bar)
    assert (e2, frac) == (pytest.approx(0.1), 0.0)  # cells (0.05, 0.15), each once
    excess = mean([0.0, 0.15 / 0.12 - 1])
    assert j == pytest.approx(0.1 * (1 + tune.OPEN_LOOP_PENALTY * excess))
    assert tune.objective(rows[:2], bar)[0] == pytest.approx(0.05)  # below the bar: no penalty at all


def _job(**kw):
    base = dict(strategy="six_rule", knobs=("q_xb",), cases=(7,), seeds=1, plants=("nominal",), period=0.03,
                maxfev=4, validate_seeds=1)
    return tune.TuneJob(**{**base, **kw})


@pytest.mark.study
def test_a_weak_design_is_tuned_to_a_clearly_better_one():
    """Starting from a feedback 100x too weak on X_B, the search must cut the objective by a fifth."""
    cfg = tune.with_values(Config(), {"q_xb": 1e5})
    with executors.executor(workers=2) as pool:
        res = tune.tune(cfg, _job(maxfev=8, validate_seeds=0), pool, log=lambda line: None)
    first, best = res.history[0], min(res.history, key=lambda e: e.objective)
    assert best.objective < 0.8 * first.objective, [(e.values, e.objective) for e in res.history]
    assert res.after.controller.weights.q_xb == pytest.approx(best.values["q_xb"])
    assert res.runs == len(res.history)


@pytest.mark.study
def test_cli_writes_a_loadable_tuned_config_and_a_table_beside_the_input(tmp_path, capsys):
    from ptdamp.cli import main

    src = tmp_path / "bench.toml"
    src.write_text('[controller]\nstrategy = "timing_aware"\n')
    assert main(["tune", "--config", str(src), "--knobs", "trust", "--cases", "7", "--plants", "nominal",
                 "--seeds", "1", "--maxfev", "3", "--validate-seeds", "2", "--workers", "2"]) == 0
    tuned = load(tmp_path / "bench.timing_aware.tuned.toml")
    table = (tmp_path / "bench.timing_aware.tune.md").read_text()
    assert tuned.controller.strategy == "timing_aware"
    assert f"| tuned | {tuned.controller.timing.trust:.4g} |" in table
    assert "| nominal | 7 |" in table and "(n=" not in table.split("## Validation")[0]
    assert "simulated s per s" in capsys.readouterr().out


@pytest.mark.study
def test_the_same_job_on_a_dask_cluster_gives_the_local_result():
    distributed = pytest.importorskip("distributed")
    cfg = Config()
    job = _job(knobs=("q_xb", "v_max"), maxfev=4)
    with executors.executor(workers=2) as pool:
        local = tune.tune(cfg, job, pool, log=lambda line: None)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        with executors.executor(cluster.scheduler_address) as pool:
            remote = tune.tune(cfg, job, pool, log=lambda line: None)
    assert [(e.values, e.objective) for e in remote.history] == [(e.values, e.objective) for e in local.history]
    assert remote.after == local.after
    assert [(r["method"], r["e2"]) for r in remote.validation] == [(r["method"], r["e2"]) for r in local.validation]


def test_the_validation_table_names_a_run_that_ran_away():
    job = _job(validate_seeds=1)
    res = tune.TuneResult(job, Config(), Config(), history=[tune.Evaluation({"q_xb": 1e7}, 0.05, 0.05, 0.0)])
    row = {"plant": "nominal", "case": 7, "seed": 100, "period": 0.03, "fault": "none", "updates": 150, "missed": 0}
    res.validation = [{**row, "method": "six_rule", "e2": 0.05, "limited": 0},
                      {**row, "method": "six_rule@tuned", "e2": 2.1, "limited": 88}]
    text = tune.table(res)
    assert "**tuned: 1 run(s) ran away**" in text and "nominal case 7 none seed 100 (||e||_2 2.100)" in text
    assert "hand-tuned: " not in text.split("## Validation")[1]
    assert "open loop" not in text  # fault-free, open loop is no bar and not run


@pytest.mark.study
def test_tuning_on_faults_holds_every_cell_to_open_loop_on_the_training_and_the_fresh_seeds():
    """The open-loop bar is run once on the training seeds (it does not depend on the knobs) and
    again on the fresh ones; a candidate's J is the objective of its runs against that bar, and the
    table names a cell above it."""
    from ptdamp.sim import study

    job = _job(strategy="none", knobs=("q_xb",), maxfev=2, faults=("none", "miss30"))
    # an SDC far too stiff, unsupervised: 50x open loop under miss30 in case 7 (5.6 and 7.2 m on
    # seeds 0 and 100). A stiff timing_aware was the bad candidate before, at the edge of
    # running away: on one commit (08fabe4), its validation run was above open loop in one CI run
    # and at 0.57x of it in a fresh install
    cfg = tune.with_values(from_dict({"supervisor": {"enabled": False}}), {"q_xb": 1e10})
    with executors.executor(workers=2) as pool:
        res = tune.tune(cfg, job, pool, log=lambda line: None)
    assert res.runs == 2 + 2 * len(res.history) + 3 * 2
    train = [study._row(res.before, s) for s in tune._specs(job, 1, 0, ["none", "open_loop"])]
    bar = tune.cell_means([r for r in train if r["method"] == "open_loop"])
    first = tune.objective([r for r in train if r["method"] == "none"], bar)
    assert res.history[0].objective == pytest.approx(first[0])
    assert {r["method"] for r in res.validation} == {"none", "none@tuned", "open_loop"}
    text = tune.table(res)
    fresh = {m: tune.cell_means([r for r in res.validation if r["method"] == m]) for m in ("none", "open_loop")}
    above = [k for k, e in fresh["none"].items() if e > fresh["open_loop"][k]]
    assert above and f"**hand-tuned: {len(above)} cell(s) above open loop**: nominal case 7 {above[0][3]}" in text
    assert "| nominal | 7 | miss30 |" in text and "open loop |" in text


@pytest.mark.study
def test_the_shipped_tuned_six_rule_beats_the_hand_tuned_one_on_fresh_seeds():
    """configs/rig.six_rule.tuned.toml (ptdamp tune on rig.toml): on seeds it was neither tuned
    nor validated on, cases 3 and 7, it must be better with no command limited."""
    from ptdamp import configs
    from ptdamp.sim import study

    hand, tuned = load(configs.path("rig.toml")), load(configs.path("rig.six_rule.tuned.toml"))
    assert tuned.plant == hand.plant and tuned.controller.strategy == "six_rule"
    runs = {name: [study.run_one(cfg, study.RunSpec("six_rule", case, seed, 0.03, "nominal"))
                   for case in (3, 7) for seed in (200, 201)] for name, cfg in (("hand", hand), ("tuned", tuned))}
    e2 = {name: sum(r.e2 for r in rs) / len(rs) for name, rs in runs.items()}
    assert e2["tuned"] < 0.95 * e2["hand"], e2
    assert all(r.limited == 0 for r in runs["tuned"])

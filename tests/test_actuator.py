"""The actuator's timing faults (sim/actuator.py) and what the offline loop makes of them."""
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.sim import study
from ptdamp.sim.actuator import BURST_LENGTHS, FAULTS, LATE_SHARE, FaultPlan
from ptdamp.sim.closed_loop import simulate
from ptdamp.sim.timing import crank_events

DELAY, WINDOW = 0.002, 0.005
N = 20000  # updates: enough for the shares to sit within a percent of their value


def plan(fault: str, seed: int = 0, n: int = N) -> FaultPlan:
    return FaultPlan(fault, n, seed, DELAY, WINDOW)


@pytest.mark.parametrize("fault, share", [("miss10", 0.1), ("miss30", 0.3)])
def test_random_misses_come_at_their_rate_and_independently(fault, share):
    m = plan(fault).missed
    assert abs(m.mean() - share) < 0.01
    # independent: after a miss, the next is missed at the same rate
    assert abs(m[1:][m[:-1]].mean() - share) < 0.02


def test_bursts_are_3_to_5_long_and_separated():
    m = plan("burst").missed.astype(int)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m, [0]])))
    runs = edges[1::2] - edges[::2]
    assert set(runs) <= set(range(BURST_LENGTHS[0], BURST_LENGTHS[1] + 1))
    assert set(runs) == {3, 4, 5}
    gaps = edges[2::2] - edges[1:-1:2]
    assert gaps.min() >= 1
    assert 0.1 < m.mean() < 0.25


def test_late_latches_fall_inside_the_window_and_nothing_is_missed():
    p = plan("late30")
    late = p.delay > DELAY
    assert not p.missed.any()
    assert abs(late.mean() - LATE_SHARE) < 0.01
    assert p.delay.min() >= DELAY and p.delay.max() <= WINDOW
    assert p.fate(int(np.flatnonzero(late)[0])).late(DELAY)


def test_none_is_on_time_always_and_past_the_plan_too():
    p = plan("none", n=10)
    assert all(p.fate(n).missed is False and p.fate(n).delay == DELAY for n in range(12))


def test_plans_are_seeded_and_differ_between_faults_and_seeds():
    assert np.array_equal(plan("miss30", 3).missed, plan("miss30", 3).missed)
    assert not np.array_equal(plan("miss30", 3).missed, plan("miss30", 4).missed)
    assert not np.array_equal(plan("miss10", 3).missed, plan("miss30", 3).missed)


def test_an_unknown_fault_names_the_choices():
    with pytest.raises(ValueError, match="one of " + ", ".join(FAULTS)):
        plan("miss50")


# --- in the offline loop ------------------------------------------------------------------------
@pytest.mark.parametrize("fault", ["miss30", "burst"])
def test_the_loop_misses_exactly_the_planned_updates(cfg, fault):
    ev = crank_events(3, cfg.scenario.duration, 1)
    r = simulate(cfg, "six_rule", ev, noise_seed=5, faults=fault)
    p = FaultPlan(fault, len(ev), 5, cfg.actuator.latch_delay, cfg.actuator.latch_window)
    planned = int(p.missed[: r.updates + r.missed].sum())
    assert r.missed == planned > 0
    assert r.updates + r.missed in (len(ev), len(ev) - 1)  # the last latch may fall past the end


def test_late_latches_are_counted_and_none_missed(cfg):
    ev = crank_events(3, cfg.scenario.duration, 1)
    r = simulate(cfg, "six_rule", ev, noise_seed=5, faults="late30")
    assert r.missed == 0 and 0.2 * r.updates < r.late < 0.4 * r.updates


@pytest.mark.study
@pytest.mark.parametrize("fault", ["miss30", "burst"])
@pytest.mark.parametrize("method", ["none", "six_rule", "timing_aware"])
def test_with_the_supervisor_no_strategy_is_worse_than_open_loop_under_faults(cfg, fault, method):
    """The issue's bar (issue 10): under 30 % random misses and under bursts, supervised, every
    strategy at or below open loop on the same faults, as the study judges it: the mean over a
    case's seeds (case 3, seeds 0-3). A single run can be worse: a burst that begins just after
    a large feedback command at the tip-in holds it (case 3 seed 0, bursts: `none` 1.15x, six_rule
    1.04x), and no rule can take back the first hold."""
    e2 = {m: [] for m in ("open_loop", method)}
    for seed in range(4):
        ev = crank_events(3, cfg.scenario.duration, seed)
        for m in e2:
            e2[m].append(simulate(cfg, m, ev, noise_seed=seed, faults=fault).e2)
    assert np.mean(e2[method]) <= np.mean(e2["open_loop"])


def test_the_held_rule_keeps_a_feedback_command_from_being_held_until_the_actuator_lets_go(cfg):
    """The worst run of `ptdamp study --first-seed 100 --seeds 20 --faults burst` before the held
    rule: case 4 seed 109, two bursts straddle the tip-in with one latch between them, and
    `none`'s command of that latch was held 200 ms, to 6.5x open loop's run of the same seed.
    The authority bound alone takes it to 2.98x; with the rule the command of that latch is the
    demand, 1.66x (the first burst still holds a feedback command, which no rule can take back).
    In the other such run, case 3 seed 100, the bound alone does better than with the rule
    (1.64x against 1.81x): the tip-in's command latched just before the first burst is the one
    held, and the rule only takes the feedback away after it."""
    spec = study.RunSpec("none", 4, 109, 0.03, "nominal", fault="burst")
    open_loop = study.run_one(cfg, replace(spec, method="open_loop")).e2
    c = cfg.controller
    without = replace(cfg, controller=replace(c, supervisor=replace(c.supervisor, held_trip=60.0)))
    assert study.run_one(without, spec).e2 > 2.5 * open_loop
    assert study.run_one(cfg, spec).e2 < 2.0 * open_loop


def test_the_authority_bound_keeps_dense_misses_from_pumping_the_shuffle(cfg):
    """The worst run of `ptdamp study --first-seed 100 --seeds 20 --faults miss30` with the held
    rule: case 7 seed 108, 16 of the 26 updates from 2.11 to 2.82 s missed, never more than
    three in a row, so the held rule never trips. The held-input law's commands of 10-15 N off
    the demand, each held two to four intervals, pumped the shuffle to 2.18x open loop's run of
    the same seed. Within `authority` (6 N) of the demand: 0.84x measured."""
    spec = study.RunSpec("six_rule", 7, 108, 0.03, "nominal", fault="miss30")
    open_loop = study.run_one(cfg, replace(spec, method="open_loop")).e2
    c = cfg.controller
    unbounded = replace(cfg, controller=replace(c, supervisor=replace(c.supervisor, authority=1e4)))
    assert study.run_one(unbounded, spec).e2 > 2.0 * open_loop
    assert study.run_one(cfg, spec).e2 < open_loop


def test_the_ideal_timing_latches_each_command_at_its_own_tick(cfg):
    """The reference timing has no latch delay: a fault plan built on the rig's 2 ms delay once
    latched every ideal update 2 ms late, and ideal_timing's norm rose by 4 % (case 3 seed 0)."""
    ev = crank_events(3, cfg.scenario.duration, 0)
    r = simulate(cfg, "ideal_timing", ev, noise_seed=3, record=True)
    assert r.late == 0
    latched = np.array([c.t for c in r.commands])
    forces = np.array([c.u for c in r.commands])
    # a sample at a latch instant is taken before the latch (physics.schedule's order)
    i = np.searchsorted(latched, r.t - 1e-9, side="right") - 1
    held = i >= 0
    assert np.array_equal(r.u[held], forces[i[held]])


@pytest.mark.study
def test_the_envelope_leaves_fault_free_runs_three_times_their_largest_error(cfg):
    """The envelope rule is for a loop that diverges, not for a tip-in: `none`, the least damped
    feedback strategy, stays under a third of it in fault-free runs (7.3 mm at most measured)."""
    envelope = cfg.controller.supervisor.envelope
    for case in (3, 7):
        for seed in range(3):
            r = simulate(cfg, "none", crank_events(case, cfg.scenario.duration, seed), noise_seed=seed, record=True)
            assert np.max(np.abs(r.y - r.r)) < envelope / 3, (case, seed)
            assert not any(c.trace.degrade for c in r.commands), (case, seed)

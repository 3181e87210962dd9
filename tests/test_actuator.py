"""The actuator (sim/actuator.py): its rules against hand-worked instants and forces, its timing
faults, and what the offline loop makes of them."""
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.service.config import ActuatorSpec
from ptdamp.service.control.latches import Latch
from ptdamp.sim import study
from ptdamp.sim.actuator import BURST_LENGTHS, FAULTS, LATE_SHARE, Actuator, FaultPlan, LetGo, Report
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


# --- the state machine: every instant and force below is worked out by hand ------------------
U0 = -3.0  # the force held before the first latch
TIMEOUT = 0.2
TRIG = 1.0  # the first trigger; the next ones every 40 ms


def actuator(faults: str = "none", seed: int = 0, grid: float | None = None) -> Actuator:
    spec = ActuatorSpec(latch_delay=DELAY, latch_window=WINDOW, command_timeout=TIMEOUT, faults=faults)
    return Actuator(spec, 50, seed, U0, grid=grid)


def first(fault: str, late: bool = False) -> tuple[int, int]:
    """A seed and the first update of its plan with a missed (or late) fate, past update 0."""
    for seed in range(100):
        p = FaultPlan(fault, 50, seed, DELAY, WINDOW)
        hits = [n for n in range(1, 50) if (p.fate(n).late(DELAY) if late else p.fate(n).missed)]
        if hits and not (p.missed[:hits[0]].any() or (p.delay[:hits[0]] > DELAY).any()):
            return seed, hits[0]
    raise AssertionError("no plan with such a fate")


def on_time(act: Actuator, n: int, u: float) -> list:
    """Update n answered 0.5 ms after its trigger, then its latch instant."""
    t = TRIG + 0.04 * n
    act.trigger(n, t)
    assert act.command(n % 256, u, t + 0.0005) == []  # nothing before its latch instant
    return act.latch_instant(t + DELAY)


def test_an_answer_in_by_the_latch_instant_is_latched_then_and_reported_on_time():
    act = actuator()
    assert on_time(act, 0, 5.0) == [Report(TRIG + DELAY, 0, Latch.ON_TIME, 5.0, TRIG + DELAY, False)]
    assert act.u == 5.0
    # the next one: HeldFor is the time from the previous latch
    (r,) = on_time(act, 1, 6.0)
    assert (r.t, r.u, r.latch) == (TRIG + 0.04 + DELAY, 6.0, Latch.ON_TIME)
    assert r.held_for == pytest.approx(0.04)
    assert (act.tally.updates, act.tally.late, act.tally.missed) == (2, 0, 0)


def test_an_answer_after_the_latch_instant_but_inside_the_window_is_latched_on_arrival():
    act = actuator()
    act.trigger(0, TRIG)
    assert act.latch_instant(TRIG + DELAY) == []  # no answer yet: the force before it stays
    assert act.u == U0
    (r,) = act.command(0, 4.0, TRIG + 0.004)
    assert r == Report(TRIG + 0.004, 0, Latch.LATE, 4.0, TRIG + 0.004, False)
    assert act.u == 4.0 and act.tally.late == 1
    # a real-time driver acts when its loop came round, on its plant's clock
    act.trigger(1, TRIG + 0.04)
    act.latch_instant(TRIG + 0.04 + DELAY)
    (r,) = act.command(1, 2.0, TRIG + 0.044, at=TRIG + 0.0443)
    assert r.t == TRIG + 0.0443 and r.held_for == pytest.approx(0.0403)


def test_an_answer_on_time_by_its_stamp_but_read_after_the_latch_instant_is_latched_on_time():
    """The rig's loop may come to the latch instant before it has read an answer whose stamp is
    in time: taken on arrival, and on time."""
    act = actuator()
    act.trigger(0, TRIG + 3e-5)  # the trigger's send stamp, a little after the rig's instant
    assert act.latch_instant(TRIG + DELAY) == []
    (r,) = act.command(0, 4.0, TRIG + DELAY, at=TRIG + DELAY + 1e-4)
    assert (r.t, r.latch, r.u) == (TRIG + DELAY + 1e-4, Latch.ON_TIME, 4.0)


def test_an_answer_past_the_window_misses_the_update_and_the_force_before_it_holds():
    act = actuator()
    on_time(act, 0, 5.0)
    act.trigger(1, TRIG + 0.04)
    act.latch_instant(TRIG + 0.04 + DELAY)
    (r,) = act.command(1, 9.0, TRIG + 0.04 + WINDOW + 1e-4)
    assert (r.latch, r.u, r.injected) == (Latch.MISSED, 5.0, False)
    assert act.u == 5.0 and act.tally.missed == 1 and act.tally.updates == 1
    assert act.advance(TRIG + 0.1) == []  # reported once, and the window is no more


def test_an_unanswered_update_is_reported_missed_when_its_window_closes():
    act = actuator()
    on_time(act, 0, 5.0)
    act.trigger(1, TRIG + 0.04)
    act.latch_instant(TRIG + 0.04 + DELAY)
    assert act.advance(TRIG + 0.04 + WINDOW - 1e-4) == []
    (r,) = act.advance(TRIG + 0.04 + WINDOW + 3e-4)  # offline: at the very instant it closed
    assert (r.t, r.latch, r.u, r.injected) == (TRIG + 0.04 + WINDOW, Latch.MISSED, 5.0, False)
    assert r.held_for == pytest.approx(0.04 - DELAY + WINDOW)
    assert act.command(1, 9.0, TRIG + 0.04 + WINDOW + 4e-4) == []  # answers no open update
    assert act.u == 5.0 and act.answering(1) is None


def test_the_plans_miss_drops_an_answer_in_time_and_holds_the_previous_force():
    seed, n = first("miss30")
    act = actuator("miss30", seed)
    for k in range(n):
        on_time(act, k, float(k))
    t = TRIG + 0.04 * n
    assert on_time(act, n, 99.0) == []  # answered at once, and not latched
    assert act.tally.missed == act.tally.injected_missed == 1  # decided at its latch instant
    assert act.missed_at == [t + DELAY]
    (r,) = act.advance(t + WINDOW, at=t + WINDOW + 2e-4)
    held = pytest.approx(0.04 - DELAY + WINDOW + 2e-4)
    assert r == Report(t + WINDOW + 2e-4, n % 256, Latch.MISSED, float(n - 1), held, True)
    assert act.u == float(n - 1)


def test_the_plans_late_fate_latches_the_answer_at_its_delay():
    seed, n = first("late30", late=True)
    act = actuator("late30", seed)
    for k in range(n):
        on_time(act, k, float(k))
    t, delay = TRIG + 0.04 * n, act.plan.fate(n).delay
    assert DELAY < delay <= WINDOW
    assert on_time(act, n, 7.0) == []  # held back past its latch instant
    assert act.advance(t + delay - 1e-6) == [] and act.u == float(n - 1)
    (r,) = act.advance(t + WINDOW)
    assert r == Report(t + delay, n % 256, Latch.LATE, 7.0, pytest.approx(0.04 - DELAY + delay), True)
    assert act.u == 7.0 and act.tally.injected_late == act.tally.late == 1
    # ... and never before its latch instant, whenever the driver comes to it
    act = actuator("late30", seed)
    for k in range(n):
        on_time(act, k, float(k))
    act.trigger(n, t)
    act.command(n % 256, 7.0, t + 0.0005)
    assert act.advance(t + WINDOW) == [] and act.latch_instant(t + DELAY) == []
    (r,) = act.advance(t + WINDOW)
    assert (r.t, r.latch, r.u) == (t + delay, Latch.LATE, 7.0)
    # the same fate, its answer after the plan's instant: latched on arrival
    act = actuator("late30", seed)
    for k in range(n):
        on_time(act, k, float(k))
    act.trigger(n, t)
    assert act.latch_instant(t + DELAY) == []
    (r,) = act.command(n % 256, 8.0, t + WINDOW)
    assert (r.t, r.latch, r.u, r.injected) == (t + WINDOW, Latch.LATE, 8.0, True)


def test_on_the_grid_every_instant_is_a_whole_step():
    seed, n = first("late30", late=True)
    act = actuator("late30", seed, grid=1e-4)
    for k in range(n + 1):
        i = 10000 + 400 * k
        act.trigger(k, i)
        act.command(k % 256, float(k), i)
        act.latch_instant(i + 20)
    due = 10000 + 400 * n + round(act.plan.fate(n).delay / 1e-4)
    assert act.advance(due - 1) == []
    (r,) = act.advance(due + 7)
    assert r.t == due and isinstance(r.t, int) and r.held_for == due - (10000 + 400 * (n - 1) + 20)


def test_no_latch_for_command_timeout_and_the_force_is_let_go_once():
    act = actuator()
    on_time(act, 0, 5.0)
    last = TRIG + DELAY
    assert act.advance(last + TIMEOUT) == []  # not yet: longer than the timeout, not as long
    assert act.advance(last + TIMEOUT + 1e-3) == [LetGo(last + TIMEOUT)]
    assert act.u == 0.0 and act.tally.let_go == 1
    assert act.advance(last + 1.0) == []
    # on a real-time rig, at the pass that found it, judged on the plant's clock
    act = actuator()
    on_time(act, 0, 5.0)
    assert act.advance(1e9, at=last + TIMEOUT) == []
    assert act.advance(1e9, at=last + TIMEOUT + 1e-4) == [LetGo(last + TIMEOUT + 1e-4)]


def test_a_miss_reports_the_force_in_place_at_its_latch_instant_even_if_let_go_since():
    act = actuator()
    on_time(act, 0, 5.0)
    t = TRIG + DELAY + TIMEOUT - 0.001  # an update whose latch instant is 1 ms before the let-go
    act.trigger(1, t - DELAY)
    act.latch_instant(t)
    outcomes = act.advance(t - DELAY + WINDOW)
    assert outcomes[1] == LetGo(TRIG + DELAY + TIMEOUT) and act.u == 0.0
    assert (outcomes[0].latch, outcomes[0].u) == (Latch.MISSED, 5.0)


def test_a_command_answers_its_own_open_update_once_or_without_an_event_the_newest():
    act = actuator()
    act.trigger(0, TRIG)
    act.trigger(1, TRIG + 0.001)
    assert act.answering(None) == 1 and act.answering(0) == 0 and act.answering(7) is None
    assert act.command(None, 3.0, TRIG + 0.0015) == []
    assert act.answering(1) is None  # answered
    act.latch_instant(TRIG + DELAY)
    (r,) = act.latch_instant(TRIG + 0.001 + DELAY)
    assert (r.event, r.u) == (1, 3.0)
    (r,) = act.advance(TRIG + WINDOW)  # update 0 was never answered
    assert (r.event, r.latch, r.u) == (0, Latch.MISSED, U0)


def test_events_wrap_at_256_and_signing_off_lets_go_at_once():
    act = actuator()
    (r,) = on_time(act, 300, 2.0)
    assert r.event == 300 % 256 and act.u == 2.0
    act.off()
    assert act.u == 0.0 and act.tally.let_go == 0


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

"""The gain for an uncertain hold (hold_robust.py) against independent computations: the DARE
for a hold known exactly, value iteration of the Bellman equation, a Monte Carlo run of the
random-hold system; and, in closed loop, the runaway of a stiff timing_aware that it removes."""
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.service.config import Config
from ptdamp.service.control import hold_robust, timing_aware
from ptdamp.service.control.hold_robust import (NotStabilisable, evaluate, held_intervals, hold_distribution,
                                                mean_square_radius, robust_gain, run_lengths, stiffest_within)
from ptdamp.service.control.sdc import H2Weights, held_input_gain
from ptdamp.service.control.timing_aware import HoldGainTable, TimingAwareSettings
from ptdamp.sim import closed_loop
from ptdamp.sim.study import RunSpec, run_one

HOLDS = np.linspace(0.020, 0.060, 9)


@pytest.fixture(scope="module")
def intervals(plant):
    return held_intervals(plant, H2Weights(), HOLDS)


def value_iteration(ms, ts, w, steps=4000):
    """The Bellman equation of hold_robust's docstring iterated from S = 0, written out plainly."""
    n = ts.shape[1]
    s = np.zeros((n, n))
    for _ in range(steps):
        g = sum(wi * (m + t.T @ s @ t) for wi, m, t in zip(w, ms, ts))
        k = np.linalg.solve(g[n:, n:], g[n:, :n])
        s = g[:n, :n] - g[:n, n:] @ k
    return k, s


def test_a_hold_known_exactly_gives_the_dare_gain(plant, intervals):
    ms, ts = intervals
    for i in (0, 4, 8):
        w = np.zeros(len(HOLDS))
        w[i] = 1.0
        start = held_input_gain(plant, H2Weights(), HOLDS[(i + 4) % 9])[2]  # another hold's: it holds the loop
        k, _ = robust_gain(ms, ts, w, start)
        np.testing.assert_allclose(k, held_input_gain(plant, H2Weights(), HOLDS[i])[2], rtol=1e-8)


@pytest.mark.parametrize("mean, spread", [(0.030, 0.008), (0.040, 0.016), (0.055, 0.004)])
def test_policy_iteration_agrees_with_value_iteration(plant, intervals, mean, spread):
    ms, ts = intervals
    w = hold_distribution(HOLDS, mean, spread)
    k, s = robust_gain(ms, ts, w, held_input_gain(plant, H2Weights(), mean)[2])
    k_vi, s_vi = value_iteration(ms, ts, w)
    np.testing.assert_allclose(k, k_vi, rtol=1e-6)
    np.testing.assert_allclose(s, s_vi, rtol=1e-6, atol=1e-9 * np.abs(s).max())


def test_the_expected_cost_is_what_a_monte_carlo_run_of_random_holds_costs(plant, intervals):
    """x0' S x0 of `evaluate` against 400 runs of 150 intervals, each hold drawn from w."""
    ms, ts = intervals
    w = hold_distribution(HOLDS, 0.040, 0.012)
    k = held_input_gain(plant, H2Weights(), 0.030)[2]
    x0 = np.zeros(ts.shape[1])
    x0[0] = 0.01  # the body 10 mm off
    rng = np.random.default_rng(3)
    costs = []
    for _ in range(400):
        x, cost = x0.copy(), 0.0
        for i in rng.choice(len(HOLDS), size=150, p=w):
            z = np.append(x, -k @ x)
            cost += z @ ms[i] @ z
            x = ts[i] @ z
        costs.append(cost)
    predicted = x0 @ evaluate(ms, ts, w, k) @ x0
    assert np.mean(costs) == pytest.approx(predicted, rel=3 * np.std(costs) / np.sqrt(400) / predicted + 1e-3)


def test_no_other_gain_costs_less_over_the_holds(plant, intervals):
    """Optimality as a property: 200 random perturbations of K, each evaluated exactly."""
    ms, ts = intervals
    w = hold_distribution(HOLDS, 0.035, 0.012)
    k, s = robust_gain(ms, ts, w, held_input_gain(plant, H2Weights(), 0.035)[2])
    rng = np.random.default_rng(5)
    for _ in range(200):
        other = k * (1.0 + 0.05 * rng.standard_normal(k.shape))
        try:
            s_other = evaluate(ms, ts, w, other)
        except NotStabilisable:
            continue
        assert np.linalg.eigvalsh(s_other - s).min() > -1e-9 * np.abs(s).max()  # costs more from every state


def test_a_start_that_cannot_hold_the_loop_gives_way_to_no_feedback(plant, intervals):
    """The plant is stable, so K = 0 holds the loop over any holds: a start that does not (the
    exact-hold gain at q_xb 1e10, the tuner's upper bound, over a 16 ms spread) ends at the same
    gain as a good start."""
    ms, ts = intervals
    w = hold_distribution(HOLDS, 0.040, 0.010)
    good, _ = robust_gain(ms, ts, w, held_input_gain(plant, H2Weights(), 0.040)[2])
    bad_start = -3.0 * held_input_gain(plant, H2Weights(), 0.040)[2]
    with pytest.raises(NotStabilisable):
        evaluate(ms, ts, w, bad_start)
    np.testing.assert_allclose(robust_gain(ms, ts, w, bad_start)[0], good, rtol=1e-8)
    stiff = H2Weights(q_xb=1e10, q_vb=10.0)
    ms_s, ts_s = held_intervals(plant, stiff, HOLDS)
    robust_gain(ms_s, ts_s, hold_distribution(HOLDS, 0.020, 0.016), held_input_gain(plant, stiff, 0.020)[2])


def test_an_unstable_plant_that_no_gain_holds_is_refused(plant, intervals):
    ms, ts = intervals
    grown = ts * 1.5  # every interval multiplies the state by more than it can lose
    with pytest.raises(NotStabilisable):
        robust_gain(ms, grown, hold_distribution(HOLDS, 0.040, 0.010), np.zeros((1, ts.shape[1])))


def test_the_hold_distribution_is_a_normal_one_cut_into_the_grid():
    w = hold_distribution(HOLDS, 0.040, 0.008)
    assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    assert w @ HOLDS == pytest.approx(0.040, abs=1e-4)  # symmetric in the middle of the grid
    assert np.sqrt(w @ (HOLDS - 0.040) ** 2) == pytest.approx(0.008, rel=0.1)  # 5 ms cells blur it a little
    tail = hold_distribution(HOLDS, 0.058, 0.010)
    assert tail[-1] > 0.4  # the end point takes all the holds beyond it
    np.testing.assert_allclose(hold_distribution(HOLDS, 0.031, 1e-6), np.eye(9)[2], atol=1e-12)


def test_the_table_flattens_with_the_spread_and_is_exact_without_it(plant):
    s = TimingAwareSettings()
    table = HoldGainTable(plant, H2Weights(), s)
    for j in (0, 10, 20):
        np.testing.assert_allclose(table.gains[0, 0, j], held_input_gain(plant, H2Weights(), table.holds[j])[2][0], rtol=1e-12)
    # the less the hold is known, the less the gain can make of the prediction
    ranges = np.ptp(table.gains[0, :, :, 0], axis=1)
    assert np.all(np.diff(ranges) < 0)  # K[X_B] spans 460 over the holds exactly known, 238 at 16 ms
    np.testing.assert_allclose(table.gain(0.040, 1.0), table.gains[0, -1, 10])  # beyond the last spread: the last
    mid = table.gain(0.040, 0.5 * (table.spreads[1] + table.spreads[2]))
    np.testing.assert_allclose(mid, 0.5 * (table.gains[0, 1, 10] + table.gains[0, 2, 10]))


# The first tuned timing_aware (git show a6ce8ba:configs/rig.timing_aware.tuned.toml): with the
# gain for the predicted hold alone it diverged in case 5 (holds uniform over 20-60 ms, which the
# crank predicts no better than chance), seed 5: ||e||_2 1.08 m against 0.04 for the hand-tuned
# (0.55 since the limit rule backs the gain off, supervisor.py).
FIRST_TUNED = {"q_xb": 7.74e7, "q_vb": 5.01e4, "trust": 0.978}
SHIPPED_SPREADS = timing_aware.SPREAD_LEVELS
SHIPPED_MISSES = timing_aware.MISS_LEVELS


def _forget_solved():
    closed_loop.solved.cache_clear()
    timing_aware.gain_table.cache_clear()


def _tuned_run(monkeypatch, tuned: dict, spec: RunSpec, **levels):
    """The run `spec` of a timing_aware with the `tuned` knobs, its table solved on `levels`
    (SPREAD_LEVELS, MISS_LEVELS) in place of the shipped ones. The supervisor's authority bound
    is off: these runs judge the gain table, and the bound would hide a gain's runaway (case 5
    seed 5 below: 0.30 with it, 0.55 without; case 3 seed 1 under misses: 0.33 and 0.86)."""
    for name, value in levels.items():
        monkeypatch.setattr(timing_aware, name, value)
    _forget_solved()  # the study solves a design once per settings: not this time
    base = Config()
    c = base.controller
    ctrl = replace(c, weights=replace(c.weights, q_xb=tuned["q_xb"], q_vb=tuned["q_vb"]),
                   timing=replace(c.timing, trust=tuned["trust"]),
                   supervisor=replace(c.supervisor, authority=1e4))
    return run_one(replace(base, controller=ctrl), spec)


def test_planning_for_the_spread_of_the_holds_keeps_a_stiff_gain_from_running_away(monkeypatch):
    spec = RunSpec("timing_aware", 5, 5, 0.030, "nominal")
    exact = _tuned_run(monkeypatch, FIRST_TUNED, spec, SPREAD_LEVELS=np.array([0.0, 1e-9]))  # as good as no spread
    # a grid whose last spread level is odd solves that level (nothing above it to interpolate from)
    assert np.isfinite(timing_aware.HoldGainTable(Config().plant, H2Weights(), TimingAwareSettings()).gains).all()
    robust = _tuned_run(monkeypatch, FIRST_TUNED, spec, SPREAD_LEVELS=SHIPPED_SPREADS)
    _forget_solved()
    assert exact.e2 > 0.3  # diverged (0.55): neither the gentle gain nor feed-forward made up for it
    assert robust.e2 < 0.05 and robust.limited <= 2


# --- missed updates -----------------------------------------------------------------------
TUNED = H2Weights(q_xb=2.30491e8, q_vb=1.32220e5)  # the tuned timing_aware (docs/results.md, "Automatic tuning")


def test_a_missed_update_is_a_longer_hold_for_the_command_that_latches(plant):
    """The table's model of misses against the miss process itself: at every crank interval the
    command u = -K x is computed, and it latches with probability 1 - p, else the force before
    it stays. 400 such runs of 150 intervals, each started at a latch, cost what `evaluate`
    says over run_lengths' holds of 1, 2, ... intervals."""
    tau, p_miss, longest = 0.036, 0.3, 30  # 0.3^30: the cut costs nothing
    ms, ts = held_intervals(plant, H2Weights(), tau * np.arange(1, longest + 1))
    w = run_lengths(p_miss, longest)
    k = 0.5 * held_input_gain(plant, H2Weights(), tau)[2]  # any gain that holds the loop
    x0 = np.zeros(ts.shape[1])
    x0[0] = 0.01
    rng = np.random.default_rng(11)
    costs = []
    for _ in range(400):
        x, u, cost = x0.copy(), -k @ x0, 0.0
        for _ in range(150):
            z = np.append(x, u)
            cost += z @ ms[0] @ z
            x = ts[0] @ z
            if rng.random() >= p_miss:
                u = -k @ x
        costs.append(cost)
    predicted = x0 @ evaluate(ms, ts, w, k) @ x0
    assert np.mean(costs) == pytest.approx(predicted, rel=3 * np.std(costs) / np.sqrt(400) / predicted + 1e-3)


def test_run_lengths_are_geometric_and_cut():
    w = run_lengths(0.3, 5)
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(w[1:] / w[:-1], 0.3)
    np.testing.assert_allclose(run_lengths(0.0, 5), np.eye(5)[0])


def test_the_stiffest_gain_within_a_bound_is_on_its_edge(plant):
    """Property over random bounds: the result keeps its radius within the bound, and one
    bisection step stiffer would not."""
    holds = np.linspace(0.025, 0.055, 7)
    exact = [held_intervals(plant, TUNED, h * np.arange(1, 6)) for h in holds]
    ts = np.array([t for _, t in exact])
    w = np.broadcast_to(run_lengths(0.2, 5), (len(holds), 5))
    stiff = np.array([held_input_gain(plant, TUNED, h)[2] for h in holds])
    soft = np.zeros_like(stiff)
    r_stiff, r_soft = mean_square_radius(ts, w, stiff), mean_square_radius(ts, w, soft)
    assert np.all(r_stiff > 1.0) and np.all(r_soft < 1.0)  # the planned gain diverges at 20 % misses
    rng = np.random.default_rng(2)
    for _ in range(20):
        bound = r_soft + rng.uniform(0.0, 1.0, len(holds)) * (np.minimum(r_stiff, 2.0) - r_soft)
        k = stiffest_within(ts, w, stiff, soft, bound)
        assert np.all(mean_square_radius(ts, w, k) <= bound)
        beta = np.linalg.norm((k - stiff)[:, 0], axis=1) / np.linalg.norm(stiff[:, 0], axis=1)
        stiffer = stiff + (beta - 2.0 ** -6)[:, None, None] * (soft - stiff)
        assert np.all(mean_square_radius(ts, w, stiffer) > bound)
    np.testing.assert_array_equal(stiffest_within(ts, w, stiff, soft, r_stiff * (1 + 1e-9)), stiff)  # within already


def test_the_radius_test_without_eigenvalues_agrees_with_the_eigenvalues(plant):
    """hold_robust's solve-and-check-definite test of `radius < bound` against the spectral
    radius itself, over 300 random gains and bounds on either side."""
    holds = np.linspace(0.025, 0.055, 5)
    ts = np.array([held_intervals(plant, TUNED, h * np.arange(1, 6))[1] for h in holds])
    w = np.broadcast_to(run_lengths(0.3, 5), (len(holds), 5))
    rng = np.random.default_rng(8)
    base = np.array([held_input_gain(plant, TUNED, h)[2] for h in holds])
    for _ in range(60):
        k = base * rng.uniform(-0.5, 1.5, base.shape)
        radius = mean_square_radius(ts, w, k)
        bound = radius * rng.choice([0.9, 0.99, 1.01, 1.1], len(holds))
        got = hold_robust._shrinks_faster_than(hold_robust._step(ts, w, hold_robust._with_gain(k)), bound)
        np.testing.assert_array_equal(got, radius < bound)


@pytest.fixture(scope="module", params=[H2Weights(), TUNED], ids=["hand-tuned", "tuned"])
def miss_table(request, plant):
    return request.param, HoldGainTable(plant, request.param, TimingAwareSettings())


def test_the_gain_for_misses_keeps_the_loop_shrinking_as_fast_as_open_loop(plant, miss_table):
    """Every miss level's gains (for holds known exactly) keep the mean square of the state
    shrinking at least as fast as no feedback, over the holds those misses give; where the
    gain planned without misses already does, it is kept."""
    weights, table = miss_table
    kept = set()
    for m, missed in enumerate(table.misses[1:], start=1):
        w = run_lengths(missed, timing_aware.LONGEST_RUN)
        for j in (0, 8, 20):
            ts = held_intervals(plant, weights, table.holds[j] * np.arange(1, timing_aware.LONGEST_RUN + 1))[1]
            planned, k = table.gains[0, 0, j][None, :], table.gains[m, 0, j][None, :]
            bound = mean_square_radius(ts, w, np.zeros_like(k))
            assert mean_square_radius(ts, w, k) <= bound + 1e-12
            if mean_square_radius(ts, w, planned) <= bound:
                np.testing.assert_array_equal(k, planned)
                kept.add((missed, j))
    # at 36 ms: the hand-tuned gain is kept at 10 % misses (radius 0.76 against open loop's
    # 0.86), and not at 30 % (1.72); the tuned gain at none (2.13 at 10 %)
    at_36_ms = {float(missed) for missed, j in kept if j == 8}
    assert at_36_ms == ({0.1} if weights == H2Weights() else set())


def test_the_gain_softens_with_the_share_of_misses(miss_table):
    _, table = miss_table
    k_xb = table.gains[:, ::2, :, 0]  # K[X_B] over misses, the solved (even) spreads, holds
    assert np.all(np.diff(k_xb, axis=0) <= 1e-9 * k_xb.max())
    np.testing.assert_allclose(table.gain(0.040, 0.0, 0.9), table.gains[-1, 0, 10])  # beyond the last share
    mid = table.gain(0.040, 0.0, 0.5 * (table.misses[2] + table.misses[3]))
    np.testing.assert_allclose(mid, 0.5 * (table.gains[2, 0, 10] + table.gains[3, 0, 10]))


# The second tuned timing_aware (git show db023f5:configs/rig.timing_aware.tuned.toml): with the
# gain planned for the spread alone, it ran away in 24 of 210 runs under `miss30` and bursts.
SECOND_TUNED = {"q_xb": 2.30491e8, "q_vb": 1.32220e5, "trust": 0.966667}


def test_planning_for_the_missed_updates_keeps_a_stiff_gain_from_running_away(monkeypatch):
    """Case 3 seed 1 under 30 % misses: without the miss rows (a share of 1e-9 at most) the
    stiff gain diverges, 0.86 m, with 18 commands limited; with them it stays below open loop
    (0.066 against 0.117), with none."""
    spec = RunSpec("timing_aware", 3, 1, 0.030, "nominal", fault="miss30")
    unplanned = _tuned_run(monkeypatch, SECOND_TUNED, spec, MISS_LEVELS=np.array([0.0, 1e-9]))
    planned = _tuned_run(monkeypatch, SECOND_TUNED, spec, MISS_LEVELS=SHIPPED_MISSES)
    _forget_solved()
    open_loop = run_one(Config(), replace(spec, method="open_loop"))
    assert unplanned.e2 > 0.5 and unplanned.limited >= 0.1 * unplanned.updates
    assert planned.e2 < 0.7 * open_loop.e2 and planned.limited == 0

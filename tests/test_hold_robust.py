"""The gain for an uncertain hold (hold_robust.py) against independent computations: the DARE
for a hold known exactly, value iteration of the Bellman equation, a Monte Carlo run of the
random-hold system; and, in closed loop, the runaway of a stiff timing_aware that it removes."""
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.service.config import Config
from ptdamp.service.control import timing_aware
from ptdamp.service.control.hold_robust import (NotStabilisable, evaluate, held_intervals, hold_distribution,
                                                robust_gain)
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
        np.testing.assert_allclose(table.gains[0, j], held_input_gain(plant, H2Weights(), table.holds[j])[2][0], rtol=1e-12)
    # the less the hold is known, the less the gain can make of the prediction
    ranges = np.ptp(table.gains[:, :, 0], axis=1)
    assert np.all(np.diff(ranges) < 0)  # K[X_B] spans 460 over the holds exactly known, 238 at 16 ms
    np.testing.assert_allclose(table.gain(0.040, 1.0), table.gains[-1, 10])  # beyond the last spread: the last
    mid = table.gain(0.040, 0.5 * (table.spreads[1] + table.spreads[2]))
    np.testing.assert_allclose(mid, 0.5 * (table.gains[1, 10] + table.gains[2, 10]))


# The first tuned timing_aware (git show a6ce8ba:configs/rig.timing_aware.tuned.toml): with the
# gain for the predicted hold alone it diverged in case 5 (holds uniform over 20-60 ms, which the
# crank predicts no better than chance), seed 5: ||e||_2 1.08 m against 0.04 for the hand-tuned
# (0.55 since the limit rule backs the gain off, supervisor.py).
FIRST_TUNED = {"q_xb": 7.74e7, "q_vb": 5.01e4, "trust": 0.978}
SHIPPED_SPREADS = timing_aware.SPREAD_LEVELS


def _tuned_run(monkeypatch, spread_levels):
    monkeypatch.setattr(timing_aware, "SPREAD_LEVELS", spread_levels)
    closed_loop.solved.cache_clear()  # the study solves a design once per settings: not this time
    base = Config()
    c = base.controller
    ctrl = replace(c, weights=replace(c.weights, q_xb=FIRST_TUNED["q_xb"], q_vb=FIRST_TUNED["q_vb"]),
                   timing=replace(c.timing, trust=FIRST_TUNED["trust"]))
    return run_one(replace(base, controller=ctrl), RunSpec("timing_aware", 5, 5, 0.030, "nominal"))


def test_planning_for_the_spread_of_the_holds_keeps_a_stiff_gain_from_running_away(monkeypatch):
    exact = _tuned_run(monkeypatch, np.array([0.0, 1e-9]))  # as good as no spread at all
    robust = _tuned_run(monkeypatch, SHIPPED_SPREADS)
    closed_loop.solved.cache_clear()
    assert exact.e2 > 0.3  # diverged (0.55): neither the gentle gain nor feed-forward made up for it
    assert robust.e2 < 0.05 and robust.limited <= 2

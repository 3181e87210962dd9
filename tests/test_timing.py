"""Fluctuation cases: the intervals stay in the rig's range and follow their pattern."""
import numpy as np
import pytest

from ptdamp.sim.timing import T_MAX, T_MIN, crank_angles, crank_events, engine_speed_rpm


@pytest.mark.parametrize("case", [1, 2, 3, 4])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_intervals_in_range(case, seed):
    ev = crank_events(case, 6.0, seed)
    dt = np.diff(ev)
    assert ev[0] == 0.0 and ev[-1] < 6.0
    assert np.all(dt >= T_MIN - 1e-12) and np.all(dt <= T_MAX + 1e-12)


def test_patterns():
    d1 = np.diff(crank_events(1, 6.0))
    assert d1.max() > 0.049 and d1.min() < 0.029  # the sine reaches both ends
    d2 = np.diff(crank_events(2, 6.0))
    assert d2[0] == pytest.approx(0.050) and d2[-1] < 0.0295 and np.all(np.diff(d2) < 0)
    d4 = np.diff(crank_events(4, 6.0, 0))
    steps = np.diff(d4)
    assert 0.002 < np.std(steps) < 0.004  # a random walk, step sd 3 ms (reflection trims it)
    d3 = np.diff(crank_events(3, 6.0, 0))
    assert abs(np.corrcoef(d3[:-1], d3[1:])[0, 1]) < 0.25  # independent


def test_seeds_are_reproducible_and_distinct():
    assert np.array_equal(crank_events(3, 6.0, 5), crank_events(3, 6.0, 5))
    assert not np.array_equal(crank_events(3, 6.0, 5), crank_events(3, 6.0, 6))


def test_trigger_contents():
    assert engine_speed_rpm(0.030) == pytest.approx(1000.0)
    assert list(crank_angles(np.zeros(5))) == [0.0, 180.0, 360.0, 540.0, 0.0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_harsher_cases(seed):
    from ptdamp.sim.timing import TIP_IN, WIDE_MAX, WIDE_MIN

    d5 = np.diff(crank_events(5, 6.0, seed))
    assert d5.min() >= WIDE_MIN and d5.max() <= WIDE_MAX and (d5.min() < 0.028 or d5.max() > 0.050)
    base, misfire = crank_events(3, 6.0, seed), crank_events(6, 6.0, seed)
    assert len(misfire) == len(base) - 1  # exactly one update skipped...
    i = int(np.searchsorted(base, TIP_IN, side="right"))
    assert base[i] not in misfire and base[i - 1] in misfire and base[i + 1] in misfire  # ...the first after the tip-in
    d7 = np.diff(crank_events(7, 6.0))
    ev7 = crank_events(7, 6.0)[:-1]
    assert np.allclose(d7[ev7 < TIP_IN], T_MAX) and np.allclose(d7[ev7 >= TIP_IN], T_MIN)

"""The compensation strategies: hand-computed values, limits, bounds and the paper's jump."""
import numpy as np
import pytest

from ptdamp.service.control.compensation import (BLENDS, _six_consequents, _tsukamoto, four_rule, linear, none,
                                          prediction, rule_weights, six_rule)

FUZZY = (six_rule, four_rule)


# Hand computations (docs/control.md, section 8), a = u(k), b = u(k+1):
# s = 0.25, v = 0.4: h_up .25, h_prev .75, mid_before .5, mid_after 0, big .4, small .6
#   w = (.25, .75, 0, 0, .2, .3); fractions of the way a -> b: l1 = w1 = .25, l2 = 1 - w2 = .25,
#   l5 = 1 - w5 = .8, l6 = (1 - w6)/2 = .35
#   sum w l = .0625 + .1875 + .16 + .105 = .515; sum w = 1.5 -> .343333...
# s = 0.75, v = 0.4: h_up .75, h_prev .25, mid_after .5, big .4, small .6
#   w = (.75, .25, .2, .3, 0, 0); l1 = .75, l2 = .75, l3 = (1 + .2)/2 = .6, l4 = .3
#   sum w l = .5625 + .1875 + .12 + .09 = .96; sum w = 1.5 -> .64
SIX_HAND = [(0.25, 0.4, 0.515 / 1.5), (0.75, 0.4, 0.96 / 1.5)]
# four_rule at s = .25: w = (.25, .75, before .5), l = (.25, .25, 1 - .5) -> (.0625 + .1875 + .25) / 1.5
# four_rule at s = .75: w = (.75, .25, after .5), l = (.75, .75, .5) -> (.5625 + .1875 + .25) / 1.5
FOUR_HAND = [(0.25, 0.5 / 1.5), (0.75, 1.0 / 1.5)]


@pytest.mark.parametrize("a,b", [(1.0, 3.0), (3.0, 1.0), (-2.0, 0.5), (0.5, -2.0)])
@pytest.mark.parametrize("s,v,frac", SIX_HAND)
def test_six_rule_hand_values_both_branches(a, b, s, v, frac):
    assert six_rule(a, b, s, v) == pytest.approx(a + frac * (b - a), rel=1e-12)


@pytest.mark.parametrize("a,b", [(1.0, 3.0), (3.0, 1.0)])
@pytest.mark.parametrize("s,frac", FOUR_HAND)
def test_four_rule_hand_values_both_branches(a, b, s, frac):
    for v in (0.0, 0.7, 1.0):  # no speed input
        assert four_rule(a, b, s, v) == pytest.approx(a + frac * (b - a), rel=1e-12)


def test_weights_hand_values():
    assert rule_weights(0.25, 0.4) == pytest.approx((0.25, 0.75, 0.0, 0.0, 0.2, 0.3))
    assert rule_weights(0.75, 0.4) == pytest.approx((0.75, 0.25, 0.2, 0.3, 0.0, 0.0))


@pytest.mark.parametrize("f", list(BLENDS.values()))
def test_du_zero_gives_u_k(f):
    for s in (0.0, 0.3, 0.5, 0.9, 1.0):
        assert f(2.5, 2.5, s, 0.6) == 2.5


@pytest.mark.parametrize("f", FUZZY + (linear,))
def test_limits_of_s(f):
    for a, b in ((1.0, 4.0), (4.0, 1.0)):
        for v in (0.0, 0.5, 1.0):
            assert f(a, b, 0.0, v) == pytest.approx(a, abs=1e-12)
            assert f(a, b, 1.0, v) == pytest.approx(b, abs=1e-12)
            assert f(a, b, 1e-9, v) == pytest.approx(a, abs=1e-7)
            assert f(a, b, 1 - 1e-9, v) == pytest.approx(b, abs=1e-7)


@pytest.mark.parametrize("f", list(BLENDS.values()))
def test_output_stays_between_the_two_commands(f):
    rng = np.random.default_rng(7)
    n = 100_000
    a, b = rng.normal(0, 10, n), rng.normal(0, 10, n)
    b[::97] = a[::97]
    s, v = rng.uniform(0, 1, n), rng.uniform(0, 1, n)
    s[::50], v[::31] = 0.5, 0.0
    out = np.array([f(*args) for args in zip(a, b, s, v)])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    assert np.all(out >= lo - 1e-12) and np.all(out <= hi + 1e-12)


def test_both_branches_of_the_table_give_the_same_fractions():
    """Each consequent lies a fixed fraction of the way from u(k) to u(k+1), whichever is
    larger: l = (w1, 1 - w2, (1 + w3)/2, w4, 1 - w5, (1 - w6)/2)."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        a, b = rng.normal(0, 5, 2)
        w = np.array(rng.uniform(0, 1, 6))
        closed_form = np.array([w[0], 1 - w[1], (1 + w[2]) / 2, w[3], 1 - w[4], (1 - w[5]) / 2])
        for u_k, u_k1 in ((min(a, b), max(a, b)), (max(a, b), min(a, b))):
            frac = (np.array(_six_consequents(u_k, u_k1, tuple(w))) - u_k) / (u_k1 - u_k)
            assert np.allclose(frac, closed_form, atol=1e-9)


def test_linear_is_rules_one_and_two_alone():
    rng = np.random.default_rng(5)
    for _ in range(5000):
        a, b = rng.normal(0, 5, 2)
        s, v = rng.uniform(0, 1, 2)
        w = rule_weights(s, v)
        w12 = (w[0], w[1], 0, 0, 0, 0)
        assert _tsukamoto(w12, _six_consequents(a, b, w12), a) == pytest.approx(linear(a, b, s, v), abs=1e-9)


def test_six_rule_jumps_at_half_period():
    """docs/control.md, 8.5: at v = 0 u(t*) jumps from 1/4 to 3/4 of the way across s = 1/2."""
    assert six_rule(0.0, 1.0, 0.5 - 1e-9, 0.0) == pytest.approx(0.25, abs=1e-6)
    assert six_rule(0.0, 1.0, 0.5 + 1e-9, 0.0) == pytest.approx(0.75, abs=1e-6)
    # speed Big pulls the first half toward u(k+1) and the second half back toward linear
    assert six_rule(0.0, 1.0, 0.5 - 1e-9, 1.0) > six_rule(0.0, 1.0, 0.5 - 1e-9, 0.0)


def test_simple_strategies():
    assert none(1.0, 2.0, 0.7, 0.3) == 1.0
    assert prediction(1.0, 2.0, 0.7, 0.3) == 2.0
    assert linear(1.0, 3.0, 0.25, 0.9) == 1.5

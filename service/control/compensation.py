"""The compensation strategies: the command for an update instant inside the SDC period.

Every strategy has the signature f(u_k, u_k1, s, v) -> float with s = t*/h in [0, 1] and
v = min(|dX_B| / v_max, 1). The six-rule method is the paper's Tsukamoto inference
(eq. 10-44; docs/control.md, section 8); the others are the methods it is compared with.
"""
from __future__ import annotations

from operator import mul
from typing import Callable

Strategy = Callable[[float, float, float, float], float]


def memberships(s: float, v: float) -> tuple[float, float, float, float, float, float]:
    """(h_up, h_prev, h_mid_after, h_mid_before, h_big, h_small)."""
    h_mid_after = 2.0 * (1.0 - s) if s >= 0.5 else 0.0
    h_mid_before = 2.0 * s if s <= 0.5 else 0.0
    return s, 1.0 - s, h_mid_after, h_mid_before, v, 1.0 - v


def rule_weights(s: float, v: float) -> tuple[float, float, float, float, float, float]:
    """Degrees of match w1..w6 of the six rules (product for AND)."""
    h_up, h_prev, mid_after, mid_before, big, small = memberships(s, v)
    return h_up, h_prev, mid_after * big, mid_after * small, mid_before * big, mid_before * small


def _six_consequents(a: float, b: float, w: tuple[float, ...]) -> tuple[float, ...]:
    """u1..u6: the inverses of the right-angled output memberships built on a and b."""
    w1, w2, w3, w4, w5, w6 = w
    du = abs(b - a)
    if a < b:
        return (a + w1 * du, a - (w2 - 1) * du, a + du / 2 + w3 * du / 2,
                a + w4 * du, a - (w5 - 1) * du, a - (w6 - 1) * du / 2)
    return (b - (w1 - 1) * du, b + w2 * du, b - (w3 - 1) * du / 2,
            b - (w4 - 1) * du, b + w5 * du, b + du / 2 + w6 * du / 2)


def _tsukamoto(weights: tuple[float, ...], outputs: tuple[float, ...], a: float) -> float:
    total = sum(weights)
    if total <= 0.0:
        return a
    return sum(map(mul, weights, outputs)) / total  # the products added in order, as a loop would


def six_rule(u_k: float, u_k1: float, s: float, v: float) -> float:
    if u_k == u_k1:
        return u_k
    w = rule_weights(s, v)
    return _tsukamoto(w, _six_consequents(u_k, u_k1, w), u_k)


def four_rule(u_k: float, u_k1: float, s: float, v: float) -> float:
    """The earlier fuzzy method: rules 1, 2 and the two 'intermediate' rules without the
    speed input, each with a 'similar to' output set (refs. 27-28, reconstructed)."""
    if u_k == u_k1:
        return u_k
    h_up, h_prev, mid_after, mid_before, _, _ = memberships(s, v)
    # the output sets of six-rule rules 4 and 5, fired without the speed antecedent
    w = (h_up, h_prev, 0.0, mid_after, mid_before, 0.0)
    return _tsukamoto(w, _six_consequents(u_k, u_k1, w), u_k)


def linear(u_k: float, u_k1: float, s: float, v: float) -> float:
    return u_k + s * (u_k1 - u_k)


def prediction(u_k: float, u_k1: float, s: float, v: float) -> float:
    return u_k1


def none(u_k: float, u_k1: float, s: float, v: float) -> float:
    return u_k


BLENDS: dict[str, Strategy] = {
    "none": none,
    "prediction": prediction,
    "linear": linear,
    "four_rule": four_rule,
    "six_rule": six_rule,
}

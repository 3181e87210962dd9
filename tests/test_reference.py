"""The vibration-free target: closed form against a numerical integration."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ptdamp.service.control.reference import ReferenceModel


def test_closed_form_matches_integration_over_demand_changes():
    k_b, f = 150.0, 1.0
    w = 2 * math.pi * f
    ref = ReferenceModel(k_b, f)
    ref.reset(0.0, -3.0)
    demands = [(0.0, -3.0), (0.5, 3.0), (0.8, 1.0), (1.7, 2.0)]
    y = np.array([-3.0 / k_b, 0.0])
    for (t0, force), (t1, _) in zip(demands, demands[1:] + [(3.0, None)]):
        ref.demand(t0, force)
        sol = solve_ivp(lambda t, s: [s[1], w * w * (force / k_b - s[0]) - 2 * w * s[1]], (t0, t1), y,
                        rtol=1e-11, atol=1e-14, dense_output=True)
        for t in np.linspace(t0, t1, 7):
            assert ref.at(t) == pytest.approx(sol.sol(t)[0], abs=1e-10)
        y = sol.y[:, -1]


def test_step_has_no_overshoot():
    ref = ReferenceModel(150.0, 1.0)
    ref.reset(0.0, -3.0)
    ref.demand(0.0, 3.0)
    r = np.array([ref.at(t) for t in np.linspace(0, 5, 2001)])
    assert np.all(np.diff(r) >= -1e-15)
    assert r.max() <= 3.0 / 150.0 + 1e-15
    assert r[-1] == pytest.approx(0.02, rel=1e-4)


def test_at_does_not_change_the_state():
    ref = ReferenceModel(150.0, 1.0)
    ref.reset(0.0, 0.0)
    ref.demand(0.0, 3.0)
    first = ref.at(0.3)
    ref.at(2.0)
    assert ref.at(0.3) == first

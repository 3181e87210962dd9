"""The switched plant: steppers against an event-located reference integration."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ptdamp.service.control.model import (XB, XE, XG, EulerModel, ExactStepper, backlash_offset, derivative, equilibrium,
                                   input_matrix, modes, region, system_matrix)


def reference_trajectory(p, x0, u, t_end, t_eval):
    """Piecewise-linear integration with the backlash boundaries found as events."""
    b = input_matrix(p)
    t0, x = 0.0, x0.copy()
    out = np.empty((len(t_eval), 6))
    crossings = 0
    while t0 < t_end - 1e-12:
        reg = region(x[XE] - x[XG], p.delta)
        # on a boundary, take the side the motion goes to
        if reg != 0 and abs(abs(x[XE] - x[XG]) - p.delta) < 1e-15:
            reg = 0
        a = system_matrix(p, int(reg != 0))
        w = np.array([u, backlash_offset(p, reg)])
        events = []
        for edge in (p.delta, -p.delta):
            ev = (lambda t, y, e=edge: y[XE] - y[XG] - e)
            ev.terminal = True
            events.append(ev)
        sol = solve_ivp(lambda t, y: a @ y + b @ w, (t0, t_end), x, method="DOP853", rtol=1e-11, atol=1e-14,
                        events=events, dense_output=True)
        t1 = sol.t[-1]
        sel = (t_eval >= t0) & (t_eval <= t1)
        out[sel] = sol.sol(t_eval[sel]).T
        x = sol.y[:, -1]
        if sol.status == 1:
            crossings += 1
            # nudge across the boundary in the direction of motion
            x = x + 1e-12 * (a @ x + b @ w)
        t0 = t1
    return out, crossings


@pytest.fixture(scope="module")
def tip_in(plant):
    x0 = equilibrium(plant, -3.0)
    t_eval = np.arange(0, 0.3001, 1e-3)
    ref, crossings = reference_trajectory(plant, x0, 3.0, 0.3, t_eval)
    return x0, t_eval, ref, crossings


def test_exact_stepper_matches_event_located_integration(plant, tip_in):
    x0, t_eval, ref, crossings = tip_in
    assert crossings >= 2  # the gear really crossed the dead zone
    st = ExactStepper(plant, 1e-4)
    x = x0.copy()
    got = [x]
    for _ in t_eval[1:]:
        x = st.advance(x, 3.0, 10)
        got.append(x)
    got = np.array(got)
    d_ref, d_got = ref[:, XE] - ref[:, XG], got[:, XE] - got[:, XG]
    # the switch is located to the 0.1 ms grid: position errors stay far below a backlash width
    assert np.max(np.abs(got[:, XB] - ref[:, XB])) / np.ptp(ref[:, XB]) < 2e-3
    assert np.max(np.abs(d_got - d_ref)) < 0.1 * plant.delta


def test_jumps_switch_on_the_same_grid_points_as_single_fine_steps(plant, tip_in):
    x0 = tip_in[0]
    coarse, fine = ExactStepper(plant, 1e-4, max_jump=10), ExactStepper(plant, 1e-4, max_jump=1)
    xc, xf = x0.copy(), x0.copy()
    for _ in range(300):
        xc, xf = coarse.advance(xc, 3.0, 10), fine.advance(xf, 3.0, 10)
    assert np.allclose(xc, xf, rtol=1e-9, atol=1e-12)


def test_equilibrium_is_a_fixed_point(plant):
    for force in (-3.0, 0.5, 3.0):
        x = equilibrium(plant, force)
        assert np.allclose(derivative(plant, x, force), 0.0, atol=1e-9)
        assert x[XB] == pytest.approx(force / plant.K_B)


def test_euler_model_converges_to_exact_in_one_region(plant):
    x0 = equilibrium(plant, 3.0)
    exact = ExactStepper(plant, 1e-4).advance(x0, 4.0, 300)  # 30 ms, stays engaged
    errs = [abs(EulerModel(plant, dt).run(x0, 4.0, int(round(0.03 / dt)))[XE] - exact[XE]) for dt in (1e-3, 1e-4, 1e-5)]
    assert errs[0] / errs[1] > 5 and errs[1] / errs[2] > 5  # first order
    assert errs[2] < 1e-2 * abs(exact[XE] - x0[XE])


@pytest.mark.parametrize("seed", range(6))
def test_euler_model_batched_is_the_papers_step_by_step_recursion(plant, seed):
    """eq. 8-9 step by step, each step in the region of the state it starts from, written from
    the derivative (which takes the region of the state it is given): the batched run gives the
    same states to rounding over horizons across the backlash (a tip-in from one flank to the
    other) and longer than one batch, and it crosses where the recursion does."""
    rng = np.random.default_rng(seed)
    dt = 1e-3
    model = EulerModel(plant, dt)
    crossed = 0
    for _ in range(20):
        x0 = equilibrium(plant, float(rng.uniform(-4, 4)))
        u, n = float(rng.uniform(-6, 6)), int(rng.integers(1, 150))
        x = x0.copy()
        for _ in range(n):
            x = x + dt * derivative(plant, x, u)
        got = model.run(x0, u, n)
        assert region(got[XE] - got[XG], plant.delta) == region(x[XE] - x[XG], plant.delta)
        np.testing.assert_allclose(got, x, rtol=1e-9, atol=1e-12)
        crossed += region(x[XE] - x[XG], plant.delta) != region(x0[XE] - x0[XG], plant.delta)
    assert crossed >= 3


def test_modes_are_those_of_parameters_md(plant):
    engaged = modes(plant, 1)
    assert [round(f, 2) for f, _ in engaged] == [0.84, 4.0, 39.29]
    assert engaged[1][1] == pytest.approx(0.073, abs=1e-3)
    assert [round(f, 2) for f, _ in modes(plant, 0) if f > 0.5] == [0.92, 6.34]


def test_scaled_rejects_unknown_names(plant):
    assert plant.scaled(M_B=1.2).M_B == pytest.approx(4.8)
    with pytest.raises(KeyError):
        plant.scaled(mass=2)

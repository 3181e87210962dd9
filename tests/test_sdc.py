"""The sampled-data H2 design against independent computations."""
import control
import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from ptdamp.service.control.model import OUTPUT, input_matrix, noise_matrix, system_matrix, zoh
from ptdamp.service.control.sdc import (H2Weights, NoiseModel, SDCState, cost_integrals, design, kalman_gain, lqr_gain,
                                 noise_integral, performance_output)


@pytest.fixture(scope="module")
def mats(plant):
    a = system_matrix(plant, 1)
    b = input_matrix(plant)[:, :1]
    cz, dz = performance_output(H2Weights())
    return a, b, cz, dz, noise_matrix(plant)


def _rel(x, ref):
    return np.linalg.norm(x - ref) / np.linalg.norm(ref)


@pytest.mark.parametrize("h", [0.03, 0.04])
def test_cost_integrals_match_quadrature(mats, h):
    a, b, cz, dz, _ = mats
    n = a.shape[0]

    def gamma(s):  # int_0^s exp(A t) dt B, from its own exponential
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n], aug[:n, n:] = a, b
        return expm(aug * s)[:n, n:]

    def integrand(s):
        phi = expm(a * s)
        zx, zu = cz @ phi, cz @ gamma(s) + dz  # z(s) = zx x0 + zu u
        return np.block([[zx.T @ zx, zx.T @ zu], [zu.T @ zx, zu.T @ zu]])

    brute, _ = quad_vec(integrand, 0.0, h, epsabs=0, epsrel=1e-11)
    q_d, n_d, r_d = cost_integrals(a, b, cz, dz, h)
    assert _rel(q_d, brute[:n, :n]) <= 1e-6
    assert _rel(n_d, brute[:n, n:]) <= 1e-6
    assert _rel(r_d, brute[n:, n:]) <= 1e-6


@pytest.mark.parametrize("h", [0.001, 0.03, 0.04])
def test_noise_integral_matches_quadrature(mats, h):
    a, _, _, _, g = mats
    w = np.diag([1.0, 2.0])
    brute, _ = quad_vec(lambda s: expm(a * s) @ g @ w @ g.T @ expm(a.T * s), 0.0, h, epsabs=0, epsrel=1e-11)
    assert _rel(noise_integral(a, g, w, h), brute) <= 1e-6


def test_zoh_input_matrix_is_the_integral_of_the_exponential(mats):
    a, b, *_ = mats
    h = 0.03
    brute, _ = quad_vec(lambda s: expm(a * s) @ b, 0.0, h, epsabs=0, epsrel=1e-11)
    a_d, b_d = zoh(a, b, h)
    assert _rel(a_d, expm(a * h)) <= 1e-12
    assert _rel(b_d, brute) <= 1e-6


def test_state_feedback_gain_tends_to_continuous_lqr(mats):
    a, b, cz, dz, _ = mats
    k_c, _, _ = control.lqr(a, b, cz.T @ cz, dz.T @ dz)
    errors = []
    for h in (1e-2, 1e-3, 1e-4):
        a_d, b_d = zoh(a, b, h)
        errors.append(_rel(lqr_gain(a_d, b_d, *cost_integrals(a, b, cz, dz, h)), np.asarray(k_c)))
    assert errors[-1] < 5e-3
    assert errors[0] > errors[1] > errors[2]
    assert errors[1] / errors[2] > 5  # first order in h


def test_estimator_gain_tends_to_continuous_lqe(mats):
    """With sampled noise variance V_c / h, the current-estimator gain M / h tends to L_c."""
    a, b, _, _, g = mats
    w, v_c = np.eye(2), 1e-12
    l_c, _, _ = control.lqe(a, g, OUTPUT, w, np.array([[v_c]]))
    errors = []
    for h in (1e-3, 1e-4, 1e-5):
        a_d, _ = zoh(a, b, h)
        m = kalman_gain(a_d, OUTPUT, noise_integral(a, g, w, h), np.array([[v_c / h]]))
        errors.append(_rel(m / h, np.asarray(l_c)))
    assert errors[-1] < 1e-2
    assert errors[0] > errors[1] > errors[2]


@pytest.mark.parametrize("h", [0.03, 0.04])
def test_sampled_closed_loop_is_stable(plant, h):
    d = design(plant, H2Weights(), NoiseModel(), h)
    assert max(abs(np.linalg.eigvals(d.closed_loop()))) < 0.95
    # the separation principle: the loop's poles are those of state feedback and estimator
    both = np.concatenate([d.state_feedback_poles(), d.estimator_poles()])
    assert np.allclose(np.sort_complex(np.linalg.eigvals(d.closed_loop())), np.sort_complex(both), atol=1e-8)


def test_sdc_beats_a_discretised_continuous_design_at_30ms(plant, mats):
    """docs/control.md, 3.4: at the design h the SDC damps the plant clearly better than a continuous
    LQG put through Tustin, which at 30 ms does not even stabilise the sampled plant."""
    a, b, cz, dz, g = mats
    h = 0.03
    k_c, _, _ = control.lqr(a, b, cz.T @ cz, dz.T @ dz)
    l_c, _, _ = control.lqe(a, g, OUTPUT, np.eye(2), np.array([[1e-9 * h]]))
    k_c, l_c = np.asarray(k_c), np.asarray(l_c)
    cont = control.ss(a - b @ k_c - l_c @ OUTPUT, l_c, -k_c, 0)
    kd = control.c2d(cont, h, "tustin")
    a_d, b_d = zoh(a, b, h)
    loop = np.block([[a_d + b_d @ kd.D @ OUTPUT, b_d @ kd.C], [kd.B @ OUTPUT, kd.A]])
    rho_tustin = max(abs(np.linalg.eigvals(loop)))
    rho_sdc = max(abs(np.linalg.eigvals(design(plant, H2Weights(), NoiseModel(), h).closed_loop())))
    assert rho_sdc < 0.92 and rho_tustin > rho_sdc + 0.05


def test_sdc_state_form_equals_the_current_estimator_recursion(plant):
    """(A_c, B_c, C_c, D_c) against an independent LQG loop over random error sequences."""
    d = design(plant, H2Weights(), NoiseModel(), 0.03)
    sdc = SDCState(d)
    rng = np.random.default_rng(1)
    x_pred = np.zeros(6)
    for e in rng.normal(0, 1e-3, 200):
        x_filt = x_pred + d.m[:, 0] * (e - x_pred[0])
        u_ref = float(-d.k[0] @ x_filt)
        x_pred = d.a_d @ x_filt + d.b_d[:, 0] * u_ref
        assert sdc.step(e) == pytest.approx(u_ref, rel=1e-9, abs=1e-9)
    # peek is the next step without committing it
    before = sdc.x.copy()
    assert sdc.peek(2e-3) == pytest.approx(SDCState.step(sdc, 2e-3), rel=1e-12)
    assert not np.array_equal(before, sdc.x)

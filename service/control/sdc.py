"""Sampled-data H2 controller (SDC): designed on the continuous engaged plant, exactly.

Under a zero-order hold and an ideal sampler of period h, the continuous H2 problem is
an exact discrete LQG problem; its data are integrals of the matrix exponential over one
period, each one block of a single larger exponential (Van Loan). Nothing here is a
Tustin or Euler approximation of a continuous controller.

The controller uses the *current* estimate (the measurement at t_k enters u(k)), so it
has a direct feedthrough D_c: that is why u(k+1) is unknown at t_k and must be predicted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from .model import OUTPUT, VB, XB, N_STATES, PlantParams, hz_zeta, input_matrix, noise_matrix, system_matrix, zoh


@dataclass(frozen=True)
class H2Weights:
    """Weights of the performance output z = [sqrt(q_xb) (X_B - r), sqrt(q_vb) dX_B, sqrt(r_u) u]."""

    q_xb: float = 1e7
    q_vb: float = 1e4
    r_u: float = 1.0


@dataclass(frozen=True)
class NoiseModel:
    """Force-noise intensities (N^2 s) on body and engine, and the encoder variance (m^2)."""

    body_force: float = 1.0
    engine_force: float = 1.0
    encoder: float = 1e-9

    @property
    def intensity(self) -> np.ndarray:
        return np.diag([self.body_force, self.engine_force])


def performance_output(weights: H2Weights) -> tuple[np.ndarray, np.ndarray]:
    """(C_z, D_z) with z = C_z x + D_z u."""
    cz = np.zeros((3, N_STATES))
    cz[0, XB] = np.sqrt(weights.q_xb)
    cz[1, VB] = np.sqrt(weights.q_vb)
    dz = np.array([[0.0], [0.0], [np.sqrt(weights.r_u)]])
    return cz, dz


def cost_integrals(a: np.ndarray, b: np.ndarray, cz: np.ndarray, dz: np.ndarray, h: float):
    """Q_d, N_d, R_d of int_0^h z'z dt with x(0) = x and u held (Van Loan).

    With the held input as extra states, A_aug = [[A, B], [0, 0]] and
    int_0^h exp(A_aug' s) M exp(A_aug s) ds, M = [C_z D_z]'[C_z D_z], is F22' F12 of
    expm([[-A_aug', M], [0, A_aug]] h).
    """
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    czd = np.hstack([cz, dz])
    big = np.zeros((2 * (n + m), 2 * (n + m)))
    big[: n + m, : n + m] = -aug.T
    big[: n + m, n + m :] = czd.T @ czd
    big[n + m :, n + m :] = aug
    e = expm(big * h)
    total = e[n + m :, n + m :].T @ e[: n + m, n + m :]
    total = 0.5 * (total + total.T)
    return total[:n, :n], total[:n, n:], total[n:, n:]


def noise_integral(a: np.ndarray, g: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
    """W_d = int_0^h exp(A s) G W G' exp(A' s) ds (Van Loan): F22' F12 of expm([[-A, GWG'], [0, A']] h)."""
    n = a.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = -a
    big[:n, n:] = g @ w @ g.T
    big[n:, n:] = a.T
    e = expm(big * h)
    wd = e[n:, n:].T @ e[:n, n:]
    return 0.5 * (wd + wd.T)


@dataclass(frozen=True)
class SampledH2:
    """The design at one period: discrete plant, gains, and the controller in state-space form."""

    h: float
    a_d: np.ndarray
    b_d: np.ndarray
    k: np.ndarray  # state feedback, u = -K x_hat(k|k)
    m: np.ndarray  # current-estimator gain
    a_c: np.ndarray
    b_c: np.ndarray
    c_c: np.ndarray
    d_c: np.ndarray

    def state_feedback_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.a_d - self.b_d @ self.k)

    def estimator_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.a_d - self.a_d @ self.m @ OUTPUT)

    def closed_loop(self) -> np.ndarray:
        """The sampled loop of the discrete plant (A_d, B_d, C) with (A_c, B_c, C_c, D_c)."""
        c = OUTPUT
        top = np.hstack([self.a_d + self.b_d @ self.d_c @ c, self.b_d @ self.c_c])
        bottom = np.hstack([self.b_c @ c, self.a_c])
        return np.vstack([top, bottom])

    def continuous_equivalent(self, poles: np.ndarray) -> list[tuple[float, float, float]]:
        """Discrete poles z as (Hz, damping ratio) of s = log(z)/h, and |z|; slowest first."""
        return sorted((*hz_zeta(complex(np.log(complex(z)) / self.h)), float(abs(z))) for z in poles if abs(z) > 0)


def lqr_gain(a_d, b_d, q_d, n_d, r_d) -> np.ndarray:
    p = solve_discrete_are(a_d, b_d, q_d, r_d, s=n_d)
    return np.linalg.solve(r_d + b_d.T @ p @ b_d, b_d.T @ p @ a_d + n_d.T)


def kalman_gain(a_d, c, w_d, v) -> np.ndarray:
    """Current-estimator gain M = P C' (C P C' + V)^-1, P the a-priori steady covariance."""
    p = solve_discrete_are(a_d.T, c.T, w_d, np.atleast_2d(v))
    return p @ c.T @ np.linalg.inv(c @ p @ c.T + v)


def held_input_gain(p: PlantParams, weights: H2Weights, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_d, B_d, K): the H2-optimal state feedback of the engaged plant for an input held h.

    The SDC uses it at its own period; timing-aware compensation at the hold a command will
    actually get (timing_aware.py), so both come from one derivation.
    """
    a = system_matrix(p, 1)
    b = input_matrix(p)[:, :1]
    a_d, b_d = zoh(a, b, h)
    cz, dz = performance_output(weights)
    q_d, n_d, r_d = cost_integrals(a, b, cz, dz, h)
    return a_d, b_d, lqr_gain(a_d, b_d, q_d, n_d, r_d)


def design(p: PlantParams, weights: H2Weights, noise: NoiseModel, h: float) -> SampledH2:
    a_d, b_d, k = held_input_gain(p, weights, h)
    a = system_matrix(p, 1)
    w_d = noise_integral(a, noise_matrix(p), noise.intensity, h)
    m = kalman_gain(a_d, OUTPUT, w_d, np.array([[noise.encoder]]))
    # x_c(k) = x_hat(k|k-1); x_hat(k|k) = x_c + M (e - C x_c); u = -K x_hat(k|k)
    i_mc = np.eye(N_STATES) - m @ OUTPUT
    c_c = -k @ i_mc
    d_c = -k @ m
    a_c = (a_d - b_d @ k) @ i_mc
    b_c = (a_d - b_d @ k) @ m
    return SampledH2(h, a_d, b_d, k, m, a_c, b_c, c_c, d_c)


class SDCState:
    """The running controller: x_c(k+1) = A_c x_c + B_c e, u_fb(k) = C_c x_c + D_c e.

    `peek` gives the feedback the SDC will issue one step ahead from a predicted error,
    without committing it: that is u(k+1) of the scheme.
    """

    def __init__(self, d: SampledH2):
        self.d = d
        self._c = d.c_c[0]
        self._d = float(d.d_c[0, 0])
        self._bc = d.b_c[:, 0]
        self.x = np.zeros(N_STATES)

    def reset(self) -> None:
        self.x = np.zeros(N_STATES)

    def step(self, e: float) -> float:
        u = float(self._c.dot(self.x)) + self._d * e
        self.x = self.d.a_c.dot(self.x) + self._bc * e
        return u

    def peek(self, e_next: float) -> float:
        """Feedback at the next step, after `step` has been called for this one."""
        return float(self._c.dot(self.x)) + self._d * e_next


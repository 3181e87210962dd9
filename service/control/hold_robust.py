"""The held-input gain for a hold that is not known exactly: minimum expected H2 cost.

sdc.held_input_gain gives the gain for an input held for exactly h. Timing-aware compensation
knows the hold only as well as the crank trigger predicts it: with random intervals the
prediction is off by about 10 ms rms (README, "Results"), and the gain for the predicted hold is
then applied to a hold up to three times longer or shorter. A stiff gain can go unstable on
that (the first tuned timing_aware diverged in 3 % of its runs, always with random intervals).

With the hold h_i taken with probability w_i, the cost of one interval from x with u held is
[x; u]' M_i [x; u] (Van Loan, sdc.cost_integrals) and it ends in T_i [x; u] = Phi_i x + Gamma_i u.
The expected cost-to-go is x' S x, and with G = sum_i w_i (M_i + T_i' S T_i),

    u = -K x,  K = G_uu^-1 G_ux,  S = G_xx - G_xu K.

For one hold this is the DARE of sdc.lqr_gain; for several it is a Riccati equation with
random coefficients, which no library solves. Policy iteration (Kleinman's) does, from a gain
that holds the loop: evaluate the gain's expected cost exactly (a linear equation), take the gain
that is best against it, repeat. tests/test_hold_robust.py checks it against the DARE, against
value iteration of the equation above, and against a Monte Carlo run of the random-hold system.
"""
from __future__ import annotations

import math

import numpy as np

from .model import PlantParams, input_matrix, system_matrix, zoh
from .sdc import H2Weights, cost_integrals, performance_output

TOLERANCE = 1e-10  # relative change of K at which the iteration has converged
MAX_ITERATIONS = 50  # policy iteration converges in a handful


class NotStabilisable(ArithmeticError):
    """The iteration diverges: no linear gain holds the loop over this spread of holds."""


def held_intervals(p: PlantParams, weights: H2Weights, holds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, T) for each hold, stacked: M[i] the cost of the interval in [x; u], T[i] = [Phi_i Gamma_i]."""
    a = system_matrix(p, 1)
    b = input_matrix(p)[:, :1]
    cz, dz = performance_output(weights)
    ms, ts = [], []
    for h in holds:
        a_d, b_d = zoh(a, b, h)
        q_d, n_d, r_d = cost_integrals(a, b, cz, dz, h)
        ms.append(np.block([[q_d, n_d], [n_d.T, r_d]]))
        ts.append(np.hstack([a_d, b_d]))
    return np.array(ms), np.array(ts)


def evaluate(ms: np.ndarray, ts: np.ndarray, w: np.ndarray, k: np.ndarray, check: bool = True) -> np.ndarray:
    """S of the gain K: the expected cost-to-go x' S x of u = -K x over the random holds, from
    S = sum_i w_i (L' M_i L + A_i' S A_i), L = [I; -K], A_i = T_i L (a linear equation in S).
    Raises NotStabilisable if K does not hold the loop in the mean square (`check`)."""
    n = ts.shape[1]
    lk = np.vstack([np.eye(n), -k])
    a = ts @ lk  # the closed loop over each hold
    q = np.tensordot(w, lk.T @ ms @ lk, 1)
    step = np.einsum("i,iaj,ibk->jkab", w, a, a).reshape(n * n, n * n)  # vec(S) -> vec(sum w A' S A)
    if check and max(abs(np.linalg.eigvals(step))) >= 1.0:
        raise NotStabilisable("no gain found holds the loop in the mean square over this spread of holds")
    s = np.linalg.solve(np.eye(n * n) - step, q.reshape(-1)).reshape(n, n)
    return 0.5 * (s + s.T)


def robust_gain(ms: np.ndarray, ts: np.ndarray, w: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, S) for holds taken with probabilities `w` (intervals from held_intervals), by policy
    iteration from `start` (the exact hold's gain, or a nearer spread's): each step evaluates
    the gain exactly and takes the one that is best against that cost. From a gain that holds
    the loop every later one does (Kleinman), so only the first is checked. A start that does
    not (a very stiff exact-hold gain over a wide spread) gives way to no feedback at all,
    which holds it wherever the plant is stable: each Phi_i = exp(A h_i) then shrinks the same
    Lyapunov function."""
    n = ts.shape[1]
    keep = w > 1e-9 * w.max()
    ms, ts, w = ms[keep], ts[keep], w[keep] / w[keep].sum()
    m_mean = np.tensordot(w, ms, 1)
    try:
        s = evaluate(ms, ts, w, start)
        k = start
    except NotStabilisable:
        k = np.zeros_like(start)
        s = evaluate(ms, ts, w, k)
    for step in range(MAX_ITERATIONS):
        if step:
            s = evaluate(ms, ts, w, k, check=False)
        g = m_mean + np.tensordot(w, ts.transpose(0, 2, 1) @ s @ ts, 1)
        new = np.linalg.solve(g[n:, n:], g[n:, :n])
        if np.max(np.abs(new - k)) <= TOLERANCE * np.max(np.abs(new)):
            return new, s
        k = new
    raise NotStabilisable(f"the gain did not converge in {MAX_ITERATIONS} steps")


def hold_distribution(holds: np.ndarray, mean: float, spread: float) -> np.ndarray:
    """A normal distribution of the hold, N(mean, spread^2), as probabilities of the grid points:
    each point takes the mass between the midpoints to its neighbours, the end points the tails."""
    edges = np.concatenate([[-np.inf], 0.5 * (holds[1:] + holds[:-1]), [np.inf]])
    cdf = np.array([0.5 * (1.0 + math.erf((e - mean) / (spread * math.sqrt(2.0)))) for e in edges])
    return np.diff(cdf)

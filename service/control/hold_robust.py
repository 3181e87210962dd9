"""The held-input gain for a hold that is not known exactly: minimum expected H2 cost.

sdc.held_input_gain gives the gain for an input held for exactly h. Timing-aware compensation
knows the hold only as well as the crank trigger predicts it: with random intervals the
prediction is off by about 10 ms rms (docs/results.md, "The offline study"), and the gain for the predicted hold is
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
from scipy.special import ndtr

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


# Every function below takes a batch: w (..., N) and K (..., 1, n), with M (..., N, n+1, n+1) and
# T (..., N, n, n+1) shared or batched alike, so that a table's row of holds is one solve.

def _with_gain(k: np.ndarray) -> np.ndarray:
    """L = [I; -K]: [x; u] = L x under u = -K x."""
    n = k.shape[-1]
    return np.concatenate([np.broadcast_to(np.eye(n), k.shape[:-2] + (n, n)), -k], axis=-2)


def _step(ts: np.ndarray, w: np.ndarray, lk: np.ndarray) -> np.ndarray:
    """The linear map vec(S) -> vec(sum_i w_i A_i' S A_i) of the closed loop A_i = T_i L. Its
    entry [(j, k), (a, b)] is sum_i w_i A_i[a, j] A_i[b, k]: one matrix product over the holds."""
    n = ts.shape[-2]
    a = (ts @ lk[..., None, :, :]).reshape(w.shape + (n * n,))  # [..., i, (a, j)]
    step = (np.swapaxes(a, -1, -2) * w[..., None, :]) @ a  # [..., (a, j), (b, k)]
    step = step.reshape(step.shape[:-2] + (n,) * 4).transpose(*range(step.ndim - 2), -3, -1, -4, -2)
    return step.reshape(step.shape[:-4] + (n * n, n * n))


def _stacked(t: np.ndarray) -> np.ndarray:
    """[..., i, a, b] -> [..., (i, a), b]: a sum over the holds becomes one matrix product."""
    return t.reshape(t.shape[:-3] + (t.shape[-3] * t.shape[-2], t.shape[-1]))


def _on_symmetric(step: np.ndarray) -> np.ndarray:
    """The map on the symmetric matrices alone, in the coordinates of their upper triangle:
    n(n+1)/2, 21 for 36 here. Its largest eigenvalue has a positive semi-definite eigenvector
    (the map keeps that cone), so nothing of the radius is lost."""
    n = math.isqrt(step.shape[-1])
    rows, cols = np.triu_indices(n)
    duplicate = np.zeros((n * n, len(rows)))
    duplicate[rows * n + cols, np.arange(len(rows))] = 1.0
    duplicate[cols * n + rows, np.arange(len(rows))] = 1.0
    return step[..., rows * n + cols, :] @ duplicate


def _radius(step: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.eigvals(_on_symmetric(step))).max(axis=-1)


def _shrinks_faster_than(step: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """radius < bound, without an eigenvalue problem: for a map L that keeps the positive
    semi-definite cone, the radius of L / b is below 1 exactly when X - L(X) / b = I has a
    positive definite solution (then X = sum_k (L / b)^k (I); and a positive definite X with
    L(X) = b (X - I) < b X bounds the radius below b). One linear solve and one 6x6 symmetric
    eigenvalue problem per gain, a fraction of the cost of the 21x21 non-symmetric one."""
    n = math.isqrt(step.shape[-1])
    reduced = _on_symmetric(step) / np.asarray(bound)[..., None, None]
    rows, cols = np.triu_indices(n)
    identity = (rows == cols).astype(float)
    x = np.linalg.solve(np.eye(len(rows)) - reduced, np.broadcast_to(identity, reduced.shape[:-1])[..., None])[..., 0]
    big = np.zeros(x.shape[:-1] + (n, n))
    big[..., rows, cols] = x
    big[..., cols, rows] = x
    return np.linalg.eigvalsh(big)[..., 0] > 0.0


def mean_square_radius(ts: np.ndarray, w: np.ndarray, k: np.ndarray) -> np.ndarray:
    """How much the mean square of the state shrinks per interval (at least) under u = -K x over
    the random holds: below 1, the gain holds the loop in the mean square."""
    return _radius(_step(ts, w, _with_gain(k)))


def _cost_to_go(q: np.ndarray, step: np.ndarray) -> np.ndarray:
    n = q.shape[-1]
    s = np.linalg.solve(np.eye(n * n) - step, q.reshape(q.shape[:-2] + (n * n, 1))).reshape(q.shape)
    return 0.5 * (s + np.swapaxes(s, -1, -2))


def _loop(m_mean: np.ndarray, ts: np.ndarray, w: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Q, step) of u = -K x: the expected cost of one interval x' Q x, Q = L' (sum_i w_i M_i) L,
    and the map of _step."""
    lk = _with_gain(k)
    return np.swapaxes(lk, -1, -2) @ m_mean @ lk, _step(ts, w, lk)


def evaluate(ms: np.ndarray, ts: np.ndarray, w: np.ndarray, k: np.ndarray, check: bool = True) -> np.ndarray:
    """S of the gain K: the expected cost-to-go x' S x of u = -K x over the random holds, from
    S = sum_i w_i (L' M_i L + A_i' S A_i), L = [I; -K], A_i = T_i L (a linear equation in S).
    Raises NotStabilisable if K does not hold the loop in the mean square (`check`)."""
    q, step = _loop(np.einsum("...i,...iab->...ab", w, ms), ts, w, k)
    if check and not np.all(_shrinks_faster_than(step, 1.0)):
        raise NotStabilisable("no gain found holds the loop in the mean square over this spread of holds")
    return _cost_to_go(q, step)


def robust_gain(ms: np.ndarray, ts: np.ndarray, w: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, S) for holds taken with probabilities `w` (intervals from held_intervals), by policy
    iteration from `start` (the exact hold's gain, or a nearer spread's): each step evaluates
    the gain exactly and takes the one that is best against that cost. From a gain that holds
    the loop every later one does (Kleinman), so only the first is checked. A start that does
    not (a very stiff exact-hold gain over a wide spread) gives way to no feedback at all,
    which holds it wherever the plant is stable: each Phi_i = exp(A h_i) then shrinks the same
    Lyapunov function."""
    n = ts.shape[-2]
    w = np.where(w > 1e-9 * w.max(axis=-1, keepdims=True), w, 0.0)
    w = w / w.sum(axis=-1, keepdims=True)
    m_mean = np.einsum("...i,...iab->...ab", w, ms)
    k = np.broadcast_to(start, w.shape[:-1] + start.shape[-2:])
    q, step = _loop(m_mean, ts, w, k)
    unstable = ~_shrinks_faster_than(step, 1.0)
    if np.any(unstable):
        k = np.where(unstable[..., None, None], 0.0, k)
        q, step = _loop(m_mean, ts, w, k)
        if not np.all(_shrinks_faster_than(step, 1.0)):
            raise NotStabilisable("no gain found holds the loop in the mean square over this spread of holds")
    for _ in range(MAX_ITERATIONS):
        s = _cost_to_go(q, step)
        st = (s[..., None, :, :] @ ts) * w[..., None, None]  # w_i S T_i
        g = m_mean + _stacked(ts).swapaxes(-1, -2) @ _stacked(st)  # sum_i T_i' (w_i S T_i)
        new = np.linalg.solve(g[..., n:, n:], g[..., n:, :n])
        if np.all(np.abs(new - k).max(axis=(-2, -1)) <= TOLERANCE * np.abs(new).max(axis=(-2, -1))):
            return new, s
        k = new
        q, step = _loop(m_mean, ts, w, k)
    raise NotStabilisable(f"the gain did not converge in {MAX_ITERATIONS} steps")


def stiffest_within(ts: np.ndarray, w: np.ndarray, stiff: np.ndarray, soft: np.ndarray, bound: np.ndarray,
                    halvings: int = 6) -> np.ndarray:
    """The gain nearest `stiff` on the segment from `stiff` to `soft` whose mean-square radius
    over the holds is below `bound`, by bisection to 2^-halvings of the segment, on the safe
    side (`soft` itself where no point nearer `stiff` meets it)."""
    def within(k):
        return _shrinks_faster_than(_step(ts, w, _with_gain(k)), bound)

    beta_lo = np.zeros(stiff.shape[:-2])  # beyond it, the gain is too stiff ...
    beta_hi = np.ones(stiff.shape[:-2])  # ... and here it is within the bound
    ok = within(stiff)
    if np.all(ok):
        return stiff
    for _ in range(halvings):
        mid = 0.5 * (beta_lo + beta_hi)
        good = within(stiff + mid[..., None, None] * (soft - stiff))
        beta_hi, beta_lo = np.where(good, mid, beta_hi), np.where(good, beta_lo, mid)
    beta = np.where(ok, 0.0, beta_hi)
    return stiff + beta[..., None, None] * (soft - stiff)


def run_lengths(missed: float, longest: int) -> np.ndarray:
    """Probabilities that a latched command is held for 1, 2, ... `longest` crank intervals when
    each later update is missed with probability `missed` (geometric, cut at `longest` and
    renormalised: a longer run is an outage, after which the actuator lets go)."""
    w = (1.0 - missed) * missed ** np.arange(longest)
    return w / w.sum()


def hold_distribution(holds: np.ndarray, mean: float, spread: float) -> np.ndarray:
    """A normal distribution of the hold, N(mean, spread^2), as probabilities of the grid points:
    each point takes the mass between the midpoints to its neighbours, the end points the tails."""
    edges = np.concatenate([[-np.inf], 0.5 * (holds[1:] + holds[:-1]), [np.inf]])
    return np.diff(ndtr((edges - mean) / spread))

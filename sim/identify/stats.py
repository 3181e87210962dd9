"""What a fit is worth, as an identification tool reports it: the simulation fit (never a
one-step-ahead one), the residuals' whiteness and their independence of the input, each
parameter's interval and their correlations, and the warnings of weak identifiability."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from ptdamp.service.control.model import OUTPUT, PlantParams, input_matrix, system_matrix

LAGS = 25
BAND_99 = 2.576  # the two-sided 99 % point of the normal distribution
Z_95 = 1.960
CORRELATED = 0.95


def fit_percent(y: np.ndarray, y_sim: np.ndarray) -> float:
    """100 (1 - ||y - y_sim|| / ||y - mean(y)||), over the finite samples."""
    m = np.isfinite(y) & np.isfinite(y_sim)
    e, d = y[m] - y_sim[m], y[m] - np.mean(y[m])
    return float(100.0 * (1.0 - np.linalg.norm(e) / np.linalg.norm(d)))


def noise_ceiling(y: np.ndarray, noise: float, resolution: float) -> float:
    """The fit % of a perfect model: the encoder's noise and counts are all that is left."""
    sigma = float(np.sqrt(noise ** 2 + resolution ** 2 / 12.0))
    return float(100.0 * (1.0 - sigma / np.nanstd(y)))


def _xcorr(a: np.ndarray, b: np.ndarray, lags: np.ndarray) -> np.ndarray:
    a, b = a - a.mean(), b - b.mean()
    n, scale = len(a), float(np.sqrt((a @ a) * (b @ b)))
    return np.array([(a[max(0, -k):n - max(0, k)] @ b[max(0, k):n - max(0, -k)]) / scale for k in lags])


@dataclass(frozen=True)
class Whiteness:
    lags: np.ndarray
    auto: np.ndarray  # residual autocorrelation at lags 1..LAGS
    cross_lags: np.ndarray
    cross: np.ndarray  # residual-input cross-correlation at -LAGS..LAGS
    band: float  # the 99 % band of a white residual: +- BAND_99 / sqrt(N)

    @property
    def auto_outside(self) -> int:
        return int(np.count_nonzero(np.abs(self.auto) > self.band))

    @property
    def cross_outside(self) -> int:
        return int(np.count_nonzero(np.abs(self.cross) > self.band))


def whiteness(residual: np.ndarray, force: np.ndarray) -> Whiteness:
    """On the longest stretch without a gap (a lag must span real samples)."""
    m = np.isfinite(residual)
    edges = np.flatnonzero(np.diff(m.astype(np.int8))) + 1
    spans = [(lo, hi) for lo, hi in zip(np.concatenate([[0], edges]), np.concatenate([edges, [len(m)]])) if m[lo]]
    lo, hi = max(spans, key=lambda s: s[1] - s[0])
    r, u = residual[lo:hi], force[lo:hi]
    lags, cross_lags = np.arange(1, LAGS + 1), np.arange(-LAGS, LAGS + 1)
    return Whiteness(lags, _xcorr(r, r, lags), cross_lags, _xcorr(r, u, cross_lags), BAND_99 / np.sqrt(len(r)))


@dataclass(frozen=True)
class Uncertainty:
    names: tuple[str, ...]
    values: np.ndarray  # the identified values
    low: np.ndarray  # 95 % interval
    high: np.ndarray
    correlation: np.ndarray
    condition: float  # of the Jacobian with unit columns
    sigma: float  # the residual's standard deviation (um)

    def pairs(self) -> list[tuple[str, str, float]]:
        """The parameter pairs with |rho| above CORRELATED."""
        n = len(self.names)
        return [(self.names[i], self.names[j], float(self.correlation[i, j]))
                for i in range(n) for j in range(i + 1, n) if abs(self.correlation[i, j]) > CORRELATED]


def uncertainty(plant: PlantParams, names: tuple[str, ...], jac: np.ndarray, residual: np.ndarray) -> Uncertainty:
    """Covariance s^2 (J^T J)^-1 of the log-parameters, J in um per unit of log: an interval is
    multiplicative, and stays positive."""
    dof = max(len(residual) - len(names), 1)
    s2 = float(residual @ residual) / dof
    cov = s2 * np.linalg.pinv(jac.T @ jac)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(sd, sd) if np.all(sd > 0) else np.full_like(cov, np.nan)
    values = np.array([getattr(plant, n) for n in names])
    cols = np.linalg.norm(jac, axis=0)
    condition = float(np.linalg.cond(jac / np.where(cols > 0, cols, 1.0)))
    return Uncertainty(names, values, values * np.exp(-Z_95 * sd), values * np.exp(Z_95 * sd), corr, condition,
                       float(np.sqrt(s2)))


def play_interval(profile: tuple[np.ndarray, np.ndarray], sigma_um: float, lag1: float) -> tuple[float, float]:
    """The gear play's 95 % interval from its cost profile (the rest held): where the cost stays
    within 3.84 s^2 of its least, as a likelihood ratio test draws it, s^2 inflated by
    (1 + rho) / (1 - rho) for a residual correlated sample to sample with lag-1 rho (an AR(1)
    residual has that many fewer independent samples). The play moves a switch by whole fine
    steps, so its cost is a staircase that a Jacobian does not see."""
    delta, cost = profile
    rho = min(max(lag1, 0.0), 0.99)
    inside = np.flatnonzero(cost <= cost.min() + Z_95 ** 2 * sigma_um ** 2 * (1 + rho) / (1 - rho))
    # the profile is known at its grid only: the interval reaches to the first points outside it
    return float(delta[max(inside.min() - 1, 0)]), float(delta[min(inside.max() + 1, len(delta) - 1)])


def play_interval_carried(profile_interval: tuple[float, float], play: float, u: "Uncertainty",
                          sensitivity: np.ndarray) -> tuple[float, float]:
    """The play's 95 % interval widened by the linear parameters' covariance carried through its
    optimum (var = s^T C s, s = d log(play) / d log(parameters)), around the estimate: the
    profile alone holds the rest fixed where the fit put them, and held the truth in 2 of 7
    plants (docs/identification.md, §6)."""
    sd = (np.log(u.high) - np.log(u.low)) / (2 * Z_95)
    cov = u.correlation * np.outer(sd, sd)
    var = float(sensitivity @ cov @ sensitivity) if np.all(np.isfinite(cov)) else 0.0
    lo, hi = profile_interval
    half = max(np.log(hi / play), np.log(play / lo), 0.0) / Z_95  # the profile's own, as a standard deviation
    spread = Z_95 * float(np.sqrt(var + half ** 2))
    return float(play * np.exp(-spread)), float(play * np.exp(spread))


def model_frf(p: PlantParams, freq: np.ndarray) -> np.ndarray:
    """The engaged plant's response from the engine force to the body position (m/N)."""
    a, b = system_matrix(p, 1), input_matrix(p)[:, :1]
    return np.array([(OUTPUT @ np.linalg.solve(2j * np.pi * f * np.eye(len(a)) - a, b))[0, 0] for f in freq])


def empirical_frf(force: np.ndarray, y: np.ndarray, rate: float, seconds: float = 4.0):
    """Welch's H1 estimate S_uy / S_uu and the coherence, on the longest stretch without a gap."""
    m = np.isfinite(y)
    edges = np.flatnonzero(np.diff(m.astype(np.int8))) + 1
    spans = [(lo, hi) for lo, hi in zip(np.concatenate([[0], edges]), np.concatenate([edges, [len(m)]])) if m[lo]]
    lo, hi = max(spans, key=lambda s: s[1] - s[0])
    u, yy = force[lo:hi] - np.mean(force[lo:hi]), y[lo:hi] - np.mean(y[lo:hi])
    nper = min(int(seconds * rate), len(u))
    f, suu = signal.welch(u, rate, nperseg=nper)
    _, suy = signal.csd(u, yy, rate, nperseg=nper)
    _, coh = signal.coherence(u, yy, rate, nperseg=nper)
    with np.errstate(divide="ignore", invalid="ignore"):
        return f, suy / suu, coh

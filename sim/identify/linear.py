"""The engaged drivetrain as a linear system, fitted on the stretches where the gear stays
pressed on one side (docs/identification.md, "Stages").

While the applied force keeps its sign the gear mesh stays closed, the plant is linear, and
the gear play only shifts the engine's position, which the body does not see. Each such window
gets its own initial state (and the encoder its offset), solved by linear least squares for
every trial of the parameters (variable projection): the fit then depends on neither the play
nor on how the last crossing of it went, and its cost has no local minima from the backlash.
From every start tried here it ended at the same point.
"""
from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from ptdamp.service.control.model import XB, PlantParams, input_matrix, system_matrix, zoh

from .experiment import DT


def force_per_interval(latch_at: np.ndarray, forces: np.ndarray, n: int, stride: int) -> np.ndarray:
    """The force in effect at the start of each encoder interval (before the first latch: forces[0])."""
    idx = np.searchsorted(latch_at, np.arange(n) * stride, side="right") - 1
    return forces[np.maximum(idx, 0)]


def simulate_engaged(p: PlantParams, latch_at: np.ndarray, forces: np.ndarray, n: int, stride: int) -> np.ndarray:
    """X_B on the encoder grid of the engaged plant from rest at zero, forces[k] from fine index
    latch_at[k]: one modal recursion per mode (scipy's lfilter), exact for latches between samples."""
    a, b = system_matrix(p, 1), input_matrix(p)[:, :1]
    gam_after = np.stack([zoh(a, b, m * DT)[1][:, 0] for m in range(stride + 1)])  # input response of m fine steps
    phi = zoh(a, b, stride * DT)[0]
    w = np.outer(force_per_interval(latch_at, forces, n, stride), gam_after[stride])
    k, m = latch_at // stride, latch_at % stride
    step = np.diff(forces, prepend=forces[0])
    inside = (m > 0) & (k < n)  # a latch between two samples: its force acts for the rest of the interval
    np.add.at(w, k[inside], gam_after[stride - m[inside]] * step[inside, None])
    lam, v = np.linalg.eig(phi)
    z = w @ np.linalg.inv(v).T
    out = np.zeros(n, dtype=complex)
    for q in range(len(lam)):
        out += v[XB, q] * lfilter([0.0, 1.0], [1.0, -lam[q]], z[:, q])
    return out.real, lam, v[XB, :]


def window_residuals(y: np.ndarray, y_model: np.ndarray, lam: np.ndarray, c: np.ndarray,
                     windows: list[tuple[int, int]]) -> list[np.ndarray]:
    """Each window's residual once its own free response and the encoder offset are fitted out."""
    keep = lam.imag >= 0  # one of each complex pair: its real and imaginary parts span both
    lam, c = lam[keep], c[keep]
    out = []
    for lo, hi in windows:
        modes = lam[None, :] ** np.arange(hi - lo)[:, None] * c[None, :]
        real = np.abs(lam.imag) < 1e-12
        basis = np.hstack([modes.real, modes.imag[:, ~real], np.ones((hi - lo, 1))])
        basis /= np.sqrt((basis ** 2).sum(axis=0))  # unit columns: the normal equations stay well conditioned
        r = y[lo:hi] - y_model[lo:hi]
        coef = np.linalg.lstsq(basis.T @ basis, basis.T @ r, rcond=1e-12)[0]
        out.append(r - basis @ coef)
    return out


def engaged_windows(side: np.ndarray, settle: int, shortest: int) -> list[tuple[int, int]]:
    """Sample ranges where `side` (-1, 0, 1 per sample) keeps one nonzero value, from `settle`
    samples after it took it."""
    edges = np.flatnonzero(np.diff(side)) + 1
    out = []
    for lo, hi in zip(np.concatenate([[0], edges]), np.concatenate([edges, [len(side)]])):
        if side[lo] != 0 and hi - lo - settle >= shortest:
            out.append((int(lo + settle), int(hi)))
    return out

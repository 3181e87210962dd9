"""The three-mass drivetrain with gear backlash as a switched linear system.

The plant is linear inside each backlash region, so every stepper here is built
from per-region matrices computed once: the exact stepper (matrix exponential,
input held) plays the true rig, the forward-Euler model is the predictor's own
(paper eq. 8-9), and the engaged matrices are what the SDC is designed on.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

# State indices: positions of body, gear, engine, then their velocities.
XB, XG, XE, VB, VG, VE = range(6)
N_STATES = 6

# Backlash regions of d = X_E - x_G: engaged negative, inside the dead zone, engaged positive.
REGIONS = (-1, 0, 1)


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters (SI units); defaults are the reconstructed rig of docs/parameters.md, "Plant"."""

    M_B: float = 4.0
    m_G: float = 0.5
    M_E: float = 1.0
    K_B: float = 150.0
    K_D: float = 708.2
    K_G: float = 2.0e4
    C_B: float = 40.0
    C_D: float = 0.5
    C_G: float = 2.0
    C_E: float = 1.0
    delta: float = 1.0e-3

    def scaled(self, **factors: float) -> "PlantParams":
        """A perturbed copy: each keyword multiplies the parameter of that name."""
        names = {f.name for f in fields(self)}
        unknown = set(factors) - names
        if unknown:
            raise KeyError(f"unknown plant parameter(s): {sorted(unknown)}")
        return replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})


def system_matrix(p: PlantParams, sw: int) -> np.ndarray:
    """A(Sw): the gear mesh spring and damper act only when sw == 1."""
    kg, cg = sw * p.K_G, sw * p.C_G
    a = np.zeros((N_STATES, N_STATES))
    a[XB, VB] = a[XG, VG] = a[XE, VE] = 1.0
    # body: ground spring/damper, shaft to gear
    a[VB, XB] = -(p.K_B + p.K_D) / p.M_B
    a[VB, XG] = p.K_D / p.M_B
    a[VB, VB] = -(p.C_B + p.C_D) / p.M_B
    a[VB, VG] = p.C_D / p.M_B
    # gear: shaft to body, mesh to engine
    a[VG, XB] = p.K_D / p.m_G
    a[VG, XG] = -(p.K_D + kg) / p.m_G
    a[VG, XE] = kg / p.m_G
    a[VG, VB] = p.C_D / p.m_G
    a[VG, VG] = -(p.C_D + cg) / p.m_G
    a[VG, VE] = cg / p.m_G
    # engine: mesh to gear, damper to ground
    a[VE, XG] = kg / p.M_E
    a[VE, XE] = -kg / p.M_E
    a[VE, VG] = cg / p.M_E
    a[VE, VE] = -(cg + p.C_E) / p.M_E
    return a


def input_matrix(p: PlantParams) -> np.ndarray:
    """Columns [B2, B1]: the actuator force on the engine, and the backlash offset OKG
    acting on gear and engine with opposite signs."""
    b = np.zeros((N_STATES, 2))
    b[VE, 0] = 1.0 / p.M_E
    b[VG, 1] = 1.0 / p.m_G
    b[VE, 1] = -1.0 / p.M_E
    return b


def noise_matrix(p: PlantParams) -> np.ndarray:
    """Where the estimator's process noise enters: force noise on the body and on the engine."""
    g = np.zeros((N_STATES, 2))
    g[VB, 0] = 1.0 / p.M_B
    g[VE, 1] = 1.0 / p.M_E
    return g


OUTPUT = np.eye(1, N_STATES, XB)  # y = X_B, the body encoder


def region(d: float, delta: float) -> int:
    if d > delta:
        return 1
    if d < -delta:
        return -1
    return 0


def backlash_offset(p: PlantParams, reg: int) -> float:
    """OKG of paper eq. 5: with it, F_gear = Sw K_G d + OKG is K_G (d -/+ delta) when engaged."""
    return -reg * p.K_G * p.delta


def equilibrium(p: PlantParams, force: float, side: int | None = None) -> np.ndarray:
    """The static state under a constant engine force: every spring carries it to ground."""
    if side is None:
        side = 1 if force >= 0 else -1
    xb = force / p.K_B
    xg = xb + force / p.K_D
    d = force / p.K_G + side * p.delta
    return np.array([xb, xg, xg + d, 0.0, 0.0, 0.0])


def derivative(p: PlantParams, x: np.ndarray, u: float) -> np.ndarray:
    """The continuous right-hand side (for reference integrators and tests)."""
    reg = region(x[XE] - x[XG], p.delta)
    return system_matrix(p, int(reg != 0)) @ x + input_matrix(p) @ np.array([u, backlash_offset(p, reg)])


def zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation with the input held over dt, both blocks from one exponential."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = expm(aug * dt)
    return e[:n, :n], e[:n, n:]


HOLD_POWERS = 100  # whole jumps batched at once by ExactStepper.hold
PREDICT_POWERS = 64  # Euler steps batched at once by EulerModel.run: a period's are about 31


class ExactStepper:
    """Advances the true plant on a fine grid `dt` with the mode chosen at each fine step.

    A jump of several fine steps is taken in one exponential; if the backlash region at its
    end differs from the one at its start, the jump is redone fine step by fine step, so the
    switch lands on the same grid point a plain fine-step integration would put it on.
    """

    def __init__(self, p: PlantParams, dt: float = 1e-4, max_jump: int = 10):
        self.p = p
        self.dt = dt
        self.max_jump = max_jump
        b = input_matrix(p)
        self._offset = {reg: backlash_offset(p, reg) for reg in REGIONS}
        self._tables: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._hold_tables: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for sw in (0, 1):
            a = system_matrix(p, sw)
            self._tables[sw] = [(np.eye(N_STATES), np.zeros((N_STATES, 2)))] + [
                zoh(a, b, n * dt) for n in range(1, max_jump + 1)
            ]
        # per region and jump: Phi, the force's column, and the backlash's input made once
        # (the same products as Gamma [u, OKG] would make at each jump, bit for bit)
        self._jumps = {reg: [(phi, np.ascontiguousarray(gam[:, 0]), gam[:, 1] * self._offset[reg])
                             for phi, gam in self._tables[int(reg != 0)]] for reg in REGIONS}

    def _jump(self, x: np.ndarray, u: float, reg: int, n: int) -> np.ndarray:
        phi, g_u, g_play = self._jumps[reg][n]
        return phi.dot(x) + g_u * u + g_play

    def hold(self, x: np.ndarray, u: float, jumps: int) -> np.ndarray:
        """The states after each of `jumps` whole jumps (max_jump fine steps each) under the force
        u, shape (jumps, 6): what `advance` gives jump by jump, a hold at a time in one batched
        product with the powers of the jump (an identification evaluates a model thousands of
        times). A jump that ends in another backlash region is redone fine step by fine step."""
        out = np.empty((jumps, N_STATES))
        done, delta = 0, self.p.delta
        while done < jumps:
            reg = region(x[XE] - x[XG], delta)
            n = min(jumps - done, HOLD_POWERS)
            pw, gs = self._powers(int(reg != 0))
            xs = pw[1:n + 1] @ x + gs[1:n + 1] @ np.array([u, self._offset[reg]])
            k = _first_outside(xs, reg, delta)  # the first jump that left the region
            out[done:done + k] = xs[:k]
            x = xs[k - 1] if k else x
            if k < n:
                for _ in range(self.max_jump):
                    x = self._jump(x, u, region(x[XE] - x[XG], delta), 1)
                out[done + k] = x
                k += 1
            done += k
        return out

    def _powers(self, sw: int) -> tuple[np.ndarray, np.ndarray]:
        """phi^j and sum_{i<j} phi^i gam of the whole jump, j = 0 .. HOLD_POWERS, made once."""
        if sw not in self._hold_tables:
            self._hold_tables[sw] = _power_tables(*self._tables[sw][self.max_jump], HOLD_POWERS)
        return self._hold_tables[sw]

    def advance(self, x: np.ndarray, u: float, n_steps: int) -> np.ndarray:
        delta = self.p.delta
        while n_steps > 0:
            n = min(n_steps, self.max_jump)
            reg = region(x[XE] - x[XG], delta)
            x_end = self._jump(x, u, reg, n)
            if n > 1 and region(x_end[XE] - x_end[XG], delta) != reg:
                for _ in range(n):
                    x = self._jump(x, u, region(x[XE] - x[XG], delta), 1)
            else:
                x = x_end
            n_steps -= n
        return x


class EulerModel:
    """The predictor's plant model: forward Euler at dT_predict with backlash switching
    (paper eq. 8-9). The steps in one region are taken in one batched product with the powers
    of the step, as ExactStepper.hold takes jumps: a period's 31 steps one by one were a tenth
    of a closed-loop run, and they sit on the answer path of timing_aware."""

    def __init__(self, p: PlantParams, dt: float):
        self.p = p
        self.dt = dt
        b = input_matrix(p) * dt
        self._offset = {reg: backlash_offset(p, reg) for reg in REGIONS}
        self._tables = {sw: _power_tables(np.eye(N_STATES) + dt * system_matrix(p, sw), b, PREDICT_POWERS)
                        for sw in (0, 1)}

    def run(self, x: np.ndarray, u: float, n_steps: int) -> np.ndarray:
        """The state after n_steps Euler steps under the force u; each step in the region of the
        state it starts from."""
        delta = self.p.delta
        while n_steps > 0:
            reg = region(x[XE] - x[XG], delta)
            n = min(n_steps, PREDICT_POWERS)
            pw, gs = self._tables[int(reg != 0)]
            xs = pw[1:n + 1] @ x + gs[1:n + 1] @ np.array([u, self._offset[reg]])
            # a step that starts outside the region was computed in the wrong one: keep the
            # states up to the first that left, and go on from it
            k = _first_outside(xs[:n - 1], reg, delta) + 1
            x, n_steps = xs[k - 1], n_steps - k
        return x


def _power_tables(phi: np.ndarray, gam: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """phi^j and sum_{i<j} phi^i gam, j = 0 .. n: x_j = phi^j x_0 + (sum) [u, OKG] under one
    region and a held force."""
    pw = np.empty((n + 1, N_STATES, N_STATES))
    gs = np.empty((n + 1, N_STATES, gam.shape[1]))
    pw[0], gs[0] = np.eye(N_STATES), 0.0
    for j in range(1, n + 1):
        pw[j] = phi @ pw[j - 1]
        gs[j] = gs[j - 1] + pw[j - 1] @ gam
    return pw, gs


def _first_outside(xs: np.ndarray, reg: int, delta: float) -> int:
    """The index of the first state of xs outside the backlash region reg; len(xs) if none."""
    d = xs[:, XE] - xs[:, XG]
    left = np.flatnonzero(np.where(d > delta, 1, np.where(d < -delta, -1, 0)) != reg)
    return int(left[0]) if left.size else len(xs)


@lru_cache(maxsize=64)
def modes(p: PlantParams, sw: int = 1) -> tuple[tuple[float, float], ...]:
    """(frequency in Hz, damping ratio) of each oscillatory or real mode, slowest first."""
    poles = np.linalg.eigvals(system_matrix(p, sw))
    return tuple(sorted({(round(f, 9), round(z, 9)) for f, z in map(hz_zeta, poles) if f > 1e-9}))


def hz_zeta(s: complex) -> tuple[float, float]:
    """A continuous pole as (natural frequency in Hz, damping ratio)."""
    wn = float(abs(s))
    return wn / (2 * np.pi), (float(-s.real) / wn if wn > 0 else 1.0)

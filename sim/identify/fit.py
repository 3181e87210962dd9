"""The grey-box fit of [plant] to one or more experiments (docs/identification.md).

Three stages, because the cost of the whole nonlinear model over a log has many local minima
(a crossing of the gear play that lands a few ms off moves the body by far more than the
noise, ../shared/design/identification.md):
1. the linear parameters on the windows where the gear stays engaged (linear.py), from several
   starts: without the play's crossings that cost is smooth;
2. the gear play alone, by a scan of the whole model's cost with the rest held, and a bounded
   refinement around its best point;
3. everything jointly on the whole model (scipy's least_squares, trust-region reflective with
   bounds on log-scaled parameters), from where 1 and 2 ended.
scipy's least_squares is the library: it is already a dependency, takes bounds and a scale,
and returns the Jacobian the intervals are computed from; lmfit would add names and profile
intervals on top of it but no method this fit lacks.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from ptdamp.service.control.model import XB, XE, XG, PlantParams

from . import DEFAULT_FIT, linear
from .experiment import Experiment
from .response import simulate

SCALE = 1e6  # residuals in um: the fit's numbers are of the encoder's order


@dataclass(frozen=True)
class FitSettings:
    names: tuple[str, ...] = DEFAULT_FIT
    bounds: float = 3.0  # each parameter within [model / bounds, model x bounds]
    starts: int = 6  # of stage 1: the model, and random points within +-40 % of it
    seed: int = 0
    skip: float = 1.0  # s at the start of each log left out of the cost: the state there is a guess
    margin: float = 1.0  # N: a force this far from zero presses the gear on one side
    settle: float = 0.3  # s after the force took its sign before a window counts as engaged
    shortest: float = 0.6  # s: a shorter engaged stretch is no window


@dataclass
class Stage:
    name: str
    plant: PlantParams
    rms: float  # um
    evaluations: int
    note: str = ""


@dataclass
class Fit:
    plant: PlantParams
    names: tuple[str, ...]  # fitted
    x: np.ndarray  # log(parameter / model value) at the optimum
    # the engaged windows' residual (um) and its Jacobian in the linear parameters at the optimum:
    # what the intervals are computed from. The whole model's residual is no basis for them: a
    # rattle in the play makes it vary by more than the noise for a change in the sixth digit
    linear_names: tuple[str, ...]
    linear_residual: np.ndarray
    linear_jac: np.ndarray
    residuals: dict[str, np.ndarray]  # um, per experiment, on its grid (NaN where not in the cost)
    simulated: dict[str, np.ndarray]  # m, per experiment, the model's body position
    offsets: dict[str, float]  # m, the encoder offset per experiment
    stages: list[Stage] = field(default_factory=list)
    starts: list[tuple[float, PlantParams]] = field(default_factory=list)  # stage 1: rms (um), end point
    play_profile: tuple[np.ndarray, np.ndarray] | None = None  # gear play (m) and its cost (um^2 sum)
    play_held: str = ""  # why the gear play was not fitted, if it was not
    # d log(play's optimum) / d log(each linear parameter), where the fit ended: the play's
    # optimum moves with the linear parameters, and its interval carries their covariance
    play_sensitivity: np.ndarray | None = None


def with_factors(model: PlantParams, names, x) -> PlantParams:
    return replace(model, **{k: getattr(model, k) * float(np.exp(v)) for k, v in zip(names, x)})


class Problem:
    """The residuals of the whole model over every experiment, each with its own encoder offset
    (solved in closed form: the mean of what is left)."""

    def __init__(self, exps: list[Experiment], model: PlantParams, s: FitSettings):
        self.exps, self.model, self.s = exps, model, s
        self.masks = []
        for e in exps:
            m = np.isfinite(e.y) & ~_floating(e, s)
            m[: int(round(s.skip / (e.stride * 1e-4)))] = False
            self.masks.append(m)
        self.evaluations = 0

    def parts(self, p: PlantParams):
        self.evaluations += 1
        out = []
        for e, m in zip(self.exps, self.masks):
            states = simulate(p, e.latch_at, e.forces, e.n, e.stride)
            ys = states[:, XB]
            r = (ys - e.y)[m]
            off = float(np.mean(r))
            out.append((states, r - off, -off))
        return out

    def residuals(self, names, x) -> np.ndarray:
        return np.concatenate([r for _, r, _ in self.parts(with_factors(self.model, names, x))]) * SCALE


class EngagedProblem:
    """Stage 1's residuals: the engaged windows of every experiment (linear.py), where `sides`
    says per sample on which side the gear is pressed (0: neither)."""

    def __init__(self, exps: list[Experiment], model: PlantParams, s: FitSettings, sides: list[np.ndarray]):
        self.exps, self.model = exps, model
        self.windows = []
        for e, side in zip(exps, sides):
            per = e.stride * 1e-4
            first, shortest = int(round(s.skip / per)), int(round(s.shortest / per))
            side = side.copy()
            side[:first] = 0
            side[~np.isfinite(e.y)] = 0  # a lost sample ends a window: its free response must run on
            self.windows.append(linear.engaged_windows(side, int(round(s.settle / per)), shortest))
        self.evaluations = 0

    @property
    def count(self) -> int:
        return sum(len(w) for w in self.windows)

    def per_window(self, names, x) -> list[np.ndarray]:
        self.evaluations += 1
        p = with_factors(self.model, names, x)
        out = []
        for e, wins in zip(self.exps, self.windows):
            if wins:
                ym, lam, c = linear.simulate_engaged(p, e.latch_at, e.forces, e.n, e.stride)
                out += linear.window_residuals(e.y, ym, lam, c, wins)
        return out

    def residuals(self, names, x) -> np.ndarray:
        return np.concatenate(self.per_window(names, x)) * SCALE

    def drop_bad(self, names, x, factor: float = 3.0) -> int:
        """Leave out the windows the linear model does not fit (the mesh opened in them after all):
        an rms above `factor` x the median. Returns how many were dropped."""
        rms = [float(np.sqrt(np.mean(r ** 2))) for r in self.per_window(names, x)]
        limit, i, dropped = factor * float(np.median(rms)), 0, 0
        for k, wins in enumerate(self.windows):
            keep = []
            for w in wins:
                if rms[i] <= limit:
                    keep.append(w)
                else:
                    dropped += 1
                i += 1
            self.windows[k] = keep
        return dropped


def _rms(res: np.ndarray) -> float:
    return float(np.sqrt(np.mean(res ** 2)))


def _floating(e: Experiment, s: FitSettings) -> np.ndarray:
    """The samples where the gear floats in its play: from `settle` into a stretch of |force| <
    margin longer than that, to `settle` after it. With nothing pressing it, where the gear
    rattles to depends on digits no model has (a 0.1 % change of one mass moved the body there by
    tens of um); a crossing, the force passing zero on a ramp, stays in."""
    small = np.abs(e.force_at_samples()) < s.margin
    settle = int(round(s.settle / (e.stride * 1e-4)))
    out = np.zeros(e.n, dtype=bool)
    edges = np.flatnonzero(np.diff(small.astype(np.int8))) + 1
    for lo, hi in zip(np.concatenate([[0], edges]), np.concatenate([edges, [e.n]])):
        if small[lo] and hi - lo > settle:
            out[lo + settle:hi + settle] = True
    return out


def _force_sides(e: Experiment, margin: float) -> np.ndarray:
    f = e.force_at_samples()
    return np.where(f >= margin, 1, np.where(f <= -margin, -1, 0))


def _model_sides(states: np.ndarray, delta: float) -> np.ndarray:
    d = states[:, XE] - states[:, XG]
    return np.where(d > delta, 1, np.where(d < -delta, -1, 0))


def _engaged(exps, model, s, sides, names, points, lo, hi, stages, label):
    """Stage 1 from each of `points`: the best end point, and every start's (rms, plant)."""
    eng = EngagedProblem(exps, model, s, sides)
    n_win = eng.count
    if n_win == 0:
        raise IdentifyError(f"no stretch of {s.shortest} s keeps the gear engaged (|force| >= {s.margin} N of "
                            "one sign): the log holds no excitation to fit")
    f = lambda v: eng.residuals(names, v)
    ends = [least_squares(f, p0, bounds=(lo, hi), diff_step=1e-6) for p0 in points]
    best = min(ends, key=lambda r: r.cost)
    dropped = eng.drop_bad(names, best.x)
    if dropped:
        best = least_squares(f, best.x, bounds=(lo, hi), diff_step=1e-6)
    stages.append(Stage(label, with_factors(model, names, best.x), _rms(best.fun), eng.evaluations,
                        f"{n_win - dropped} windows of {n_win} kept"))
    return best.x, [(_rms(r.fun), with_factors(model, names, r.x)) for r in ends], eng


def _scan_play(whole, base, grid, stages, label):
    """The gear play with the rest held: the best of a grid, refined between its neighbours."""
    cost = np.array([_cost(whole, base, g) for g in grid])
    i = int(np.argmin(cost))
    ref = minimize_scalar(lambda g: _cost(whole, base, g), method="bounded",
                          bounds=(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]), options={"xatol": 1e-5})
    g = float(ref.x) if ref.fun < cost[i] else float(grid[i])
    stages.append(Stage(label, replace(base, delta=base.delta * np.exp(g)),
                        float(np.sqrt(min(ref.fun, cost[i]) / whole_n(whole))), whole.evaluations))
    return g, (base.delta * np.exp(grid), cost)


def identify(exps: list[Experiment], model: PlantParams, s: FitSettings = FitSettings()) -> Fit:
    lo, hi = -np.log(s.bounds), np.log(s.bounds)
    forces = np.concatenate([e.forces for e in exps])
    if np.ptp(forces) < s.margin:
        raise IdentifyError(f"the applied force stayed within {forces.min():.3g} .. {forces.max():.3g} N: an idle "
                            "rig, no excitation to fit; record a run with strategy = \"excite\" (configs/excite.toml)")
    fit_play = "delta" in s.names
    lin = tuple(n for n in s.names if n != "delta")
    stages: list[Stage] = []
    x = dict.fromkeys(s.names, 0.0)
    play_held = ""
    if fit_play and sum(e.crossings(s.margin) for e in exps) == 0:
        fit_play, play_held = False, "the log never crossed the gear play: it is not identifiable from it"
    whole = Problem(exps, model, s)
    starts: list[tuple[float, PlantParams]] = []
    profile = None
    current = lambda: with_factors(model, tuple(x), list(x.values()))
    if lin:
        # 1. the engaged windows by the sign of the force, from several starts
        rng = np.random.default_rng(s.seed)
        points = [np.zeros(len(lin))] + [rng.uniform(np.log(0.6), np.log(1.4), len(lin)) for _ in range(s.starts - 1)]
        v, starts, eng = _engaged(exps, model, s, [_force_sides(e, s.margin) for e in exps], lin, points, lo, hi, stages,
                             "engaged windows (by the force)")
        x.update(zip(lin, v))
    if fit_play:
        # 2. the gear play alone
        g, profile = _scan_play(whole, with_factors(model, lin, [x[n] for n in lin]), np.linspace(lo, hi, 41),
                                stages, "gear play")
        x["delta"] = g
    if lin and fit_play:
        # 1 and 2 again, with the windows where the model now says the gear stays engaged
        p = current()
        sides = [_model_sides(st, p.delta) for st, _, _ in whole.parts(p)]
        v, _, eng = _engaged(exps, model, s, sides, lin, [np.array([x[n] for n in lin])], lo, hi, stages,
                        "engaged windows (by the model)")
        x.update(zip(lin, v))
        base = with_factors(model, lin, [x[n] for n in lin])
        g, _ = _scan_play(whole, base, np.clip(x["delta"] + np.linspace(-0.1, 0.1, 41), lo, hi), stages,
                          "gear play, again")
        # its profile at 0.05 %, what its interval is read from
        g, profile = _scan_play(whole, base, np.clip(g + np.linspace(-0.01, 0.01, 41), lo, hi), stages,
                                "gear play, fine")
        x["delta"] = g
    # 3. everything jointly
    names = lin + (("delta",) if fit_play else ())
    x0 = np.clip([x[n] for n in names], lo, hi)
    steps = np.array([1e-2 if n == "delta" else 1e-6 for n in names])  # the play moves a switch by whole fine steps
    r = least_squares(lambda v: whole.residuals(names, v), x0, bounds=(lo, hi), diff_step=steps)
    plant = with_factors(model, names, r.x)
    stages.append(Stage("joint", plant, _rms(r.fun), whole.evaluations))
    if fit_play:
        # the play's profile where the joint fit ended, the rest held there: its interval is read
        # from it, and its least point is taken where the joint fit's steps could not see it
        base = replace(plant, delta=model.delta)
        g0 = float(np.log(plant.delta / model.delta))
        g, profile = _scan_play(whole, base, np.clip(g0 + np.linspace(-0.01, 0.01, 41), lo, hi), stages,
                                "gear play, where the joint fit ended")
        if stages[-1].rms < _rms(r.fun):
            plant = replace(plant, delta=model.delta * float(np.exp(g)))
    parts = whole.parts(plant)
    residuals, simulated, offsets = {}, {}, {}
    for e, m, (st, res, off) in zip(exps, whole.masks, parts):
        full = np.full(e.n, np.nan)
        full[m] = res * SCALE
        residuals[e.name], simulated[e.name], offsets[e.name] = full, st[:, XB], off
    v = np.array([dict(zip(names, r.x))[n] for n in lin])
    lin_res = eng.residuals(lin, v) if lin else np.zeros(0)
    lin_jac = _central_jacobian(lambda w: eng.residuals(lin, w), v) if lin else np.zeros((0, 0))
    sensitivity = _play_sensitivity(whole, model, plant, lin, lin_jac, lin_res) if fit_play and lin else None
    x_end = np.log([getattr(plant, n) / getattr(model, n) for n in names])
    return Fit(plant, names, x_end, lin, lin_res, lin_jac, residuals, simulated, offsets, stages, starts, profile,
               play_held, sensitivity)


def _play_sensitivity(whole, model, plant, lin, jac, res) -> np.ndarray:
    """How far the play's optimum moves when each linear parameter moves by two of its standard
    deviations (the engaged windows' covariance), by the play's least point on a grid of 0.1 %
    about where it is: 13 runs of the whole model per parameter."""
    sd = np.sqrt(np.maximum(np.diag(float(res @ res) / max(len(res) - len(lin), 1) * np.linalg.pinv(jac.T @ jac)), 0))
    grid = np.linspace(-0.006, 0.006, 13)
    g0 = float(np.log(plant.delta / model.delta))

    def best(p: PlantParams) -> float:
        base = replace(p, delta=model.delta)
        return g0 + float(grid[int(np.argmin([_cost(whole, base, g0 + x) for x in grid]))])

    at = best(plant)
    out = []
    for name, k in zip(lin, 2.0 * sd):
        moved = replace(plant, **{name: getattr(plant, name) * float(np.exp(k))}) if k > 0 else plant
        out.append((best(moved) - at) / k if k > 0 else 0.0)
    return np.array(out)


def _central_jacobian(f, x: np.ndarray, h: float = 1e-5) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        step = np.zeros_like(x)
        step[i] = h
        cols.append((f(x + step) - f(x - step)) / (2 * h))
    return np.stack(cols, axis=1)


def whole_n(problem: Problem) -> int:
    return int(sum(m.sum() for m in problem.masks))


def _cost(problem: Problem, base: PlantParams, g: float) -> float:
    """The whole model's cost with the gear play at base.delta x e^g, the rest held."""
    r = np.concatenate([res for _, res, _ in problem.parts(replace(base, delta=base.delta * float(np.exp(g))))])
    return float(r @ r) * SCALE ** 2


class IdentifyError(Exception):
    """A log that cannot be identified, with the reason in words."""

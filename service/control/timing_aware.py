"""Timing-aware compensation: the command that is H2-optimal for the hold it will really get.

The paper's scheme blends u(k) and u(k+1), two commands computed for the SDC's fixed grid,
because it does not know when the next update comes. The crank trigger does say it: the
engine speed and the crank angle give the time to the next crank event, which is how long the
actuator will hold this command. So at an update this strategy (1) predicts the state at the
latch instant with the model predictor, from the filter's estimate and the forces the actuator
really held, and (2) applies the state feedback that the same sampled-data H2 derivation as the
SDC's (ZOH + Van Loan + Riccati, sdc.held_input_gain) gives for an input held over exactly the
predicted interval. The gains are solved at start-up over a grid of hold lengths and
interpolated linearly at run time: no Riccati solve on the hot path.
"""
from __future__ import annotations

import functools
import math
from bisect import bisect_left
from dataclasses import dataclass

import numpy as np

from .hold_robust import held_intervals, hold_distribution, mean_square_radius, robust_gain, run_lengths, stiffest_within
from .model import N_STATES, XB, XE, XG, VB, VE, PlantParams, equilibrium
from .sdc import H2Weights, held_input_gain

# How fast the running mean of the observed holds, and of the prediction's squared error,
# follow them (per update).
MEAN_HOLD_GAIN = 0.1
# The prediction's rms errors the gains are solved for, as shares of hold_max - hold_min; a
# larger error is counted as the last (at 0.4 the distribution of the hold is nearly flat)
SPREAD_LEVELS = np.linspace(0.0, 0.4, 5)
# The shares of missed updates the gains are solved for; a larger share is counted as the last
MISS_LEVELS = np.array([0.0, 0.1, 0.3, 0.5])
# The longest run of intervals one latched command is planned to be held for: with the shipped
# command_timeout (0.2 s) the actuator lets go after 4-7 intervals without a latch
LONGEST_RUN = 5


@dataclass(frozen=True)
class TimingAwareSettings:
    hold_min: float = 0.020  # s: the grid of hold lengths covers [hold_min, hold_max]
    hold_max: float = 0.060  # s
    grid: int = 21  # hold lengths solved at start-up
    event_angle: float = 180.0  # deg of crank between two update opportunities
    # Weight of the crank-based prediction against the running mean of the observed holds.
    # 1 trusts the trigger's engine speed; 0 ignores it (right when the interval is random).
    trust: float = 1.0


def crank_hold(crank_angle: float, engine_speed_rpm: float, event_angle: float) -> float:
    """Seconds from the trigger to the next crank event at the reported speed: the crank turns
    from `crank_angle` to the next multiple of `event_angle`."""
    if not engine_speed_rpm > 0.0:
        return math.nan
    passed = crank_angle % event_angle
    to_go = event_angle - passed if passed > 1e-6 * event_angle else event_angle
    return to_go / (6.0 * engine_speed_rpm)  # rpm -> deg/s is x 360 / 60


class HoldPredictor:
    """The hold a command will get: the crank's word, blended with what the holds have been;
    and how far off that prediction has been (rms), which the gain plans for."""

    def __init__(self, s: TimingAwareSettings):
        self.s = s
        self.mean = 0.5 * (s.hold_min + s.hold_max)
        self.last_update: float | None = None
        self.predicted: float | None = None  # the prediction for the command now held
        self.error_ms = 0.0  # running mean of the prediction's squared error (s^2)

    def learnt(self) -> tuple[float, float | None, float | None, float]:
        return self.mean, self.last_update, self.predicted, self.error_ms

    def resume(self, learnt: tuple[float, float | None, float | None, float]) -> None:
        self.mean, self.last_update, self.predicted, self.error_ms = learnt

    @property
    def spread(self) -> float:
        return math.sqrt(self.error_ms)

    def observe(self, t: float, predicted: float) -> None:
        """An update latches at t: the previous command was held from the last one until now;
        this one was predicted to be held for `predicted`."""
        if self.last_update is not None:
            held = t - self.last_update
            if self.s.hold_min <= held <= self.s.hold_max:  # an outage is not a hold
                self.mean += MEAN_HOLD_GAIN * (held - self.mean)
                if self.predicted is not None:
                    self.error_ms += MEAN_HOLD_GAIN * ((held - self.predicted) ** 2 - self.error_ms)
        self.last_update, self.predicted = t, predicted

    def predict(self, crank_angle: float | None, engine_speed_rpm: float | None) -> float:
        crank = math.nan
        if crank_angle is not None and engine_speed_rpm is not None:
            crank = crank_hold(crank_angle, engine_speed_rpm, self.s.event_angle)
        hold = self.mean if math.isnan(crank) else self.s.trust * crank + (1.0 - self.s.trust) * self.mean
        return min(max(hold, self.s.hold_min), self.s.hold_max)


class HoldGainTable:
    """K(hold, spread, missed) on a grid, interpolated linearly between grid points: for a hold
    known exactly, sdc.held_input_gain's; for one predicted with an rms error `spread`, or
    stretched by missed updates, the gain of least expected cost over the hold's distribution
    (hold_robust.py).

    A missed update leaves the command before it held for one more crank interval. A command
    is computed without knowing whether it will latch; if it does not, it has no effect, and the
    next one is computed from the state then. So for the command that does latch, a share p of
    missed updates is a longer hold: L intervals with probability (1 - p) p^(L-1), each interval
    predicted with the same spread (L intervals: L times the variance). The best command does
    not depend on the force held before it (that force matters only if this command misses,
    and then this command does not matter), so no state is added.
    """

    def __init__(self, p: PlantParams, weights: H2Weights, s: TimingAwareSettings):
        self.holds = np.linspace(s.hold_min, s.hold_max, s.grid)
        self.spreads = SPREAD_LEVELS * (s.hold_max - s.hold_min)
        self.misses = MISS_LEVELS
        self._holds, self._spreads, self._misses = self.holds.tolist(), self.spreads.tolist(), self.misses.tolist()
        self.gains = np.empty((len(self.misses), len(self.spreads), s.grid, N_STATES))
        ms, ts = held_intervals(p, weights, self.holds)
        # the holds of a run of misses: on from the grid at twice its spacing (n >= 2 intervals
        # spread at least sqrt(2) times as wide) to LONGEST_RUN intervals of hold_max
        step = 2.0 * (self.holds[1] - self.holds[0])
        longer = self.holds[-1] + step * np.arange(1, int(round((LONGEST_RUN - 1) * s.hold_max / step)) + 1)
        runs_grid = np.concatenate([self.holds, longer])
        ms_runs, ts_runs = held_intervals(p, weights, runs_grid)
        # each command held for n = 1 .. LONGEST_RUN intervals of exactly each grid hold
        exact = [held_intervals(p, weights, h * np.arange(1, LONGEST_RUN + 1)) for h in self.holds]
        ms_exact, ts_exact = np.array([m for m, _ in exact]), np.array([t for _, t in exact])
        counts = np.arange(1, LONGEST_RUN + 1)
        # one row of holds is one batched solve, each level starting from the one before it
        self.gains[0, 0] = np.array([held_input_gain(p, weights, h)[2][0] for h in self.holds])
        for i, spread in enumerate(self.spreads[1:], start=1):
            w = np.array([hold_distribution(self.holds, h, spread) for h in self.holds])
            self.gains[0, i] = robust_gain(ms, ts, w, self.gains[0, i - 1][:, None, :])[0][:, 0]
        optimal = self.gains[0].copy()  # the H2-optimal gains of the last miss level, to start from
        for m, missed in enumerate(self.misses[1:], start=1):
            runs = run_lengths(missed, LONGEST_RUN)
            w = np.broadcast_to(runs, (s.grid, LONGEST_RUN))
            self.gains[m, 0], optimal[0] = _for_misses(ms_exact, ts_exact, w, self.gains[0, 0], optimal[0])
            # the even spread levels and the last are solved, each other one is the mean of its
            # neighbours: half the solves, which a start-up on a slow machine (the UML guest) feels
            last = len(self.spreads) - 1
            solved = sorted(set(range(2, last + 1, 2)) | {last} - {0})
            for i, spread in ((i, self.spreads[i]) for i in solved):
                w = np.zeros((s.grid, len(runs_grid)))
                for j, h in enumerate(self.holds):
                    w[j, :s.grid] = runs[0] * hold_distribution(self.holds, h, spread)
                    for n, share in zip(counts[1:], runs[1:]):
                        w[j] += share * hold_distribution(runs_grid, n * h, math.sqrt(n) * spread)
                self.gains[m, i], optimal[i] = _for_misses(ms_runs, ts_runs, w, self.gains[0, i], optimal[i])
            for i in sorted(set(range(1, last)) - set(solved)):
                self.gains[m, i] = 0.5 * (self.gains[m, i - 1] + self.gains[m, i + 1])

    def gain(self, hold: float, spread: float = 0.0, missed: float = 0.0) -> np.ndarray:
        m, wm = _bracket(self._misses, missed)
        i, wi = _bracket(self._spreads, spread)
        j, wj = _bracket(self._holds, hold)
        g = self.gains

        def at(m: int) -> np.ndarray:
            return ((1.0 - wi) * ((1.0 - wj) * g[m, i, j] + wj * g[m, i, j + 1])
                    + wi * ((1.0 - wj) * g[m, i + 1, j] + wj * g[m, i + 1, j + 1]))

        return (1.0 - wm) * at(m) + wm * at(m + 1)


def _for_misses(ms: np.ndarray, ts: np.ndarray, w: np.ndarray, planned: np.ndarray,
                start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the gains, the H2-optimal gains) of one row of holds for a share of missed updates
    (docs/control.md, §9): the stiffest on the way from the `planned` gains (no misses) to the
    H2-optimal ones for the misses under which the mean square of the state still shrinks at
    least as fast as with no feedback at all. The H2-optimal gain alone plans for the expected
    cost of every long hold and gives away much of the damping; the planned one, stiff,
    diverges under misses. The policy iteration starts from `start` (a nearer level's optimum)."""
    optimal = robust_gain(ms, ts, w, start[:, None, :])[0]
    open_loop = mean_square_radius(ts, w, np.zeros_like(optimal))
    return stiffest_within(ts, w, planned[:, None, :], optimal, open_loop)[:, 0], optimal[:, 0]


def _bracket(grid: list[float], value: float) -> tuple[int, float]:
    """(i, w): value is (1 - w) grid[i] + w grid[i + 1], clamped to the grid's ends. Plain
    floats and bisect: this runs on the answer path, where numpy's call overhead is most of it."""
    i = min(max(bisect_left(grid, value) - 1, 0), len(grid) - 2)
    w = (value - grid[i]) / (grid[i + 1] - grid[i])
    return i, min(max(w, 0.0), 1.0)


_POSITIONS = np.zeros(N_STATES)
_POSITIONS[[XB, XG, XE]] = 1.0
_VELOCITIES = np.zeros(N_STATES)
_VELOCITIES[VB:VE + 1] = 1.0


def reference_state(p: PlantParams, force: float, r: float, dr: float) -> np.ndarray:
    """The state the feedback steers to: at rest under the feed-forward `force`, with the whole
    driveline shifted and moving so that the body is on the target (r, dr).

    Its body row is X_B - r, the SDC's error; the other rows carry what the SDC's output-only
    design leaves to its observer (shaft and gear loaded by the feed-forward, on its side of
    the backlash).
    """
    return equilibrium(p, force) + (r - force / p.K_B) * _POSITIONS + dr * _VELOCITIES


@functools.lru_cache(maxsize=32)
def gain_table(p: PlantParams, weights: H2Weights, s: TimingAwareSettings) -> HoldGainTable:
    """Solved once per process for each (plant, weights, hold grid): every strategy's design
    holds one for the supervisor's held-input law, and a table never changes once solved."""
    table = HoldGainTable(p, weights, s)
    table.gains.flags.writeable = False
    return table


class TimingAwareLaw:
    """u = F - K(hold, spread, missed) (x(t_latch) - x_ref(t_latch)), the state predicted by the caller."""

    def __init__(self, p: PlantParams, weights: H2Weights, s: TimingAwareSettings):
        self.p = p
        self.table = gain_table(p, weights, s)

    def command(self, x: np.ndarray, force: float, r: float, dr: float, hold: float, spread: float = 0.0,
                missed: float = 0.0) -> float:
        dev = x - reference_state(self.p, force, r, dr)
        return force - float(self.table.gain(hold, spread, missed).dot(dev))

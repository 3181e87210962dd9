"""The excitation run's law (`strategy = "excite"`): the demand plus a designed test signal, so
that a log of the rig holds what `ptdamp identify` needs (docs/control.md, "Excitation").

What a grey-box fit of this drivetrain needs of its input (../shared/design/identification.md):
plateaus of alternating sign that close the gear play on one side and then the other, joined by
short ramps that cross it cleanly, and a multisine over the shuffle band on top of each plateau
that never flips the force's sign (a multisine that reverses the force makes the gear rattle
chaotically, and a fit of a chaotic response has no optimum worth having). The signal is drawn
from a seed, so a run can be repeated; it fades in from the demand, fades out at its end, and
stops for good, fading out, once the body's estimated position leaves the envelope.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import XB

MULTISINE_PERIOD = 10.0  # s: the multisine's lines sit 0.1 Hz apart


@dataclass(frozen=True)
class ExcitationSettings:
    duration: float = 28.0  # s of excitation, fades included
    settle: float = 1.0  # s of the demand alone before it starts: the log opens on a settled rig
    level_min: float = 4.0  # N: each plateau's force above the demand, in magnitude
    level_max: float = 8.0  # N
    plateau_min: float = 1.2  # s
    plateau_max: float = 2.5  # s
    ramp_min: float = 0.05  # s: the raised-cosine ramps between plateaus, which cross the play
    ramp_max: float = 0.25  # s
    share: float = 0.3  # the multisine's peak, as a share of the plateau it rides on (< 1: no reversal)
    f_low: float = 1.0  # Hz: the multisine's band
    f_high: float = 15.0  # Hz
    fade: float = 0.5  # s: in at the start, out at the end or when the envelope is left
    envelope: float = 0.15  # m: |X_B| estimated beyond this stops the excitation
    seed: int = 0

    def peak(self) -> float:
        """The largest force the signal adds to the demand."""
        return self.level_max * (1.0 + self.share)


class Excitation:
    """The test signal as a function of the time since it started: plateaus and ramps drawn
    once from the seed, the multisine normalised to a peak of one."""

    def __init__(self, s: ExcitationSettings):
        self.s = s
        rng = np.random.default_rng(s.seed)
        # the breakpoints: (start of ramp, end of ramp = start of plateau, level)
        knots: list[tuple[float, float, float]] = []
        t, sign = s.fade, 1.0 if rng.random() < 0.5 else -1.0
        level = sign * rng.uniform(s.level_min, s.level_max)
        knots.append((0.0, s.fade, level))  # the fade in is the first ramp
        end = s.duration - s.fade
        while True:
            t += rng.uniform(s.plateau_min, s.plateau_max)
            ramp = rng.uniform(s.ramp_min, s.ramp_max)
            if t + ramp >= end:
                break
            level = -math.copysign(rng.uniform(s.level_min, s.level_max), level)
            knots.append((t, t + ramp, level))
            t += ramp
        knots.append((end, s.duration, 0.0))  # the fade out is the last ramp: the last plateau ends by `end`
        self._starts = np.array([k[0] for k in knots])
        self._knots = knots
        lines = np.arange(math.ceil(s.f_low * MULTISINE_PERIOD), math.floor(s.f_high * MULTISINE_PERIOD) + 1)
        self._w = 2 * np.pi * lines / MULTISINE_PERIOD
        self._phase = rng.uniform(0.0, 2 * np.pi, len(lines))
        grid = np.arange(0.0, MULTISINE_PERIOD, 1e-3)
        self._norm = float(np.max(np.abs(np.sin(np.outer(grid, self._w) + self._phase).sum(axis=1)))) or 1.0

    def plateau(self, t: float) -> float:
        """The plateau-and-ramp part at t s since the start."""
        if t <= 0.0 or t >= self.s.duration:
            return 0.0
        i = int(np.searchsorted(self._starts, t, side="right")) - 1
        start, stop, level = self._knots[i]
        before = self._knots[i - 1][2] if i > 0 else 0.0
        if t >= stop:
            return level
        return before + (level - before) * 0.5 * (1.0 - math.cos(math.pi * (t - start) / (stop - start)))

    def multisine(self, t: float) -> float:
        return float(np.sin(self._w * t + self._phase).sum()) / self._norm

    def __call__(self, t: float) -> float:
        p = self.plateau(t)
        return p + self.s.share * abs(p) * self.multisine(t)


class ExciteLaw:
    """demand + excitation(t - start) x fade; the start is the first update plus `settle`."""

    timed = False

    def __init__(self, s: ExcitationSettings):
        self.s = s
        self.signal = Excitation(s)
        self._start: float | None = None
        self._stopped_at: float | None = None

    def command(self, at) -> float:  # at: strategies.AtUpdate
        if self._start is None:
            self._start = at.t + self.s.settle
        t = at.t - self._start
        if self._stopped_at is None and abs(at.predicted_state()[XB]) > self.s.envelope:
            self._stopped_at = t
        gain = 1.0
        if self._stopped_at is not None:
            gain = max(0.0, 1.0 - (t - self._stopped_at) / self.s.fade)
        return at.demand + gain * self.signal(t)

    @property
    def stopped(self) -> bool:
        """True once the envelope was left: the excitation does not resume."""
        return self._stopped_at is not None

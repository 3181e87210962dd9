"""The one table of control strategies: for each, its law, its tunable knobs and its config
section. The controller builds its law from here; the study's methods, the tuner's knobs and
the CLI's and config's choices are all read from this table (docs/control.md, "Strategies").

A law turns what the controller knows at an update into the command for the latch instant.
Three kinds: feed-forward alone (`open_loop`), a blend of the SDC's u(k) and u(k+1) at the
position s = t*/h in the period (the paper's methods, compensation.py), and `timing_aware`'s
state feedback for the hold the crank trigger announces (timing_aware.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Protocol

import numpy as np

from . import compensation
from .excitation import ExciteLaw
from .model import PlantParams
from .timing_aware import TimingAwareLaw


class AtUpdate(NamedTuple):
    """What a law may use at an update, and nothing more: the controller hands this, not itself.
    It is made on the answer path, before the command is sent (a tuple: cheaper to make than a
    frozen dataclass), and what only some laws read is computed when they ask."""
    t: float  # the latch instant
    u_k: float  # the SDC's u(k) and u(k+1) of the last tick
    u_k1: float
    s: float  # t*/h, the position of the latch in the period
    v: float  # |body speed| / v_max
    # the hold the crank trigger announces for this command (s), and how far off the hold
    # predictions have been (HoldPredictor.spread): for a `timed` law; NaN for the others, whose
    # hold is predicted after the send (Controller.settle)
    hold: float
    demand: float  # the feed-forward F at t
    reference: Callable[[], tuple[float, float]]  # r and dr/dt at t, for a law that asks
    hold_spread: float
    miss_share: float  # the share of the recent updates missed (Supervisor.miss_share)
    predicted_state: Callable[[], np.ndarray]  # the filter's state predicted to t, for a law that asks


class Law(Protocol):
    # whether it reads the hold and its spread: the controller then predicts and observes the
    # hold before the command (and so before the send), not after it
    timed: bool

    def command(self, at: AtUpdate) -> float:
        """The command for a latch at `at.t`, before the safety limits."""


class FeedForward:
    """The demand alone: what every strategy falls back to, and all that `open_loop` does."""

    timed = False

    def command(self, at: AtUpdate) -> float:
        return at.demand


class Blend:
    """f(u(k), u(k+1), s, v) of compensation.py."""

    timed = False

    def __init__(self, blend: compensation.Strategy):
        self.blend = blend

    def command(self, at: AtUpdate) -> float:
        return self.blend(at.u_k, at.u_k1, at.s, at.v)


class HeldStateFeedback:
    """u = F - K(hold, spread, missed) (x(t) - x_ref(t)), with the state predicted to the latch
    instant and the gain planned for how far off the hold predictions have been and for the
    share of the recent updates that were missed."""

    timed = True

    def __init__(self, plant: PlantParams, settings: Any):  # design.ControllerSettings
        self.law = TimingAwareLaw(plant, settings.weights, settings.timing)

    def command(self, at: AtUpdate) -> float:
        r, dr = at.reference()
        return self.law.command(at.predicted_state(), at.demand, r, dr, at.hold, at.hold_spread, at.miss_share)


@dataclass(frozen=True)
class StrategySpec:
    name: str
    build: Callable[[PlantParams, Any], Law]  # (plant, design.ControllerSettings) -> its law
    knobs: tuple[str, ...]  # what `ptdamp tune` fits by default (sim/tune.py KNOBS)
    # its own parameters, if it has any: the config section and the ControllerSettings field
    section: str | None = None
    settings_field: str | None = None
    # a feedback law: the held-input law takes its place while the supervisor's timing rule
    # holds (open loop stays open)
    feedback: bool = True
    # its own law is the held-input law (the design then builds no second one)
    held: bool = False
    # a damping controller the study compares; `excite` is an experiment for `ptdamp identify`
    damps: bool = True


def _blend(f: compensation.Strategy):
    return lambda plant, settings: Blend(f)


H2 = ("q_xb", "q_vb")  # the H2 weights every feedback strategy shares (r_u stays: only ratios matter)
STRATEGIES: dict[str, StrategySpec] = {
    "open_loop": StrategySpec("open_loop", lambda plant, settings: FeedForward(), (), feedback=False),
    **{name: StrategySpec(name, _blend(f), ("v_max", *H2) if name == "six_rule" else H2)
       for name, f in compensation.BLENDS.items()},
    "timing_aware": StrategySpec("timing_aware", HeldStateFeedback, (*H2, "trust"), "timing_aware", "timing",
                                 held=True),
    "excite": StrategySpec("excite", lambda plant, settings: ExciteLaw(settings.excite), (), "excite", "excite",
                           feedback=False, damps=False),
}
NAMES = tuple(STRATEGIES)
DAMPING = tuple(name for name, spec in STRATEGIES.items() if spec.damps)
TUNABLE = tuple(name for name, spec in STRATEGIES.items() if spec.knobs)


def spec(name: str) -> StrategySpec:
    try:
        return STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown strategy {name!r}; one of {', '.join(NAMES)}") from None

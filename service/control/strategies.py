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
from typing import TYPE_CHECKING, Callable, Protocol

from . import compensation
from .model import PlantParams
from .timing_aware import TimingAwareLaw

if TYPE_CHECKING:
    from .controller import Controller
    from .design import ControllerSettings, TickResult


class Law(Protocol):
    def command(self, ctrl: "Controller", t: float, tick: "TickResult", s: float, v: float, hold: float) -> float:
        """The command for a latch at t, before the safety limits."""


class FeedForward:
    """The demand alone: what every strategy falls back to, and all that `open_loop` does."""

    def command(self, ctrl, t, tick, s, v, hold) -> float:
        return ctrl.demand_at(t)


class Blend:
    """f(u(k), u(k+1), s, v) of compensation.py."""

    def __init__(self, blend: compensation.Strategy):
        self.blend = blend

    def command(self, ctrl, t, tick, s, v, hold) -> float:
        return self.blend(tick.u_k, tick.u_k1, s, v)


class HeldStateFeedback:
    """u = F - K(hold, spread, missed) (x(t) - x_ref(t)), with the state predicted to the latch
    instant and the gain planned for how far off the hold predictions have been and for the
    share of the recent updates that were missed."""

    def __init__(self, plant: PlantParams, settings: "ControllerSettings"):
        self.law = TimingAwareLaw(plant, settings.weights, settings.timing)

    def command(self, ctrl, t, tick, s, v, hold) -> float:
        r, dr = ctrl.reference.state(t)
        return self.law.command(ctrl.predicted_state(t), ctrl.demand_at(t), r, dr, hold, ctrl.holds.spread,
                                ctrl.supervisor.miss_share())


@dataclass(frozen=True)
class StrategySpec:
    name: str
    build: Callable[[PlantParams, "ControllerSettings"], Law]
    knobs: tuple[str, ...]  # what `ptdamp tune` fits by default (sim/tune.py KNOBS)
    # its own parameters, if it has any: the config section and the ControllerSettings field
    section: str | None = None
    settings_field: str | None = None


def _blend(f: compensation.Strategy):
    return lambda plant, settings: Blend(f)


H2 = ("q_xb", "q_vb")  # the H2 weights every feedback strategy shares (r_u stays: only ratios matter)
STRATEGIES: dict[str, StrategySpec] = {
    "open_loop": StrategySpec("open_loop", lambda plant, settings: FeedForward(), ()),
    **{name: StrategySpec(name, _blend(f), ("v_max", *H2) if name == "six_rule" else H2)
       for name, f in compensation.BLENDS.items()},
    "timing_aware": StrategySpec("timing_aware", HeldStateFeedback, (*H2, "trust"), "timing_aware", "timing"),
}
NAMES = tuple(STRATEGIES)
TUNABLE = tuple(name for name, spec in STRATEGIES.items() if spec.knobs)


def spec(name: str) -> StrategySpec:
    try:
        return STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown strategy {name!r}; one of {', '.join(NAMES)}") from None

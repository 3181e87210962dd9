"""What a controller is made of, before it runs: its settings, the design solved from them and
the plant (the SDC and the strategy's law, or a DesignError naming the settings at fault), and
the plain values it hands out (a Command with its Trace, a TickResult). The running controller
is controller.py's.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from . import strategies
from .excitation import ExcitationSettings
from .model import PlantParams
from .safety import Fault, Limits, Mode
from .sdc import H2Weights, NoiseModel, SampledH2, design
from .strategies import Law
from .supervisor import Degrade, SupervisorSettings
from .timing_aware import TimingAwareSettings


@dataclass(frozen=True)
class ControllerSettings:
    period: float = 0.030
    predict_step: float = 0.001
    strategy: str = "six_rule"
    v_max: float = 0.05
    reference_frequency: float = 1.0
    weights: H2Weights = field(default_factory=H2Weights)
    noise: NoiseModel = field(default_factory=NoiseModel)  # the H2 design's noise model
    # The predictor's Kalman filter has its own: it must describe the real encoder (10 um
    # counts, 2 um noise) and the model's real uncertainty, or its velocity estimate, and
    # with it u(k+1), is poor; the H2 noise model is a design weight, not a sensor sheet.
    estimator: NoiseModel = field(default_factory=lambda: NoiseModel(0.01, 0.01, 1.2e-11))
    limits: Limits = field(default_factory=Limits)
    timing: TimingAwareSettings = field(default_factory=TimingAwareSettings)
    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    excite: ExcitationSettings = field(default_factory=ExcitationSettings)


@dataclass(frozen=True)
class Trace:
    """What the paper's Fig. 8-10 and 14 are drawn from, for one update."""

    t_k: float
    t_star: float
    s: float
    v: float
    weights: tuple[float, float, float, float, float, float]
    u_k: float
    u_k1: float
    u_comp: float  # the strategy's output, before the safety limits
    r: float
    hold: float = 0.0  # the predicted hold of this command (s); every strategy logs it
    degrade: Degrade = Degrade.NONE  # what the supervisor allowed of the law (supervisor.py)


@dataclass(frozen=True)
class Command:
    t: float  # the instant the actuator latches it
    u: float
    mode: Mode
    faults: Fault
    trace: Trace


@dataclass(frozen=True)
class TickResult:
    t_k: float
    u_k: float
    u_k1: float
    r: float
    mode: Mode


class DesignError(ValueError):
    def __init__(self, fields: str, reason: str):
        super().__init__(f"{fields}: {reason}")
        self.fields, self.reason = fields, reason

    def __reduce__(self):  # a study's worker process hands it back pickled
        return DesignError, (self.fields, self.reason)


@dataclass(frozen=True)
class ControllerDesign:
    """What follows from the numbers alone, solved once per configuration: the SDC (two
    Riccati equations) and the strategy's law (for timing_aware a grid of them). A reload
    solves a new design while the old one keeps running."""

    plant: PlantParams
    settings: ControllerSettings
    sdc: SampledH2
    law: Law
    held: Law  # the held-input state feedback, the supervisor's law while updates are missed

    @classmethod
    def solve(cls, plant: PlantParams, settings: ControllerSettings) -> "ControllerDesign":
        """Raises DesignError, naming the settings that feed the equation that has no solution."""
        spec = strategies.spec(settings.strategy)
        try:
            sdc = design(plant, settings.weights, settings.noise, settings.period)
        except (ValueError, ArithmeticError) as exc:  # scipy's LinAlgError is a ValueError
            raise DesignError("[plant] [weights] [noise] [controller] period",
                              f"the SDC's control and estimator Riccati equations have no solution: {exc}") from exc
        try:
            law = spec.build(plant, settings)
            held = law if spec.held else strategies.HeldStateFeedback(plant, settings)
        except (ValueError, ArithmeticError) as exc:
            raise DesignError(f"[{spec.section or 'controller'}]",
                              f"the {spec.name} law does not solve: {exc}") from exc
        return cls(plant, settings, sdc, law, held)

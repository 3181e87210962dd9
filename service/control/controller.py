"""The controller as a pure object: timestamped values in, commands with their trace out.

The daemon calls it from bus frames and its own deadlines; the offline study calls it from
a simulated plant and a simulated clock. Nothing here reads a clock, a bus or a file, so the
two run the same code and a number in a study table is a number of the shipped controller.
"""
from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field

from . import compensation, safety
from .estimator import SwitchedKalman
from .model import PlantParams
from .predictor import Predictor
from .reference import ReferenceModel
from .safety import Fault, Limits, Mode
from .sdc import H2Weights, NoiseModel, SDCState, design
from .timing_aware import HoldPredictor, TimingAwareLaw, TimingAwareSettings

# After an encoder dropout up to this long, the model carries the estimate across the gap and
# the SDC keeps its state; after a longer one both start afresh. Restarting both after a short
# gap kicked the settling plant: -3.7 N in one step for a 25 ms gap at 3 s (sim, `none`).
RESUME_WITHIN = 0.5  # s

# Strategies the controller can run; `open_loop` sends the demand alone; `timing_aware` is
# state feedback for the hold the crank trigger announces (timing_aware.py), not a blend of
# u(k) and u(k+1). The study adds `ideal_timing`, which is `none` with the actuator updated
# at every t_k: a timing, not a law.
CONTROLLER_STRATEGIES = ("open_loop", *compensation.STRATEGIES, "timing_aware")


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


class Controller:
    def __init__(self, plant: PlantParams, settings: ControllerSettings):
        if settings.strategy not in CONTROLLER_STRATEGIES:
            raise ValueError(f"unknown strategy {settings.strategy!r}; one of {CONTROLLER_STRATEGIES}")
        self.plant = plant
        self.settings = settings
        self.sdc_design = design(plant, settings.weights, settings.noise, settings.period)
        self.sdc = SDCState(self.sdc_design)
        self.estimator = SwitchedKalman(plant, settings.estimator)
        self.predictor = Predictor(plant, settings.predict_step)
        self.reference = ReferenceModel(plant.K_B, settings.reference_frequency)
        self._strategy = compensation.STRATEGIES.get(settings.strategy)
        self._timing = TimingAwareLaw(plant, settings.weights, settings.timing) \
            if settings.strategy == "timing_aware" else None
        self.holds = HoldPredictor(settings.timing)
        self._encoder_t: float | None = None
        self._x_b = 0.0
        self._demand_t: float | None = None
        self._demand = 0.0
        # latched commands as two parallel lists (instants, forces), oldest first
        self._latch_t: list[float] = []
        self._latch_u: list[float] = []
        self._last_u: float | None = None
        self._tick: TickResult | None = None
        self._tick_valid = False

    def retuned(self, plant: PlantParams, settings: ControllerSettings) -> "Controller":
        """A controller designed from new numbers that carries on from this one's state.

        The estimate, the SDC state, the target and the command history all mean the same
        thing under the new design (the state basis does not change), so a reload at a
        period boundary does not restart the estimator or drop to feed-forward.
        """
        new = Controller(plant, settings)
        kf_old, kf_new = self.estimator.kf, new.estimator.kf
        kf_new.x, kf_new.P = kf_old.x.copy(), kf_old.P.copy()
        new.estimator.t = self.estimator.t
        new.sdc.x = self.sdc.x.copy()
        ref = self.reference
        new.reference.t, new.reference.r, new.reference.dr, new.reference.target = ref.t, ref.r, ref.dr, ref.target
        new._encoder_t, new._x_b = self._encoder_t, self._x_b
        new._demand_t, new._demand = self._demand_t, self._demand
        new._latch_t, new._latch_u = list(self._latch_t), list(self._latch_u)
        new._last_u, new._tick, new._tick_valid = self._last_u, self._tick, self._tick_valid
        new.holds.mean, new.holds.last_update = self.holds.mean, self.holds.last_update
        return new

    # --- inputs -----------------------------------------------------------------------
    def encoder(self, t: float, x_b: float) -> bool:
        """A valid body-position sample. Returns False for one not newer than the last."""
        if self._encoder_t is not None and t <= self._encoder_t:
            return False
        stale = not safety.fresh(self._encoder_t, t, self.settings.limits.encoder_timeout)
        if not self.estimator.initialised or (stale and t - self._encoder_t > RESUME_WITHIN):
            # first sample, or back after a long dropout: the old estimate means nothing now.
            # Filter and target both start from the body at rest where it is measured
            # (F = K_B X_B); the target then follows the demand from there. Starting the
            # target on the demand instead depended on whether the first demand frame had
            # been learnt yet (a ramped-down 0 N left repeated soak runs 4x worse).
            self.estimator.reset(t, x_b)
            self.sdc.reset()
            self.reference.reset(t, self.plant.K_B * x_b)
            self._tick_valid = False
        elif stale:  # back after a short dropout: re-initialise the filter from the model's guess
            self.estimator.resume(t, x_b, self.applied_force(t))
            self._tick_valid = False
        else:
            self.estimator.step(t, x_b, self.applied_force(t))
        self._encoder_t, self._x_b = t, x_b
        self._forget_latches_before(t)
        return True

    def demand(self, t: float, force: float) -> None:
        self._demand_t, self._demand = t, force
        self.reference.demand(t, force)

    # --- state ------------------------------------------------------------------------
    def demand_at(self, t: float) -> float:
        return safety.effective_demand(self._demand, self._demand_t, t, self.settings.limits)

    def applied_force(self, t: float) -> float:
        """The force the actuator holds at t, as far as the controller's own commands say."""
        i = bisect_right(self._latch_t, t)
        return self._latch_u[i - 1] if i else self.demand_at(t)

    def predicted_state(self, t: float):
        """The model's state at t from the filter's estimate, under the forces the actuator held
        (each latched command from its instant on)."""
        t_from, x = self.estimator.t, self.estimator.x
        i = bisect_right(self._latch_t, t_from)
        u = self._latch_u[i - 1] if i else self.demand_at(t_from)
        for t_latch, u_next in zip(self._latch_t[i:], self._latch_u[i:]):
            if t_latch >= t:
                break
            x = self.predictor.state(x, u, t_from, t_latch)
            t_from, u = t_latch, u_next
        return self.predictor.state(x, u, t_from, t)

    def _forget_latches_before(self, t: float) -> None:
        """Drop commands superseded before t. Only the filter's time is safe for this: it never
        goes back (older samples are refused), while other callers may ask about later instants
        than a sample still waiting to be learnt."""
        i = bisect_right(self._latch_t, t)
        if i > 1:
            del self._latch_t[: i - 1], self._latch_u[: i - 1]

    def mode(self, t: float) -> Mode:
        if not safety.fresh(self._encoder_t, t, self.settings.limits.encoder_timeout):
            return Mode.FALLBACK
        return Mode.ACTIVE

    def faults(self, t: float) -> Fault:
        f = Fault.NONE
        if not safety.fresh(self._encoder_t, t, self.settings.limits.encoder_timeout):
            f |= Fault.ENCODER_TIMEOUT
        if not safety.fresh(self._demand_t, t, self.settings.limits.demand_timeout):
            f |= Fault.DEMAND_TIMEOUT
        return f

    # --- the period -------------------------------------------------------------------
    def tick(self, t_k: float) -> TickResult:
        """SDC step at t_k: u(k) from the latest sample, u(k+1) from the model prediction."""
        h = self.settings.period
        u_ff = self.demand_at(t_k)
        r = self.reference.at(t_k)
        mode = self.mode(t_k)
        if mode is not Mode.ACTIVE:
            self._tick_valid = False
            self._tick = TickResult(t_k, u_ff, self.demand_at(t_k + h), r, mode)
            return self._tick
        u_k = u_ff + self.sdc.step(self._x_b - r)
        y_next = self.predictor.body_position(self.estimator.x, u_k, self.estimator.t, t_k + h)
        u_k1 = self.demand_at(t_k + h) + self.sdc.peek(y_next - self.reference.at(t_k + h))
        self._tick = TickResult(t_k, u_k, u_k1, r, mode)
        self._tick_valid = True
        return self._tick

    def update(self, t: float, crank_angle: float | None = None, engine_speed: float | None = None) -> Command:
        """The command for an actuator update that latches at t (t* = t - t_k). The trigger's
        crank angle (deg) and engine speed (rpm), when given, say how long it will be held."""
        h = self.settings.period
        mode = self.mode(t)
        tick = self._tick
        t_k = tick.t_k if tick else t
        s = min(max((t - t_k) / h, 0.0), 1.0)
        v = min(abs(self.estimator.body_speed) / self.settings.v_max, 1.0) if self.estimator.initialised else 0.0
        weights = compensation.rule_weights(s, v)
        hold = self.holds.predict(crank_angle, engine_speed)
        self.holds.observe(t)
        if mode is not Mode.ACTIVE or not self._tick_valid or (self._strategy is None and self._timing is None):
            u_comp = self.demand_at(t)  # open loop, or fallback: demand feed-forward only
        elif self._timing is not None:
            force = self.demand_at(t)
            r, dr = self.reference.state(t)
            u_comp = self._timing.command(self.predicted_state(t), force, r, dr, hold)
        else:
            u_comp = self._strategy(tick.u_k, tick.u_k1, s, v)
        u, limited = safety.limit(u_comp, self._last_u, self.settings.limits)
        self._last_u = u
        self._latch_t.append(t)
        self._latch_u.append(u)
        trace = Trace(t_k, t - t_k, s, v, weights,
                      tick.u_k if tick else u_comp, tick.u_k1 if tick else u_comp, u_comp,
                      self.reference.at(t), hold)
        return Command(t, u, mode, self.faults(t) | limited, trace)

    def off(self, t: float) -> Command:
        """The last word before the service stops: zero force, mode off."""
        trace = Trace(t, 0.0, 0.0, 0.0, (0.0,) * 6, 0.0, 0.0, 0.0, self.reference.at(t))
        return Command(t, 0.0, Mode.OFF, self.faults(t), trace)

"""The controller as a pure object: timestamped values in, commands with their trace out.

The daemon calls it from bus frames and its own deadlines; the offline study calls it from
a simulated plant and a simulated clock. Nothing here reads a clock, a bus or a file, so the
two run the same code and a number in a study table is a number of the shipped controller.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from . import compensation, safety, strategies
from .answer import Answer, Plan
from .design import Command, ControllerDesign, ControllerSettings, TickResult, Trace
from .estimator import SwitchedKalman
from .latches import Latch
from .model import PlantParams
from .outcomes import Outcomes
from .predictor import Predictor
from .reference import ReferenceModel
from .safety import Fault, Mode
from .sdc import SDCState
from .supervisor import Supervisor, faults as rule_faults
from .timing_aware import HoldPredictor

FALLBACK = strategies.FeedForward()  # the law while feedback is not allowed (safety.feedback_allowed)

# After an encoder dropout up to this long, the model carries the estimate across the gap and
# the SDC keeps its state; after a longer one both start afresh. Restarting both after a short
# gap kicked the settling plant: -3.7 N in one step for a 25 ms gap at 3 s (sim, `none`).
RESUME_WITHIN = 0.5  # s
# The samples kept for a tick the loop comes to late: more than a period at the encoder's 1 kHz
# (a tick later than that is skipped as an overrun)
SAMPLES_KEPT = 128


@dataclass
class ControllerState:
    """What a running controller has learnt. It means the same under any design (the state
    basis does not change with the numbers), so a reload at a period boundary is
    `Controller(new_design, old.state())`: no estimator restart, no drop to feed-forward."""

    # the recent samples (t, X_B): a tick decides on the one at its own instant t_k, however late
    # the loop comes to it (tick)
    samples: deque = field(default_factory=lambda: deque(maxlen=SAMPLES_KEPT))
    demand_t: float | None = None
    demand: float = 0.0
    # before the first demand frame, the force that held the body where it was first measured
    # (t, F = K_B X_B): the actuator's force until a demand is heard, and the one that ramps to
    # zero if none comes. Acting on 0 N instead kicked a service started at rest on target:
    # -4.8 N two updates later and a 4 Hz ring still +-0.02 N 1.2 s on (tests/test_daemon.py).
    rest: tuple[float, float] | None = None
    outcomes: Outcomes = field(default_factory=Outcomes)  # the commands sent and what became of them
    last_u: float | None = None
    tick: TickResult | None = None
    tick_valid: bool = False
    # the parts' own states, filled in by Controller.state(): the Kalman filter (t, x, P), the
    # SDC's x_c, the target (t, r, dr, target), the hold predictor (HoldPredictor.learnt) and
    # the supervisor (its evidence goes on under new thresholds)
    filter: tuple[float | None, np.ndarray, np.ndarray] | None = None
    sdc_x: np.ndarray | None = None
    reference: tuple[float | None, float, float, float] | None = None
    holds: tuple[float, float | None, float | None, float] | None = None
    supervisor: Supervisor | None = None

    @property
    def encoder_t(self) -> float | None:
        """The last valid sample's instant."""
        return self.samples[-1][0] if self.samples else None

    def demand_at(self, t: float, limits: safety.Limits) -> float:
        """The demand in force at t: the last demand frame's, or before the first, the rest's."""
        if self.demand_t is None and self.rest is not None:
            return safety.effective_demand(self.rest[1], self.rest[0], t, limits)
        return safety.effective_demand(self.demand, self.demand_t, t, limits)

    def sample_at(self, t: float) -> tuple[float, float] | None:
        """The latest sample (t, X_B) taken at or before t, of those kept."""
        for sample in reversed(self.samples):
            if sample[0] <= t:
                return sample
        return None


class Controller:
    def __init__(self, design: ControllerDesign, state: ControllerState | None = None):
        self.design = design
        self.plant, self.settings = design.plant, design.settings
        self.sdc = SDCState(design.sdc)
        self.estimator = SwitchedKalman(self.plant, self.settings.estimator)
        self.predictor = Predictor(self.plant, self.settings.predict_step)
        self.reference = ReferenceModel(self.plant.K_B, self.settings.reference_frequency)
        self.holds = HoldPredictor(self.settings.timing)
        self.supervisor = Supervisor(self.settings.supervisor)
        self._law, self._spec = design.law, strategies.spec(design.settings.strategy)
        self._s = ControllerState()
        self._plan: Plan | None = None  # prepare(); None once an input, a tick or a settle changed the state
        if state is not None:
            self._restore(state)

    @classmethod
    def from_settings(cls, plant: PlantParams, settings: ControllerSettings) -> "Controller":
        return cls(ControllerDesign.solve(plant, settings))

    def state(self) -> ControllerState:
        """A copy of everything learnt so far, for a controller of another design to carry on."""
        est, ref = self.estimator, self.reference
        return replace(self._s, outcomes=self._s.outcomes.copy(), samples=self._s.samples.copy(),
                       filter=(est.t, est.x.copy(), est.P.copy()), sdc_x=self.sdc.x.copy(),
                       reference=(ref.t, ref.r, ref.dr, ref.target), holds=self.holds.learnt(),
                       supervisor=self.supervisor.copy())

    def _restore(self, s: ControllerState) -> None:
        self._s = replace(s, outcomes=s.outcomes.copy(), samples=s.samples.copy(), filter=None, sdc_x=None,
                          reference=None, holds=None, supervisor=None)
        if s.supervisor is not None:
            self.supervisor.carry(s.supervisor)
        if s.filter is not None:
            self.estimator.t, x, p = s.filter
            self.estimator.x, self.estimator.P = x.copy(), p.copy()
        if s.sdc_x is not None:
            self.sdc.x = s.sdc_x.copy()
        if s.reference is not None:
            ref = self.reference
            ref.t, ref.r, ref.dr, ref.target = s.reference
        if s.holds is not None:
            self.holds.resume(s.holds)

    # --- inputs -----------------------------------------------------------------------
    def encoder(self, t: float, x_b: float) -> bool:
        """A valid body-position sample. Returns False for one not newer than the last."""
        self._plan = None
        last = self._s.encoder_t
        if last is not None and t <= last:
            return False
        stale = not safety.fresh(last, t, self.settings.limits.encoder_timeout)
        if not self.estimator.initialised or (stale and t - last > RESUME_WITHIN):
            # first sample, or back after a long dropout: the old estimate means nothing now.
            # Filter and target both start from the body at rest where it is measured
            # (F = K_B X_B); the target then follows the demand from there. Starting the
            # target on the demand instead depended on whether the first demand frame had
            # been learnt yet (a ramped-down 0 N left repeated soak runs 4x worse).
            self.estimator.reset(t, x_b)
            self.sdc.reset()
            self.reference.reset(t, self.plant.K_B * x_b)
            self._s.samples.clear()
            if self._s.demand_t is None:
                self._s.rest = (t, self.plant.K_B * x_b)
            self._s.tick_valid = False
        elif stale:  # back after a short dropout: re-initialise the filter from the model's guess
            self.estimator.resume(t, x_b, self.applied_force(t))
            self._s.tick_valid = False
        else:
            self.estimator.step(t, x_b, self.applied_force(t))
        self._s.samples.append((t, x_b))
        self._s.outcomes.latches.forget_before(t)  # only the filter's time never goes back: see forget_before
        self.supervisor.sample(t, x_b - self.reference.at(t))
        return True

    def demand(self, t: float, force: float) -> None:
        self._plan = None
        self._s.demand_t, self._s.demand = t, force
        self.reference.demand(t, force)

    # --- state ------------------------------------------------------------------------
    def demand_at(self, t: float) -> float:
        return self._s.demand_at(t, self.settings.limits)

    def applied_force(self, t: float) -> float:
        """The force the actuator holds at t: its reports, else the controller's own commands."""
        u = self._s.outcomes.latches.at(t)
        return self.demand_at(t) if u is None else u

    def predicted_state(self, t: float):
        """The model's state at t from the filter's estimate, under the forces the actuator held
        (each latched command from its instant on)."""
        t_from, x = self.estimator.t, self.estimator.x
        u = self.applied_force(t_from)
        for t_latch, u_next in zip(*self._s.outcomes.latches.after(t_from)):
            if t_latch >= t:
                break
            x = self.predictor.state(x, u, t_from, t_latch)
            t_from, u = t_latch, u_next
        return self.predictor.state(x, u, t_from, t)

    def mode(self, t: float) -> Mode:
        return safety.mode(self._s.encoder_t, t, self.settings.limits)

    def faults(self, t: float) -> Fault:
        return (safety.input_faults(self._s.encoder_t, self._s.demand_t, t, self.settings.limits)
                | rule_faults(self.supervisor.active()))

    # --- what became of the commands (outcomes.py) -------------------------------------------
    def answered(self, event: int, t_trigger: float, t_sent: float) -> None:
        """The answer to the trigger received at t_trigger went out at t_sent: without actuator
        reports, all the controller knows of the update."""
        self._plan = None
        self.supervisor.answered(t_sent, t_sent - t_trigger)
        verdict = self._s.outcomes.answered(event, t_trigger, t_sent, self.settings.supervisor.latch_window)
        if verdict is not None:
            if verdict.missed:
                self._missed(verdict.planned)
            self.supervisor.outcome(t_sent, missed=verdict.missed, late=verdict.late)

    def actuator(self, t: float, event: int, u: float, latch: Latch) -> None:
        """The actuator's report at t of the update of trigger `event`: the force it applies and
        how it took that update."""
        self._plan = None
        planned = self._s.outcomes.reported(t, event, u, latch)
        if planned is not None and latch == Latch.MISSED:
            self._missed(planned, u)
        self.supervisor.outcome(t, missed=latch == Latch.MISSED, late=latch == Latch.LATE)

    def _missed(self, planned: float, held: float | None = None) -> None:
        now_held = self._s.outcomes.missed(planned, held, self.demand_at(planned))
        if now_held is not None:
            self._s.last_u = now_held

    def lost(self, t: float, frames: int) -> None:
        """Frames lost on the way in (alive-counter gaps, the kernel's drops) since the last call."""
        self._plan = None
        self.supervisor.lost(t, frames)

    # --- the period -------------------------------------------------------------------
    def tick(self, t_k: float) -> TickResult:
        """SDC step at t_k: u(k) from the sample at t_k, u(k+1) from the model prediction.

        The SDC is a discrete-time law on e(k) = X_B(t_k) - r(t_k). A loop that comes to its
        deadline late has learnt samples taken after t_k (the daemon drains its socket first);
        deciding on the latest of them would feed the SDC a body position from up to a period
        ahead of its time."""
        self._plan = None
        h = self.settings.period
        u_ff = self.demand_at(t_k)
        r = self.reference.at(t_k)
        sample = self._s.sample_at(t_k)
        mode = safety.mode(sample[0] if sample else None, t_k, self.settings.limits)
        if mode is not Mode.ACTIVE:
            self._s.tick_valid = False
            self._s.tick = TickResult(t_k, u_ff, self.demand_at(t_k + h), r, mode)
            return self._s.tick
        u_k = u_ff + self.sdc.step(sample[1] - r)
        y_next = self.predictor.body_position(self.estimator.x, u_k, self.estimator.t, t_k + h)
        u_k1 = self.demand_at(t_k + h) + self.sdc.peek(y_next - self.reference.at(t_k + h))
        self._s.tick = TickResult(t_k, u_k, u_k1, r, mode)
        self._s.tick_valid = True
        return self._s.tick

    def update(self, t: float, crank_angle: float | None = None, engine_speed: float | None = None,
               event: int | None = None) -> Command:
        """The command for an actuator update that latches at t (t* = t - t_k). The trigger's
        crank angle (deg) and engine speed (rpm), when given, say how long it will be held; its
        Event names the update in the actuator's report of it."""
        return self.settle(self.answer(t, crank_angle, engine_speed), event)

    def answer(self, t: float, crank_angle: float | None = None, engine_speed: float | None = None) -> Answer:
        """An update's command and no more: what has to be known before it is sent. The daemon
        sends it, then settles it; update() is the two in one, so the offline loop and a replay
        compute what the service sent, in the same order."""
        p = self.prepare()
        tick = p.tick
        mode = safety.mode(p.encoder_t, t, self.settings.limits)
        s = 0.0 if tick is None else min(max((t - tick.t_k) / self.settings.period, 0.0), 1.0)
        demand = self.demand_at(t)
        law = p.law if safety.feedback_allowed(mode, p.tick_valid) else FALLBACK
        hold = spread = math.nan
        if law.timed:
            hold = self.holds.predict(crank_angle, engine_speed)
            self.holds.observe(t, hold)
            spread = self.holds.spread
        u_comp = law.command(strategies.AtUpdate(t, 0.0 if tick is None else tick.u_k,
                                                 0.0 if tick is None else tick.u_k1, s, p.v, hold, demand,
                                                 lambda: self.reference.state(t), spread, p.miss_share,
                                                 lambda: self.predicted_state(t)))
        capped = False
        if law is not FALLBACK and self._spec.feedback:  # a law without feedback (the excitation keeps its own envelope)
            u_comp, capped = self.supervisor.allow(p.degrade, u_comp, demand)
        u, limited = safety.limit(u_comp, self._s.last_u, self.settings.limits)
        return Answer(t, u, mode, s, hold, u_comp, limited, capped, crank_angle, engine_speed, p)

    def settle(self, a: Answer, event: int | None = None) -> Command:
        """The rest of an update once its command is on its way: the hold of a law that did not
        read it predicted and observed, the supervisor told of the limit, the command booked for
        its outcome (Event `event`), its trace."""
        p, t, hold = a.plan, a.t, a.hold
        if math.isnan(hold):
            hold = self.holds.predict(a.crank_angle, a.engine_speed)
            self.holds.observe(t, hold)
        self.supervisor.limited(t, bool(a.limited), a.capped)
        self._s.last_u = a.u
        self._s.outcomes.sent(t, a.u, event)
        self._plan = None
        tick = p.tick
        t_k = t if tick is None else tick.t_k
        trace = Trace(t_k, t - t_k, a.s, p.v, compensation.rule_weights(a.s, p.v),
                      a.u_comp if tick is None else tick.u_k, a.u_comp if tick is None else tick.u_k1, a.u_comp,
                      self.reference.at(t), hold, p.degrade)
        return Command(t, a.u, a.mode, self.faults(t) | a.limited, trace)

    def prepare(self) -> Plan:
        """What an answer needs of the state, worked out once per change of it (the plan kept
        while the state has not changed). The daemon calls this when the loop has nothing to do,
        so that a trigger finds it ready."""
        if self._plan is not None:
            return self._plan
        sup = self.supervisor
        # while updates are being missed, the SDC's own observer (which assumes its commands
        # were applied) is not to be trusted: the held-input state feedback on the filter's
        # estimate, which integrates the forces really held, takes over (supervisor.py)
        # (and stays the law that a gentler mode on top of it backs off); open loop stays open
        law = self.design.held if sup.plans_for_misses() and self._spec.feedback else self._law
        v = min(abs(self.estimator.body_speed) / self.settings.v_max, 1.0) if self.estimator.initialised else 0.0
        self._plan = Plan(self._s.encoder_t, self._s.tick, self._s.tick_valid, v, law, sup.degrade(), sup.miss_share())
        return self._plan

    def off(self, t: float) -> Command:
        """The last word before the service stops: zero force, mode off."""
        trace = Trace(t, 0.0, 0.0, 0.0, (0.0,) * 6, 0.0, 0.0, 0.0, self.reference.at(t))
        return Command(t, 0.0, Mode.OFF, self.faults(t), trace)

"""What became of a command: the actuator's report, or the controller's own inference from its
answer time when there is none. Both correct the force history that the estimator, the
predictor and timing_aware integrate (service/control/latches.py)."""
import numpy as np
import pytest

from ptdamp.service.control import strategies
from ptdamp.service.control.controller import Controller
from ptdamp.service.control.outcomes import FEEDBACK_SILENT
from ptdamp.service.control.design import ControllerSettings
from ptdamp.service.control.latches import Latch, Latches

LATCH_DELAY, WINDOW = 0.002, 0.005  # the shipped [actuator] contract


def feed(c: Controller, t0: float, t1: float, x_b: float = -0.02, demand: float = -3.0) -> None:
    for t in np.arange(t0, t1, 0.001):
        c.encoder(float(t), x_b)
        if round(t * 1000) % 10 == 0:
            c.demand(float(t), demand)
        if round(t * 1000) % 30 == 0:
            c.tick(float(t))


@pytest.fixture
def ctrl(plant):
    c = Controller.from_settings(plant, ControllerSettings())
    feed(c, 0.0, 0.2)
    feed(c, 0.2, 0.3, x_b=-0.017)  # 3 mm off target (inside the envelope): commands differ from the demand
    return c


def answer(c: Controller, t_trig: float, event: int, latency: float):
    cmd = c.update(t_trig + LATCH_DELAY, event=event)
    c.answered(event, t_trig, t_trig + latency)
    return cmd


# --- the history itself ---------------------------------------------------------------------
def test_the_force_before_a_latch_is_known_while_it_is_kept():
    h = Latches([0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    assert h.before(0.2) == 1.0 and h.before(0.1) is None
    h.forget_before(0.35)
    assert h.t == [0.2, 0.3] and h.before(0.3) == 2.0  # one more than the force held is kept


def test_a_missed_latch_holds_the_given_force_from_its_instant():
    h = Latches([0.1, 0.2], [1.0, 2.0])
    assert h.missed(0.2, held=1.0) and h.at(0.25) == 1.0 and h.at(0.15) == 1.0
    assert not h.missed(0.25, held=0.0)  # no latch planned then


def test_a_late_latch_moves_the_command_to_its_real_instant():
    h = Latches([0.1, 0.2], [1.0, 2.0])
    assert h.latched(0.2, 0.204)
    assert h.at(0.203) == 1.0 and h.at(0.204) == 2.0
    assert not h.latched(0.2, 0.205)  # already corrected: no such planned instant any more


# --- inferred from the controller's own answer time ----------------------------------------------
def test_without_reports_an_answer_past_the_window_is_a_miss(ctrl):
    before = ctrl.applied_force(0.29)
    cmd = answer(ctrl, 0.30, 7, WINDOW + 0.001)
    assert cmd.u != before and ctrl.applied_force(0.31) == before  # the actuator held what it had
    assert ctrl.supervisor.counts["missed"] == 1


def test_without_reports_an_answer_past_the_latch_instant_latches_on_arrival(ctrl):
    cmd = answer(ctrl, 0.30, 7, LATCH_DELAY + 0.002)
    assert cmd.u != -3.0
    assert ctrl.applied_force(0.3035) != cmd.u and ctrl.applied_force(0.304) == cmd.u
    assert ctrl.supervisor.counts["late"] == 1 and ctrl.supervisor.counts["missed"] == 0


def test_without_reports_an_answer_in_time_changes_nothing(ctrl):
    cmd = answer(ctrl, 0.30, 7, 0.0003)
    assert ctrl.applied_force(0.302) == cmd.u and sum(ctrl.supervisor.counts.values()) == 0


# --- reported by the actuator ------------------------------------------------------------------------
def test_a_reported_miss_holds_the_reported_force(ctrl):
    answer(ctrl, 0.30, 7, 0.0003)
    ctrl.actuator(0.305, 7, -2.5, latch=Latch.MISSED)
    assert ctrl.applied_force(0.306) == -2.5 and ctrl.supervisor.counts["missed"] == 1


def test_a_reported_latch_records_the_force_really_applied(ctrl):
    cmd = answer(ctrl, 0.30, 7, 0.0003)
    ctrl.actuator(0.302, 7, cmd.u + 0.004, latch=Latch.ON_TIME)  # the ECU's own rounding
    assert ctrl.applied_force(0.302) == pytest.approx(cmd.u + 0.004)


def test_a_reported_late_latch_starts_at_the_report(ctrl):
    cmd = answer(ctrl, 0.30, 7, 0.0003)
    before = ctrl.applied_force(0.299)
    assert before != cmd.u
    ctrl.actuator(0.304, 7, cmd.u, latch=Latch.LATE)
    assert ctrl.applied_force(0.303) == before and ctrl.applied_force(0.304) == cmd.u
    assert ctrl.supervisor.counts["late"] == 1


def test_while_reports_come_the_answer_time_is_not_used_to_guess(ctrl):
    answer(ctrl, 0.30, 7, 0.0003)
    ctrl.actuator(0.302, 7, -3.0, latch=Latch.ON_TIME)
    cmd = answer(ctrl, 0.34, 8, WINDOW + 0.001)  # late by its own clock, but the ECU will say
    assert ctrl.applied_force(0.343) == cmd.u and ctrl.supervisor.counts["missed"] == 0
    # ... until the reports have been silent for FEEDBACK_SILENT
    t = 0.302 + FEEDBACK_SILENT + 0.01
    feed(ctrl, 0.343, t)
    answer(ctrl, t, 9, WINDOW + 0.001)
    assert ctrl.supervisor.counts["missed"] == 1


def test_a_report_of_an_unknown_event_is_counted_but_changes_no_force(ctrl):
    cmd = answer(ctrl, 0.30, 7, 0.0003)
    ctrl.actuator(0.305, 99, 10.0, latch=Latch.MISSED)
    assert ctrl.applied_force(0.306) == cmd.u and ctrl.supervisor.counts["missed"] == 1


def test_after_a_reported_miss_the_next_command_is_slew_limited_against_the_held_force(plant):
    from ptdamp.service.control.safety import Limits
    c = Controller.from_settings(plant, ControllerSettings(limits=Limits(slew=0.5)))
    feed(c, 0.0, 0.3)
    first = answer(c, 0.30, 7, 0.0003)
    c.actuator(0.305, 7, first.u - 10.0, latch=Latch.MISSED)  # the actuator held a force 10 N away
    nxt = answer(c, 0.34, 8, 0.0003)
    assert abs(nxt.u - (first.u - 10.0)) <= 0.5 + 1e-9


def test_the_estimate_follows_the_applied_force_not_the_commanded_one(plant):
    """Two controllers fed the same samples; one is told its commands were missed (the force
    stayed at the demand): their predictions of the body part as the forces they integrate do."""
    told, untold = (Controller.from_settings(plant, ControllerSettings()) for _ in range(2))
    for c in (told, untold):
        feed(c, 0.0, 0.3)
    for k, t in enumerate(np.arange(0.30, 0.60, 0.04)):
        for c in (told, untold):
            answer(c, float(t), k, 0.0003)
        told.actuator(float(t) + WINDOW, k, -3.0, latch=Latch.MISSED)
    assert all(told.applied_force(float(t)) == -3.0 for t in np.arange(0.31, 0.6, 0.01))
    assert any(untold.applied_force(float(t)) != -3.0 for t in np.arange(0.31, 0.6, 0.01))
    assert told.predicted_state(0.7)[0] != pytest.approx(untold.predicted_state(0.7)[0], abs=1e-7)


# --- the supervisor's degraded modes in the controller --------------------------------------------
def _miss_many(c: Controller, t0: float, n: int, latency: float = 0.0003, every: int = 2) -> float:
    """n updates 40 ms apart, every `every`-th missed and the others latched on time: every
    other one keeps the hold under the held rule's trip, every one is a hold that trips it."""
    t = t0
    for k in range(n):
        cmd = answer(c, t, k % 256, latency)
        if k % every == 0:
            c.actuator(t + WINDOW, k % 256, -3.0, latch=Latch.MISSED)
        else:
            c.actuator(t + LATCH_DELAY, k % 256, cmd.u, latch=Latch.ON_TIME)
        t += 0.04
        feed(c, t - 0.04 + 0.001, t, x_b=-0.017)
    return t


@pytest.mark.parametrize("strategy", ["none", "six_rule", "timing_aware"])
def test_while_updates_are_missed_every_feedback_strategy_runs_the_held_input_law(plant, strategy):
    c = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
    feed(c, 0.0, 0.2)
    feed(c, 0.2, 0.3, x_b=-0.017)
    t = _miss_many(c, 0.30, 20)
    assert c.supervisor.active() == ("timing",)
    cmd = c.update(t + LATCH_DELAY, event=200)
    r, dr = c.reference.state(t + LATCH_DELAY)
    x, force = c.predicted_state(t + LATCH_DELAY), c.demand_at(t + LATCH_DELAY)

    def held_law(missed):
        return c.design.held.law.command(x, force, r, dr, cmd.trace.hold, c.holds.spread, missed)
    # half the updates missed: the gain is planned for the share, the table's last level (50 %)
    assert c.supervisor.miss_share() == 0.5
    assert cmd.trace.degrade == 1 and cmd.u == pytest.approx(held_law(0.5)) == pytest.approx(held_law(1.0))
    assert abs(held_law(0.0) - cmd.u) > 0.1  # the gain for no misses would ask for another force


@pytest.mark.parametrize("strategy", ["none", "six_rule", "timing_aware"])
def test_while_updates_are_missed_the_held_input_law_stays_within_authority_of_the_demand(plant, strategy):
    """15 mm off target (inside the envelope) with the timing rule holding: the held-input law
    asks for more than `authority` beyond the demand, and the command is the demand plus it."""
    c = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
    feed(c, 0.0, 0.2)
    feed(c, 0.2, 0.3, x_b=-0.017)
    t = _miss_many(c, 0.30, 20)
    feed(c, t, t + 0.1, x_b=-0.005)
    t += 0.1
    assert c.supervisor.active() == ("timing",)
    cmd = c.update(t + LATCH_DELAY, event=200)
    r, dr = c.reference.state(t + LATCH_DELAY)
    x, force = c.predicted_state(t + LATCH_DELAY), c.demand_at(t + LATCH_DELAY)
    law = c.design.held.law.command(x, force, r, dr, cmd.trace.hold, c.holds.spread, c.supervisor.miss_share())
    authority = c.settings.supervisor.authority
    assert abs(law - force) > authority + 1.0
    assert cmd.trace.degrade == 1 and abs(cmd.u - force) == pytest.approx(authority)
    assert np.sign(cmd.u - force) == np.sign(law - force) and c.supervisor.counts["capped"] >= 1


@pytest.mark.parametrize("strategy", ["none", "six_rule", "timing_aware"])
def test_a_force_held_past_held_trip_gives_the_feedback_up_until_two_latches_in_a_row(plant, strategy):
    """Every update missed: once one is missed 0.2 s after the first report the commands are
    the demand, and the feedback comes back once two updates in a row have latched. Six misses
    are too short a history for the timing rule: the held rule alone acts."""
    c = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
    feed(c, 0.0, 0.2)
    feed(c, 0.2, 0.3, x_b=-0.017)
    t = _miss_many(c, 0.30, 6, every=1)
    assert c.supervisor.active() == ("held",)
    cmd = answer(c, t, 100, 0.0003)
    assert cmd.trace.degrade == 3 and cmd.u == c.demand_at(t + LATCH_DELAY)
    c.actuator(t + LATCH_DELAY, 100, cmd.u, latch=Latch.ON_TIME)
    assert "held" in c.supervisor.active()  # one latch is not enough
    t += 0.04
    feed(c, t - 0.04 + 0.001, t, x_b=-0.017)
    cmd = answer(c, t, 101, 0.0003)
    assert cmd.u == c.demand_at(t + LATCH_DELAY)
    c.actuator(t + LATCH_DELAY, 101, cmd.u, latch=Latch.ON_TIME)
    assert "held" not in c.supervisor.active() and c.supervisor.trips["held"] == 1
    t += 0.04
    feed(c, t - 0.04 + 0.001, t, x_b=-0.017)
    cmd = answer(c, t, 102, 0.0003)
    assert cmd.trace.degrade == 0 and abs(cmd.u - c.demand_at(t + LATCH_DELAY)) > 0.01


@pytest.mark.parametrize("strategy", ["none", "six_rule"])
def test_a_starved_service_backs_off_the_held_input_law_not_its_own(plant, strategy):
    """A service that answers late (the latency rule) while its updates are missed (the timing
    rule), as one starved of its CPU does: gentle applies on top, and what it backs off towards
    the feed-forward is the held-input law, not the strategy's SDC with its wound-up observer."""
    c = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
    feed(c, 0.0, 0.2)
    feed(c, 0.2, 0.3, x_b=-0.017)
    t = _miss_many(c, 0.30, 20, latency=0.9 * WINDOW)
    assert set(c.supervisor.active()) == {"timing", "latency"}
    cmd = c.update(t + LATCH_DELAY, event=200)
    r, dr = c.reference.state(t + LATCH_DELAY)
    x, force = c.predicted_state(t + LATCH_DELAY), c.demand_at(t + LATCH_DELAY)
    held = c.design.held.law.command(x, force, r, dr, cmd.trace.hold, c.holds.spread, 1.0)
    tick = c._s.tick
    own = c._law.command(strategies.AtUpdate(t + LATCH_DELAY, tick.u_k, tick.u_k1, cmd.trace.s, cmd.trace.v,
                                             cmd.trace.hold, force, lambda: (r, dr), c.holds.spread,
                                             c.supervisor.miss_share(), lambda: x))
    gentle = c.settings.supervisor.gentle_gain
    assert cmd.trace.degrade == 2 and cmd.u == pytest.approx(force + gentle * (held - force))
    assert abs(own - held) > 0.02  # the strategy's own law asks for another force: the check tells them apart


@pytest.mark.parametrize("strategy", ["none", "six_rule", "timing_aware"])
def test_a_service_that_misses_its_own_window_commands_the_feed_forward(plant, strategy):
    c = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
    feed(c, 0.0, 0.2)
    feed(c, 0.2, 0.3, x_b=-0.017)
    t = _miss_many(c, 0.30, 20, latency=1.01 * WINDOW)
    assert "starved" in c.supervisor.active()
    cmd = c.update(t + LATCH_DELAY, event=200)
    assert cmd.trace.degrade == 3 and cmd.u == c.demand_at(t + LATCH_DELAY) == -3.0


def test_open_loop_stays_open_loop_whatever_is_missed(plant):
    c = Controller.from_settings(plant, ControllerSettings(strategy="open_loop"))
    feed(c, 0.0, 0.3, x_b=-0.017)
    t = _miss_many(c, 0.30, 20)
    assert c.update(t + LATCH_DELAY, event=200).u == c.demand_at(t + LATCH_DELAY)


@pytest.mark.study
def test_reports_cut_the_filters_error_after_a_miss():
    """`python -m ptdamp.sim.miss_estimate` (cases 3 and 7, 3 seeds): over the 100 ms after each
    missed latch instant the body position is known to the encoder's 2.3 um either way (the
    encoder pins it), but the engine's position, on which the wrong force acts first, was off by
    1034 um rms under miss30 and 956 um under bursts without reports, 298 and 498 um with them
    (99 um over fault-free runs). Bursts keep more: a run of five misses lets the force go
    (command_timeout) at an instant no report names. The bounds leave a third of the measured
    ratios (0.29, 0.52) as margin."""
    from ptdamp.options import DEFAULT_CONFIG
    from ptdamp.service.config import load
    from ptdamp.sim.miss_estimate import after_misses

    cfg = load(DEFAULT_CONFIG)
    for fault, most in (("miss30", 0.4), ("burst", 0.7)):
        without, with_reports = (after_misses(cfg, fault, fb) for fb in (False, True))
        assert with_reports.misses == without.misses > 100
        assert with_reports.x_e_um < most * without.x_e_um
        assert with_reports.x_b_um == pytest.approx(without.x_b_um, rel=0.05)

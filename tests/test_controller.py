"""The Controller driven by calls only: modes, timeouts, limits and its trace."""
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.service.control.controller import Controller
from ptdamp.service.control.design import ControllerDesign, ControllerSettings
from ptdamp.service.control.safety import Fault, Limits, Mode, effective_demand, limit
from ptdamp.service.control.supervisor import SupervisorSettings


def feed(ctrl, t0, t1, x_b=-0.02, force=-3.0, h=0.03, encoder=True, demand=True):
    """1 kHz encoder, 100 Hz demand and SDC ticks from t0 to t1 (ms grid)."""
    last = None
    for i in range(int(round(t0 * 1000)), int(round(t1 * 1000))):
        t = i / 1000
        if encoder:
            ctrl.encoder(t, x_b)
        if demand and i % 10 == 0:
            ctrl.demand(t, force)
        if i % int(round(h * 1000)) == 0:
            last = ctrl.tick(t)
    return last


@pytest.fixture
def ctrl(plant):
    return Controller.from_settings(plant, ControllerSettings())


def test_at_rest_on_target_commands_the_demand(ctrl):
    feed(ctrl, 0.0, 0.5)
    cmd = ctrl.update(0.512)
    assert cmd.mode is Mode.ACTIVE and cmd.faults == Fault.NONE
    assert cmd.u == pytest.approx(-3.0, abs=0.05)
    assert 0 <= cmd.trace.s <= 1 and cmd.trace.t_k == pytest.approx(0.48)
    assert cmd.trace.t_star == pytest.approx(0.032)


def test_encoder_timeout_falls_back_and_recovers_with_a_fresh_estimate(ctrl):
    feed(ctrl, 0.0, 0.3)
    converged_speed_var = ctrl.estimator.P[3, 3]
    feed(ctrl, 0.3, 0.4, encoder=False)  # encoder silent for 100 ms, timeout 20 ms
    cmd = ctrl.update(0.395)
    assert cmd.mode is Mode.FALLBACK and cmd.faults & Fault.ENCODER_TIMEOUT
    assert cmd.u == pytest.approx(-3.0)  # demand feed-forward only
    # the stream resumes with the body elsewhere: the filter is re-initialised (its covariance
    # starts afresh) and its estimate starts at the measured position, to within a count
    ctrl.encoder(0.4, -0.015)
    assert ctrl.estimator.x[0] == pytest.approx(-0.015, abs=1e-5)
    assert ctrl.estimator.P[3, 3] > 10 * converged_speed_var
    feed(ctrl, 0.401, 0.5, x_b=-0.015)
    cmd = ctrl.update(0.49)
    assert cmd.mode is Mode.ACTIVE and not cmd.faults & Fault.ENCODER_TIMEOUT


def test_demand_timeout_ramps_to_zero(ctrl):
    feed(ctrl, 0.0, 0.3)
    feed(ctrl, 0.3, 0.6, demand=False)
    lim = ctrl.settings.limits
    # last demand at 0.29 s; ramp starts at 0.39 s at 20 N/s
    assert ctrl.demand_at(0.39) == pytest.approx(-3.0)
    assert ctrl.demand_at(0.49) == pytest.approx(-3.0 + lim.demand_ramp * 0.1)
    assert ctrl.demand_at(5.0) == 0.0
    assert ctrl.faults(0.5) & Fault.DEMAND_TIMEOUT


def test_a_start_before_the_first_demand_acts_on_the_force_that_holds_the_body(ctrl):
    """Started at rest on target, with a trigger before the first demand frame (the service's
    bus opened between two of them), every command is the force that holds the body where it
    is, and nothing rings: acting on 0 N for that update kicked the loop to -4.8 N two updates
    later and left it ringing +-0.02 N a second on (seen in tests/test_daemon.py)."""
    ctrl.encoder(0.0, -0.02)
    assert ctrl.demand_at(0.003) == pytest.approx(-3.0)  # F = K_B X_B
    assert ctrl.faults(0.003) & Fault.DEMAND_TIMEOUT  # it is still not a demand heard
    us = [ctrl.update(0.003).u]
    ctrl.encoder(0.001, -0.02)
    feed(ctrl, 0.005, 0.006)  # the first demand
    for k in range(40):  # 1.5 s, one update every 37 ms
        feed(ctrl, 0.006 + 0.037 * k, 0.006 + 0.037 * (k + 1))
        us.append(ctrl.update(0.006 + 0.037 * (k + 1) - 0.0005).u)
    assert np.allclose(us, -3.0, atol=1e-9), us


def test_a_demand_never_heard_ramps_to_zero_from_the_force_at_rest(ctrl):
    lim = ctrl.settings.limits
    feed(ctrl, 0.0, 0.5, demand=False)
    assert ctrl.demand_at(lim.demand_timeout) == pytest.approx(-3.0)
    assert ctrl.demand_at(lim.demand_timeout + 0.05) == pytest.approx(-3.0 + lim.demand_ramp * 0.05)
    assert ctrl.demand_at(5.0) == 0.0


def test_a_tick_decides_on_the_sample_at_its_instant_whatever_came_in_after(plant):
    """Two controllers see the same moving body; one ticks on time, the other only after it has
    learnt 12 ms of later samples (a late loop drains its socket first). Their u(k) and mode
    are the same: the SDC's e(k) is X_B(t_k) - r(t_k)."""
    on_time, late = (Controller.from_settings(plant, ControllerSettings()) for _ in range(2))
    x_b = lambda t: -0.02 + 0.004 * np.sin(2 * np.pi * 4.0 * t)  # the 4 Hz shuffle, 4 mm
    for c in (on_time, late):
        for i in range(300):
            c.encoder(i / 1000, x_b(i / 1000))
            if i % 10 == 0:
                c.demand(i / 1000, -3.0)
            if i % 30 == 0 and i:
                c.tick(i / 1000)
    for k in range(10):
        t_k = 0.3 + 0.03 * k
        for i in range(int(round(t_k * 1000)) + 1, int(round(t_k * 1000)) + 13):
            late.encoder(i / 1000, x_b(i / 1000))
        a, b = on_time.tick(t_k), late.tick(t_k)
        assert b.mode is a.mode is Mode.ACTIVE and b.u_k == a.u_k, k
        for i in range(int(round(t_k * 1000)) + 1, int(round(t_k * 1000)) + 31):
            on_time.encoder(i / 1000, x_b(i / 1000))
            if i > int(round(t_k * 1000)) + 12:
                late.encoder(i / 1000, x_b(i / 1000))


def test_open_loop_sends_the_demand(plant):
    c = Controller.from_settings(plant, ControllerSettings(strategy="open_loop"))
    feed(c, 0.0, 0.2, x_b=-0.018)  # off target: feedback would act, open loop must not
    assert c.update(0.19).u == -3.0


def test_commands_are_slew_limited_and_clamped(plant):
    # without the supervisor, whose envelope rule would take 10 mm off target for divergence
    settings = ControllerSettings(limits=Limits(u_min=-4.0, u_max=4.0, slew=0.5),
                                  supervisor=SupervisorSettings(enabled=False))
    c = Controller.from_settings(plant, settings)
    feed(c, 0.0, 0.2)
    c.update(0.19)
    feed(c, 0.2, 0.3, x_b=-0.01)  # 10 mm off target: a big feedback command
    cmd = c.update(0.29)
    assert cmd.faults & Fault.SLEW_LIMITED
    assert abs(cmd.u - (-3.0)) <= 0.5 + 1e-9
    us = [c.update(0.29 + 0.001 * i).u for i in range(1, 40)]
    assert all(-4.0 <= u <= 4.0 for u in us) and np.all(np.abs(np.diff(us)) <= 0.5 + 1e-9)


def test_limit_and_effective_demand_functions():
    lim = Limits(u_min=-1, u_max=1, slew=0.3, demand_timeout=0.1, demand_ramp=10)
    assert limit(0.9, 0.8, lim) == (0.9, Fault.NONE)
    assert limit(1.1, 0.9, lim) == (1.0, Fault.CLAMPED)
    assert limit(2.0, 0.9, lim) == (1.0, Fault.CLAMPED | Fault.SLEW_LIMITED)
    assert limit(-1.0, 0.5, lim) == (pytest.approx(0.2), Fault.SLEW_LIMITED)
    assert effective_demand(3.0, None, 1.0, lim) == 0.0
    assert effective_demand(-3.0, 0.0, 0.15, lim) == pytest.approx(-2.5)


def test_stale_and_duplicate_samples_are_refused(ctrl):
    assert ctrl.encoder(0.01, -0.02)
    assert not ctrl.encoder(0.01, -0.02)
    assert not ctrl.encoder(0.005, -0.02)


def test_off_command(ctrl):
    feed(ctrl, 0.0, 0.1)
    cmd = ctrl.off(0.1)
    assert cmd.mode is Mode.OFF and cmd.u == 0.0


def test_unknown_strategy_is_refused(plant):
    with pytest.raises(ValueError, match="unknown strategy"):
        Controller.from_settings(plant, replace(ControllerSettings(), strategy="ideal_timing"))


def test_tick_before_any_demand_does_not_fail(plant):
    c = Controller.from_settings(plant, ControllerSettings())
    c.encoder(0.0, 0.0)
    res = c.tick(0.0)
    assert res.r == 0.0 and res.mode is Mode.ACTIVE


def test_retuned_controller_carries_the_running_state(plant):
    c = Controller.from_settings(plant, ControllerSettings())
    feed(c, 0.0, 0.6, x_b=-0.019)
    stiffer = ControllerSettings(weights=replace(ControllerSettings().weights, q_xb=1e8))
    new = Controller(ControllerDesign.solve(plant, stiffer), c.state())
    assert np.array_equal(new.estimator.x, c.estimator.x) and np.array_equal(new.sdc.x, c.sdc.x)
    assert not np.allclose(new.design.sdc.k, c.design.sdc.k)
    # it goes on without a fallback or a fresh estimate
    new.encoder(0.6, -0.019)
    assert new.update(0.605).mode is Mode.ACTIVE
    assert new.estimator.x[0] == pytest.approx(-0.019, abs=1e-5)


def test_after_a_long_outage_the_target_starts_afresh_at_rest(plant):
    """A new test run after a break: the estimate, the SDC and the target all start at rest."""
    c = Controller.from_settings(plant, ControllerSettings())
    feed(c, 0.0, 0.5, x_b=0.02, force=3.0)  # at rest at +3 N
    c.demand(1.5, -3.0)  # the sequencer is at the new run's start while the encoder is silent
    c.encoder(1.5, -0.02)  # the body is back at -3 N: a new run, after 1 s without frames
    assert c.reference.at(1.5) == pytest.approx(-0.02)
    assert c.tick(1.5).u_k == pytest.approx(-3.0, abs=0.05)


def test_a_restart_does_not_depend_on_which_frame_came_first(plant):
    """After a long outage the target starts where the body rests, whether the new run's first
    demand frame is learnt before or after its first encoder frame."""
    for demand_first in (True, False):
        c = Controller.from_settings(plant, ControllerSettings())
        feed(c, 0.0, 0.5, x_b=0.02, force=3.0)
        if demand_first:
            c.demand(1.5, -3.0)
        c.encoder(1.5, -0.02)  # 1 s of silence: the old demand has ramped to zero meanwhile
        if not demand_first:
            c.demand(1.5, -3.0)
        assert c.reference.at(1.5) == pytest.approx(-0.02) and c.reference.at(2.0) == pytest.approx(-0.02)


def test_asking_about_a_later_instant_does_not_lose_what_an_earlier_sample_needs(plant):
    """The daemon asks for the applied force at a tick while a sample stamped just before it
    may still wait to be learnt; that sample must still see the command it was under."""
    c = Controller.from_settings(plant, ControllerSettings())
    feed(c, 0.0, 0.2, x_b=-0.019)  # 1 mm off target: the commands differ from the demand
    first = c.update(0.195).u
    assert abs(first - c.demand_at(0.2)) > 0.05
    c.update(0.2005)  # a second command latches at 0.2005
    c.applied_force(0.201)  # the tick's question, after both
    assert c.applied_force(0.200) == first  # a sample at 0.200 was still under the first


@pytest.mark.parametrize("strategy", ["six_rule", "timing_aware"])
def test_a_controller_on_the_carried_state_is_the_same_controller(plant, strategy):
    """Nothing a controller has learnt is left out of its state: a copy made mid-run from the
    same design and the carried state answers every later input exactly as the original."""
    c = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
    feed(c, 0.0, 0.6, x_b=-0.019)
    c.update(0.6043, 90.0, 800.0)
    twin = Controller(c.design, c.state())
    for ctrl in (c, twin):
        ctrl.demand(0.61, 3.0)
    for k in range(200):
        t = 0.6 + 0.001 * (k + 1)
        outs = []
        for ctrl in (c, twin):
            ctrl.encoder(t, -0.019 + 1e-5 * k)
            out = [ctrl.tick(t)] if k % 30 == 0 else []
            if k % 37 == 5:
                out.append(ctrl.update(t + 0.002, 45.0, 820.0))
            outs.append(out)
        assert outs[0] == outs[1], k


def test_a_design_error_survives_the_trip_back_from_a_study_worker():
    import pickle

    from ptdamp.service.control.design import DesignError

    back = pickle.loads(pickle.dumps(DesignError("[weights] q_xb", "the SDC does not solve")))
    assert (back.fields, back.reason, str(back)) == ("[weights] q_xb", "the SDC does not solve",
                                                      "[weights] q_xb: the SDC does not solve")


@pytest.mark.parametrize("strategy", ["six_rule", "timing_aware"])
def test_an_answer_prepared_early_is_the_answer_prepared_late(monkeypatch, strategy):
    """The daemon prepares an answer's plan whenever its loop is idle, the offline loop only
    when an update asks: a change of the state that did not discard the plan would show here as
    another command (a plan made before every call, against one made at each update), and a
    plan kept across a call would differ from the plan of the state after it. Under missed updates (miss10), so that the supervisor's rules change the
    law and its degraded mode on the way. (Removing the discard from encoder, tick or actuator
    fails it; in these runs the other calls happen not to change what a plan holds.)"""
    from ptdamp.service.config import Config
    from ptdamp.sim.closed_loop import simulate
    from ptdamp.sim.timing import crank_events

    cfg = Config()
    events = crank_events(3, cfg.scenario.duration, 0)

    def commands():
        sent = []
        answer = Controller.answer

        def recorded(self, *args):
            got = answer(self, *args)
            sent.append((got.t, got.u, got.mode, got.plan.degrade))
            return got
        monkeypatch.setattr(Controller, "answer", recorded)
        result = simulate(cfg, strategy, events, faults="miss10")
        monkeypatch.setattr(Controller, "answer", answer)
        return sent, result

    late, late_run = commands()
    for name in ("encoder", "demand", "answered", "actuator", "lost", "tick", "settle"):
        def eager(self, *args, _call=getattr(Controller, name), _name=name, **kwargs):
            self.prepare()  # made before the call: the call is to discard it if it changes the state
            out = _call(self, *args, **kwargs)
            kept, self._plan = self._plan, None
            if kept is not None and kept != self.prepare():  # the plan of the state after the call
                stale.append(_name)
            return out
        monkeypatch.setattr(Controller, name, eager)
    stale = []
    early, early_run = commands()
    assert not stale, f"a plan kept across {sorted(set(stale))} though they changed what it holds"
    assert late_run.missed >= 10 and len(early) == len(late) > 120
    assert any(degrade for *_, degrade in late)  # the supervisor stepped in on the way
    assert [(t, m, d) for t, _, m, d in early] == [(t, m, d) for t, _, m, d in late]
    # the same computations on the same numbers: equal but for numpy's last bit, which moves
    # with the arrays' addresses (its dot products take another path on other alignments)
    assert np.allclose([u for _, u, *_ in early], [u for _, u, *_ in late], rtol=1e-12, atol=0.0)

"""Timing-aware compensation: the hold prediction, the gain table against direct solves, the
reference state against the plant's equations, the latch-instant prediction, and the closed
loop with numbers."""
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ptdamp.service.config import Config
from ptdamp.service.control.controller import Controller
from ptdamp.service.control.design import ControllerSettings
from ptdamp.service.control.model import EulerModel, derivative, equilibrium
from ptdamp.service.control.sdc import H2Weights, design, held_input_gain
from ptdamp.service.control.timing_aware import (HoldGainTable, HoldPredictor, TimingAwareLaw, TimingAwareSettings,
                                          crank_hold, reference_state)
from ptdamp.sim.study import RunSpec, run_one
from ptdamp.sim.timing import crank_angles, crank_events, engine_speeds


def test_crank_hold_closed_form():
    # 1000 rpm = 6000 deg/s: 180 deg take 30 ms, from 90 deg on the next event is 90 deg away
    assert crank_hold(0.0, 1000.0, 180.0) == pytest.approx(0.030)
    assert crank_hold(540.0, 1000.0, 180.0) == pytest.approx(0.030)
    assert crank_hold(90.0, 1000.0, 180.0) == pytest.approx(0.015)
    assert crank_hold(170.0, 600.0, 180.0) == pytest.approx(10.0 / 3600.0)
    assert crank_hold(0.0, 1000.0, 120.0) == pytest.approx(0.020)  # six cylinders
    assert math.isnan(crank_hold(0.0, 0.0, 180.0))


@settings(max_examples=500, deadline=None)
@given(angle=st.floats(0.0, 720.0), rpm=st.floats(100.0, 10000.0))
def test_crank_hold_is_never_more_than_one_event_away(angle, rpm):
    hold = crank_hold(angle, rpm, 180.0)
    assert 0.0 < hold <= 180.0 / (6.0 * rpm) * (1 + 1e-12)


def test_hold_predictor_blends_the_crank_with_the_mean_of_past_holds():
    s = TimingAwareSettings()
    trusting, doubting, half = HoldPredictor(s), HoldPredictor(replace(s, trust=0.0)), HoldPredictor(replace(s, trust=0.5))
    for hp in (trusting, doubting, half):
        for k in range(200):  # holds of 45 ms, one 2 s outage that must not count as a hold
            hp.observe(0.045 * k + (2.0 if k > 100 else 0.0), 0.045)
        assert hp.mean == pytest.approx(0.045, rel=1e-6)
        assert hp.spread == pytest.approx(0.0, abs=1e-9)  # every prediction came true, the outage is no hold
    assert trusting.predict(0.0, 1000.0) == pytest.approx(0.030)
    assert doubting.predict(0.0, 1000.0) == pytest.approx(0.045)
    assert half.predict(0.0, 1000.0) == pytest.approx(0.0375)
    assert trusting.predict(None, None) == pytest.approx(0.045)  # no crank information
    assert trusting.predict(0.0, 100.0) == s.hold_max  # 300 ms: clipped to the grid
    assert trusting.predict(0.0, 5000.0) == s.hold_min


def test_gain_table_matches_direct_solves_and_the_sdc(plant):
    s = TimingAwareSettings()
    w = H2Weights()
    table = HoldGainTable(plant, w, s)
    for h in table.holds[::5]:
        np.testing.assert_allclose(table.gain(h), held_input_gain(plant, w, h)[2][0], rtol=1e-9)
    # the SDC's own state feedback is the table's at the SDC period (a different code path)
    np.testing.assert_allclose(table.gain(0.030), design(plant, w, ControllerSettings().noise, 0.030).k[0], rtol=1e-3)
    mids = 0.5 * (table.holds[:-1] + table.holds[1:])
    err = max(np.linalg.norm(table.gain(h) - held_input_gain(plant, w, h)[2][0]) /
              np.linalg.norm(held_input_gain(plant, w, h)[2][0]) for h in mids)
    assert err < 1e-3  # 21 points over 20-60 ms: interpolation costs < 0.1 % of the gain
    # longer holds call for gentler feedback (each command acts for longer)
    assert np.all(np.diff(np.abs(table.gains[0, 0, :, 0])) < 0)
    np.testing.assert_array_equal(table.gain(0.001), table.gains[0, 0, 0])
    np.testing.assert_array_equal(table.gain(1.0), table.gains[0, 0, -1])


@pytest.mark.parametrize("force", [-3.0, 0.5, 3.0])
def test_reference_state_is_the_equilibrium_when_the_target_has_settled(plant, force):
    x = reference_state(plant, force, force / plant.K_B, 0.0)
    np.testing.assert_allclose(derivative(plant, x, force), 0.0, atol=1e-9)
    np.testing.assert_allclose(x, equilibrium(plant, force))


def test_reference_state_puts_the_body_on_the_target_and_the_law_is_quiet_there(plant):
    law = TimingAwareLaw(plant, H2Weights(), TimingAwareSettings())
    x = reference_state(plant, 3.0, 0.004, 0.01)
    assert x[0] == pytest.approx(0.004) and np.all(x[3:] == pytest.approx(0.01))
    assert law.command(x, 3.0, 0.004, 0.01, 0.04) == pytest.approx(3.0)
    # a body 1 mm beyond the target is pulled back
    assert law.command(x + np.eye(6)[0] * 1e-3, 3.0, 0.004, 0.01, 0.04) < 3.0


def test_state_at_the_latch_follows_the_forces_really_held(plant):
    """Across a latch between the filter's sample and the update, the prediction switches force
    there, exactly as stepping the Euler model by hand in two pieces."""
    ctrl = Controller.from_settings(plant, ControllerSettings(strategy="timing_aware"))
    ctrl.demand(0.0, 1.0)
    for k in range(1, 11):
        ctrl.encoder(k * 1e-3, 1.0 / plant.K_B)
    ctrl.tick(0.010)
    ctrl.update(0.012, 0.0, 1000.0)  # latches at 12 ms
    u_first = ctrl.applied_force(0.012)
    euler = EulerModel(plant, ControllerSettings().predict_step)
    x0 = ctrl.estimator.x.copy()
    by_hand = euler.run(euler.run(x0, 1.0, 2), u_first, 3)  # 10 -> 12 ms on the demand, 12 -> 15 ms on u
    np.testing.assert_allclose(ctrl.predicted_state(0.015), by_hand, rtol=1e-12, atol=1e-15)


def test_trace_carries_the_predicted_hold_for_every_strategy(plant):
    for strategy in ("six_rule", "timing_aware"):
        ctrl = Controller.from_settings(plant, ControllerSettings(strategy=strategy))
        ctrl.demand(0.0, 0.0)
        ctrl.encoder(0.001, 0.0)
        ctrl.tick(0.001)
        assert ctrl.update(0.003, 90.0, 1500.0).trace.hold == 0.020  # 10 ms to go: below the grid, clipped
        assert ctrl.update(0.040, 0.0, 1000.0).trace.hold == pytest.approx(0.030)


def test_engine_speed_is_measured_over_the_interval_that_just_ended():
    events = crank_events(3, 2.0, seed=4)
    speeds = engine_speeds(events)
    np.testing.assert_allclose(speeds[1:], 60.0 / (2 * np.diff(events)))
    # the ECU cannot know the future: changing the next interval changes nothing reported now
    later = events.copy()
    later[11:] += 0.005
    np.testing.assert_array_equal(engine_speeds(later)[:11], speeds[:11])
    assert list(crank_angles(events[:3])) == [0.0, 180.0, 360.0]


@pytest.mark.study
def test_timing_aware_closes_the_gap_to_ideal_timing_in_closed_loop():
    """Cases 3 (random intervals) and 7 (engine-speed step), two seeds each: at least 90 % of
    the none -> ideal_timing gap closed (measured: more than 100 %, see docs/results.md)."""
    cfg = Config()
    for case in (3, 7):
        e2 = {m: np.mean([run_one(cfg, RunSpec(m, case, seed, 0.030, "nominal")).e2 for seed in range(2)])
              for m in ("none", "timing_aware", "ideal_timing")}
        closed = (e2["none"] - e2["timing_aware"]) / (e2["none"] - e2["ideal_timing"])
        assert closed >= 0.9, (case, e2)


def test_config_section_round_trips_and_refuses_an_empty_range(tmp_path):
    from ptdamp.service.config import ConfigError, from_dict, load, to_toml

    cfg = from_dict({"controller": {"strategy": "timing_aware"}, "timing_aware": {"trust": 0.25, "grid": 9}})
    path = tmp_path / "t.toml"
    path.write_text(to_toml(cfg))
    again = load(path)
    assert again.controller.timing == cfg.controller.timing and again.controller.strategy == "timing_aware"
    with pytest.raises(ConfigError, match=r"\[timing_aware\] hold_min = 0.05: must be below hold_max = 0.04"):
        from_dict({"timing_aware": {"hold_min": 0.05, "hold_max": 0.04}}, "x.toml")
    with pytest.raises(ConfigError, match=r"\[timing_aware\] trust = 2: allowed range \[0, 1\]"):
        from_dict({"timing_aware": {"trust": 2}}, "x.toml")

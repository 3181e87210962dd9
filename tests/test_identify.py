"""`ptdamp identify`: its simulation against the exact stepper, the engaged model against the
whole one, the log's grid against the stamps it was made from, the fit against a known plant,
and every bad input refused with one line."""
from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.service.config import load
from ptdamp.service.control.excitation import Excitation, ExcitationSettings, ExciteLaw
from ptdamp.service.control.model import XB, ExactStepper, PlantParams, equilibrium
from ptdamp.sim.identify import linear
from ptdamp.sim.identify.fit import FitSettings
from ptdamp.sim.identify.from_log import experiment, lower_line, sample_grid
from ptdamp.sim.identify.response import simulate

from ptdamp.sim.identify.trial import offline_log as write_log

from .identify_logs import ROOT, excite_config

PERTURBED = dict(M_B=1.15, K_D=0.85, C_B=0.7, K_B=1.1, M_E=0.9, delta=1.5)


def _reference(p, latch_at, forces, n, stride):
    """ExactStepper.advance from event to event, as the virtual rig steps."""
    st = ExactStepper(p, 1e-4, stride)
    x, at, k, u = equilibrium(p, forces[0]), 0, -1, forces[0]
    y = np.empty(n)
    y[0] = x[XB]
    for e in sorted(set(range(stride, n * stride, stride)) | {int(v) for v in latch_at if 0 < v < n * stride}):
        x, at = st.advance(x, u, e - at), e
        if e % stride == 0:
            y[e // stride] = x[XB]
        while k + 1 < len(latch_at) and latch_at[k + 1] <= e:
            k += 1
            u = forces[k]
    return y


@pytest.mark.parametrize("seed", range(4))
def test_a_hold_is_the_exact_stepper_jump_by_jump(seed):
    """From states at the edge of the play, inside it and engaged, under forces of either sign:
    ExactStepper.hold gives every jump's state as advance gives it, one jump at a time."""
    rng = np.random.default_rng(seed)
    p = PlantParams().scaled(**{k: float(rng.uniform(0.6, 1.4)) for k in ("M_B", "M_E", "K_D", "K_B", "C_D", "delta")})
    st = ExactStepper(p, 1e-4, 10)
    worst = 0.0
    for _ in range(60):
        x = equilibrium(p, float(rng.uniform(-8, 8)))
        x[3:] = rng.normal(0, 0.05, 3)  # moving
        u = float(rng.choice([-7.0, -0.5, 0.5, 7.0]))
        jumps = int(rng.integers(1, 250))  # beyond HOLD_POWERS too
        got = st.hold(x, u, jumps)
        want, y = [], x
        for _ in range(jumps):
            y = st.advance(y, u, 10)
            want.append(y)
        worst = max(worst, float(np.max(np.abs(got - np.array(want)))))
    assert worst < 1e-12


@pytest.mark.parametrize("seed", range(3))
def test_the_simulation_of_a_log_is_the_exact_stepper_event_by_event(seed):
    """Plateaus of alternating sign held over many latches, latches at any 0.1 ms, a force that
    wanders on each: simulate() steps from latch to grid, grid to grid and grid to latch as the
    virtual rig steps from event to event. (Where a force leaves the gear rattling in the play,
    a difference of rounding flips a switch at some fine step and the two part: chaos, not a
    difference of rule, which the test above checks jump by jump.)"""
    rng = np.random.default_rng(seed)
    p = PlantParams().scaled(**{k: float(rng.uniform(0.6, 1.4)) for k in ("M_B", "M_E", "K_D", "K_B", "C_D", "delta")})
    n = 20000
    latch_at = np.cumsum(rng.integers(280, 500, 800))
    latch_at = latch_at[latch_at < n * 10]
    forces = np.repeat(8.0 * (-1.0) ** np.arange(len(latch_at) // 40 + 1), 40)[: len(latch_at)]
    forces = forces + rng.normal(0, 1.5, len(latch_at))
    got = simulate(p, latch_at, forces, n, 10)[:, XB]
    want = _reference(p, latch_at, forces, n, 10)
    assert np.max(np.abs(got - want)) < 1e-12
    assert np.count_nonzero(np.diff(np.sign(forces))) > 10  # the play is crossed: a switch in a hold would show


def test_the_engaged_model_is_the_whole_one_while_the_gear_stays_pressed():
    """Forces of one sign, well away from zero: the whole model from rest under forces[0] is its
    static position plus the engaged linear model's response to the change."""
    rng = np.random.default_rng(3)
    p = PlantParams().scaled(M_B=1.2, K_D=0.8)
    n = 3000
    latch_at = np.concatenate([[0], np.cumsum(rng.integers(280, 500, 100))])
    latch_at = latch_at[latch_at < n * 10]
    forces = 6.0 + rng.uniform(-1.5, 1.5, len(latch_at))
    whole = simulate(p, latch_at, forces, n, 10)[:, XB]
    lin, _, _ = linear.simulate_engaged(p, latch_at, forces - forces[0], n, 10)
    assert np.max(np.abs(whole - (forces[0] / p.K_B + lin))) < 1e-12


def test_a_window_of_free_response_and_offset_leaves_no_residual():
    p = PlantParams()
    rng = np.random.default_rng(0)
    latch_at, forces = np.array([0]), np.array([0.0])
    y0, lam, c = linear.simulate_engaged(p, latch_at, forces, 500, 10)
    modes = lam[None, :] ** np.arange(500)[:, None] * c[None, :]
    free = modes.real @ rng.normal(0, 1e-3, len(lam)) + 2e-3
    (r,) = linear.window_residuals(y0 + free, y0, lam, c, [(0, 500)])
    assert np.max(np.abs(r)) < 1e-12 and np.max(np.abs(free)) > 1e-3


@pytest.mark.parametrize("seed", range(5))
def test_the_sample_grid_comes_back_from_late_stamps_and_lost_frames(seed):
    """Stamps late by up to milliseconds, bursts after a stall, frames lost: each sample gets its
    own index and the grid sits within 20 us of the true instants."""
    rng = np.random.default_rng(seed)
    n, period = 20000, 1e-3
    true = 1_797_900_000.0 + np.arange(n) * period * (1 + 20e-6)  # a clock 20 ppm off
    late = rng.exponential(150e-6, n)
    stall = rng.integers(1000, n - 1000, 5)
    for s in stall:  # the recorder stalls for 3 ms: the frames in it come at once after
        late[s:s + 3] += np.array([3e-3, 2e-3, 1e-3])
    keep = np.ones(n, dtype=bool)
    keep[rng.integers(100, n - 100, 8)] = False
    grid, index = sample_grid((true + late)[keep], period)
    assert np.array_equal(index, np.flatnonzero(keep))
    assert np.max(np.abs(grid - true[: len(grid)])) < 20e-6


def test_the_line_under_the_points_is_not_lifted_by_a_late_stretch():
    x = np.arange(5000)
    y = 2.0 + 1e-3 * x + np.random.default_rng(1).exponential(1e-4, 5000)
    y[2000:2600] += 5e-3  # a stretch stamped late for good
    slope, start = lower_line(x, y)
    assert abs(slope - 1e-3) < 1e-8 and abs(start - 2.0) < 1e-5


def test_the_excitation_stays_within_its_peak_and_never_reverses_on_a_plateau():
    s = ExcitationSettings(seed=4)
    sig = Excitation(s)
    t = np.arange(0.0, s.duration, 1e-3)
    e = np.array([sig(x) for x in t])
    p = np.array([sig.plateau(x) for x in t])
    assert np.max(np.abs(e)) <= s.peak() + 1e-9
    assert np.all(np.sign(e[np.abs(p) > 1e-9]) == np.sign(p[np.abs(p) > 1e-9]))
    assert e[0] == 0.0 and abs(e[-1]) < 1e-3  # faded in from and out to the demand (1 ms before its end)
    levels = p[np.abs(np.diff(p, prepend=p[0])) < 1e-12]
    crossings = np.count_nonzero(np.diff(np.sign(levels[np.abs(levels) > s.level_min / 2])))
    assert crossings >= int(s.duration / (s.plateau_max + s.ramp_max)) - 2


def test_the_excitation_stops_for_good_when_the_body_leaves_its_envelope():
    from ptdamp.service.control.strategies import AtUpdate

    law = ExciteLaw(ExcitationSettings(settle=0.0, envelope=0.05, fade=0.2))
    at = lambda t, xb: AtUpdate(t, 0.0, 0.0, 0.0, 0.0, 0.03, 1.5, lambda: (0.0, 0.0), 0.0, 0.0,
                                lambda: np.array([xb, 0, 0, 0, 0, 0]))
    u = [law.command(at(t, 0.0)) - 1.5 for t in np.arange(0.0, 3.0, 0.03)]
    assert max(map(abs, u)) > 3.0
    law.command(at(3.0, 0.06))  # out of the envelope
    after = [law.command(at(t, 0.0)) - 1.5 for t in np.arange(3.03, 8.0, 0.03)]
    assert law.stopped and all(abs(x) < 1e-12 for x in after[7:])  # faded out within 0.2 s, and stays out
    assert max(map(abs, after[:6])) > 0.0


def test_check_config_refuses_an_excitation_beyond_the_limits(tmp_path):
    from ptdamp.service.config import ConfigError

    path = tmp_path / "x.toml"
    path.write_text('[controller]\nstrategy = "excite"\n[excite]\nlevel_max = 40.0\n')
    with pytest.raises(ConfigError, match=r"\[excite\] level_max = 40.0: .*exceeds the \[limits\]"):
        load(path)


@pytest.fixture(scope="module")
def perturbed_log(tmp_path_factory):
    cfg = excite_config(1)
    truth = cfg.plant.scaled(**PERTURBED)
    path = write_log(tmp_path_factory.mktemp("ident") / "run.log", cfg, truth, seed=1, drop=(7000, 15001))
    return cfg, truth, path


@pytest.mark.study
def test_a_log_of_a_perturbed_plant_identifies_it(perturbed_log):
    """The stamps jittered and two frames lost, the plant off the model by up to 50 %: every
    parameter within the issue's bounds, all but one inside its 95 % interval, and a held-out
    run simulated within a point of the noise ceiling."""
    from ptdamp.sim.identify import report

    cfg, truth, path = perturbed_log
    held_out = write_log(path.with_name("held_out.log"), cfg, truth, seed=2)
    result = report.run([experiment(str(path), cfg)], cfg, FitSettings(starts=2), [experiment(str(held_out), cfg)])
    est = result.fit.plant
    for n in ("M_B", "M_E", "K_D", "K_B", "C_B"):
        assert abs(getattr(est, n) / getattr(truth, n) - 1) < 0.03, n
    assert abs(est.C_D / truth.C_D - 1) < 0.10
    assert abs(est.delta - truth.delta) < cfg.encoder.resolution
    u = result.uncertainty
    inside = [u.low[i] <= getattr(truth, n) <= u.high[i] for i, n in enumerate(u.names)]
    assert sum(inside) >= len(inside) - 1
    assert result.fit_percent[str(path)] > result.ceiling[str(path)] - 1.0
    pct, ceiling, _ = result.validation[str(held_out)]
    assert pct > ceiling - 1.0  # a run the fit never saw


def test_the_latch_instants_come_from_the_triggers_where_the_actuator_sends_no_report(tmp_path):
    cfg = excite_config(2, duration=8.0)
    truth = cfg.plant.scaled(**PERTURBED)
    with_fb = experiment(str(write_log(tmp_path / "a.log", cfg, truth, seed=2, late_us=0.0)), cfg)
    without = experiment(str(write_log(tmp_path / "b.log", cfg, truth, seed=2, late_us=0.0, feedback=False,
                                       triggers=True)), cfg)
    assert without.source == "commands + LatchDelay" and with_fb.source.startswith("ActuatorFeedback")
    # a command latches at its trigger + LatchDelay, on the same instants the reports give
    assert np.array_equal(with_fb.latch_at, without.latch_at)
    assert np.max(np.abs(with_fb.forces - without.forces)) < 0.01  # TorqueCommand's and AppliedTorque's steps


def _identify(*args):
    return subprocess.run([sys.executable, "-m", "ptdamp.cli", "identify", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)


def test_bad_logs_each_get_one_line_and_exit_1_and_nothing_is_written(tmp_path):
    cfg = excite_config(3, duration=6.0)
    truth = cfg.plant
    cases = {
        "no encoder": (write_log(tmp_path / "a.log", cfg, truth, seed=3, encoder=False), "no body_position frames"),
        "idle": (write_log(tmp_path / "b.log", cfg, truth, seed=3, idle=True), "no excitation"),
        "no latches": (write_log(tmp_path / "c.log", cfg, truth, seed=3, feedback=False), "force changed are not in it"),
    }
    other = tmp_path / "other.log"  # a log of another bus: IDs this DBC does not have
    other.write_text("".join(f"({1797900000 + i * 1e-3:.6f}) can0 7A{i % 10}#0102030405060708 R\n" for i in range(3000)))
    cases["another DBC"] = (other, "no body_position frames")
    cut = tmp_path / "cut.log"
    text = (tmp_path / "b.log").read_text()
    cut.write_text(text[: len(text) // 2 + 7])
    cases["truncated"] = (cut, "last line is cut off")
    config = ROOT / "configs" / "rig.toml"
    for name, (log, words) in cases.items():
        out = tmp_path / f"{name}.toml"
        got = _identify(log, "--config", config, "--out", out)
        assert got.returncode == 1, (name, got.stdout, got.stderr)
        lines = got.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0] and "Traceback" not in got.stderr, (name, got.stderr)
        assert not out.exists() and not out.with_suffix(".png").exists(), name


def test_a_gear_play_the_log_never_crossed_is_held_and_said(tmp_path):
    """Plateaus of one sign only: the play is never crossed, so it is reported as not
    identifiable from the log and kept at the model's value, not fitted to noise."""
    cfg = excite_config(4, duration=10.0)
    cfg = replace(cfg, scenario=replace(cfg.scenario, force_before=12.0, force_after=12.0))
    log = write_log(tmp_path / "one_side.log", cfg, cfg.plant.scaled(delta=1.5), seed=4)
    out = tmp_path / "id.toml"
    got = _identify(log, "--config", ROOT / "configs" / "rig.toml", "--out", out, "--starts", 1)
    assert got.returncode == 0, got.stderr
    assert "never crossed the gear play: it is not identifiable" in got.stdout
    assert load(out).plant.delta == cfg.plant.delta


def test_held_parameters_stay_at_the_models_values(tmp_path):
    """--fit K_B,C_B: those two move to the rig's, every other keeps the model's."""
    cfg = excite_config(5, duration=8.0)
    truth = cfg.plant.scaled(K_B=1.2, C_B=0.8)
    log = write_log(tmp_path / "run.log", cfg, truth, seed=5)
    out = tmp_path / "id.toml"
    got = _identify(log, "--config", ROOT / "configs" / "rig.toml", "--out", out, "--fit", "K_B,C_B", "--starts", 1)
    assert got.returncode == 0, got.stderr
    plant = load(out).plant
    assert abs(plant.K_B / truth.K_B - 1) < 0.01 and abs(plant.C_B / truth.C_B - 1) < 0.03
    assert all(getattr(plant, n) == getattr(cfg.plant, n) for n in ("M_B", "m_G", "M_E", "K_D", "K_G", "C_D", "C_G",
                                                                       "C_E", "delta"))
    assert "held at the model's values: M_B, m_G, M_E, K_D, K_G, C_D, C_G, C_E, delta" in got.stdout

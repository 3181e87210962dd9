"""Closed-loop results of the shipped controller on the simulated rig, with margins."""
import pytest

from ptdamp.sim.closed_loop import METHODS, simulate
from ptdamp.sim.oracle import ORACLE
from ptdamp.sim.timing import crank_events
from tests.untraced import untraced

# the oracle's own behaviour is tests/test_oracle.py's; here it would add a tenth to the set-up
# that is already the slowest of the offline tests
RUN = [m for m in METHODS if m != ORACLE]
CLOSED_LOOP = [m for m in RUN if m != "open_loop"]


@pytest.fixture(scope="module")
def results(cfg):
    """Untraced, as a `study` test runs (conftest.py)."""
    out = {}
    with untraced():
        for case in (1, 2, 3, 4):
            ev = crank_events(case, cfg.scenario.duration, 0)
            out[case] = {m: simulate(cfg, m, ev, noise_seed=case) for m in RUN}
    return out


@pytest.mark.parametrize("case", [1, 2, 3, 4])
def test_ideal_timing_beats_no_compensation_by_20_percent(results, case):
    r = results[case]
    assert r["ideal_timing"].e2 < 0.8 * r["none"].e2


@pytest.mark.parametrize("case", [1, 2, 3, 4])
@pytest.mark.parametrize("method", CLOSED_LOOP)
def test_every_closed_loop_method_beats_open_loop_by_20_percent(results, case, method):
    r = results[case]
    assert r[method].e2 < 0.8 * r["open_loop"].e2
    # and the residual shuffle after the tip-in by far more
    assert r[method].e2_late < 0.4 * r["open_loop"].e2_late


@pytest.mark.parametrize("case", [1, 2, 3, 4])
def test_every_update_is_latched_and_nothing_saturates(results, case, cfg):
    n_events = len(crank_events(case, cfg.scenario.duration, 0))
    for method, r in results[case].items():
        if method != "ideal_timing":
            assert r.updates in (n_events, n_events - 1)  # the last latch may fall past the end
        assert r.missed == 0 and r.limited == 0


def test_runs_are_reproducible(cfg):
    ev = crank_events(3, cfg.scenario.duration, 4)
    assert simulate(cfg, "six_rule", ev, noise_seed=9).e2 == simulate(cfg, "six_rule", ev, noise_seed=9).e2


@pytest.mark.study
@pytest.mark.parametrize("gap", [0.025, 0.3, 1.0])
def test_an_encoder_dropout_costs_the_run_almost_nothing(cfg, monkeypatch, gap):
    """A dropout just past the timeout restarted the filter from a static guess and zeroed the
    SDC, kicking the settling plant by 1.7 mm (six_rule) and 5.5 mm (none); now the model
    carries the estimate across gaps up to RESUME_WITHIN, and longer ones start afresh."""
    from ptdamp.service.control.controller import Controller

    ev = crank_events(3, cfg.scenario.duration, 0)
    clean = {m: simulate(cfg, m, ev, record=True) for m in ("six_rule", "none")}
    original = Controller.encoder
    monkeypatch.setattr(Controller, "encoder",
                        lambda self, t, x: True if 3.0 <= t < 3.0 + gap else original(self, t, x))
    for method, ref in clean.items():
        hit = simulate(cfg, method, ev, record=True)
        assert hit.e2 <= 1.03 * ref.e2, (method, hit.e2, ref.e2)
        after = (hit.t > 3.0) & (hit.t < 4.5)
        assert abs(hit.y - hit.r)[after].max() < 1e-3  # under 1 mm of a 40 mm stroke

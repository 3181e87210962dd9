"""sim/oracle.py: the study's reference that is told every command's true hold."""
import numpy as np
import pytest

from ptdamp.sim import oracle
from ptdamp.sim.actuator import FaultPlan
from ptdamp.sim.closed_loop import simulate
from ptdamp.sim.oracle import true_holds
from ptdamp.sim.physics import DT
from ptdamp.sim.timing import crank_events


def test_true_holds_run_from_each_real_latch_to_the_next_and_stop_at_the_timeout():
    # (planned, real) in DT steps: on time, missed, late by 20 steps, on time, then an outage
    latches = [(100, 100), (500, None), (900, 920), (1300, 1300), (1700, None), (2100, None), (6000, 6000)]
    holds = true_holds(latches, command_timeout=0.2)
    assert holds == {100: pytest.approx(820 * DT), 900: pytest.approx(380 * DT), 1300: pytest.approx(0.2)}


def test_the_oracle_plans_each_command_for_the_hold_the_fault_plan_gives_it(cfg, monkeypatch):
    """The hold each command's gain was solved for, against the one worked out here from the
    events and the fault plan in seconds: a key that missed its latch instant would leave the
    law on the crank prediction, silently."""
    asked = []  # (latch instant, hold) of each gain the law asked for
    command, gain = oracle.TrueHoldLaw.command, oracle.ExactGains.gain
    monkeypatch.setattr(oracle.TrueHoldLaw, "command", lambda self, at: (asked.append([at.t]), command(self, at))[1])
    monkeypatch.setattr(oracle.ExactGains, "gain", lambda self, hold, *a: (asked[-1].append(hold), gain(self, hold, *a))[1])
    ev = crank_events(3, cfg.scenario.duration, 1)
    act = cfg.actuator
    simulate(cfg, "oracle_hold", ev, noise_seed=5, faults="miss30")
    plan = FaultPlan("miss30", len(ev), 5, act.latch_delay, act.latch_window)
    real = [None if plan.fate(n).missed else ev[n] + plan.fate(n).delay for n in range(len(ev))]
    expected = {}
    for n, t in enumerate(real):
        later = [x for x in real[n + 1:] if x is not None]
        if t is not None and later:
            expected[round(ev[n] + act.latch_delay, 3)] = min(later[0] - t, act.command_timeout)
    got = {round(t, 3): hold for t, hold in asked}
    common = expected.keys() & got.keys()
    assert len(common) > 90 and len(common) >= len(expected) - 3  # the first, before any tick, is feed-forward
    assert all(got[t] == pytest.approx(expected[t], abs=2 * DT) for t in common), \
        [(t, got[t], expected[t]) for t in sorted(common) if got[t] != pytest.approx(expected[t], abs=2 * DT)][:3]
    assert sum(h > 0.06 for h in expected.values()) > 20  # many of them stretched by a miss


@pytest.mark.study
def test_knowing_the_holds_is_worth_most_under_bursts(cfg):
    """What the reference is for: under bursts, the command before a burst is held 4-6 intervals
    (or until the actuator lets go), and only a law told so can plan for it. Measured on cases 3
    and 7, 3 seeds (docs/results.md): oracle_hold 0.0490 against timing_aware's 0.0597; on case 3,
    seeds 1 and 2 here, 0.056 and 0.047 against 0.076 and 0.061."""
    e2 = {m: [] for m in ("timing_aware", "oracle_hold")}
    for seed in (1, 2):
        ev = crank_events(3, cfg.scenario.duration, seed)
        for m in e2:
            e2[m].append(simulate(cfg, m, ev, noise_seed=3000 + seed, faults="burst").e2)
    assert np.mean(e2["oracle_hold"]) < 0.85 * np.mean(e2["timing_aware"]), e2

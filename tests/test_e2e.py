"""The service and the virtual rig as separate processes on a real bus interface
(udp_multicast): results over the bus against the offline study for the same run."""
from pathlib import Path

import pytest

from ptdamp.service.config import Config
from ptdamp.sim import demo

# the rig (or the peer) runs in this process in real time: a coverage tracer would slow it
# until the rig flags its runs spoiled (pyproject.toml)
pytestmark = pytest.mark.realtime


SPOILED_IN_A_ROW = [0]  # the rig's spoiled (or frozen) runs since its last good one, over this module's tests


def frozen(rep) -> bool:
    """The rig kept its rules, but the machine's stalls (the rig's own, or the watch's on the
    service's CPU) cost the run an update: its result is no longer the offline run's twin.
    Two clean-clone CI runs on one host failed on it: one with 2 updates missed, both inside
    stalls (one answer 15.6 ms after its trigger); one with 1 missed inside a stall, the service late with none of its answers, and `||e||_2` 0.128 against 0.076
    offline (+69 %: one update missed in the tip-in). Neither rig was spoiled."""
    return rep.missed_in_stalls > 0


def run_pair(tmp_path: Path, strategy: str, plant: str, tag: str = "", cfg: Config | None = None):
    """One run over the bus and the same run offline (same code, timing, noise, tick phase).
    A run the rig itself reports as spoiled (it could not keep real time), or one in which the
    machine's stalls cost an update (`frozen`), is run again, up to four runs: this VM freezes in bursts
    (bench/machine_latency.py: a bare SCHED_FIFO loop stalled up to 5.3-9.8 ms in some 6 s runs
    and under 4 ms in others), and a run it froze says nothing about the controller. With four
    such runs in a row there is no result to judge: the test is skipped with the machine's
    numbers, never passed. Once the machine has spoiled four runs in a row, the next test tries
    once until a run comes back good: on a host frozen for the whole module (a CI run had all
    five tests skipped), the retries of the later tests cost CI two minutes and
    found nothing."""
    cfg = cfg or Config()
    lines = []
    for attempt in range(1 if SPOILED_IN_A_ROW[0] >= 4 else 4):
        rep = demo.run_over_bus(cfg, strategy, plant, tmp_path / f"{strategy}-{plant}{tag}-{attempt}.log", tmp_path)
        if not rep.spoiled and not frozen(rep):
            SPOILED_IN_A_ROW[0] = 0
            return rep, demo.offline(cfg, strategy, plant, rep.controller_tick_phase)
        SPOILED_IN_A_ROW[0] += 1
        lines.append(f"max {rep.lateness_us['max'] / 1e3:.1f} ms, p99 {rep.lateness_us['p99']:.0f} us, "
                     f"{rep.missed_in_stalls} updates missed in stalls")
    pytest.skip(f"no result: the machine froze the rig (at {rep.priority}) or the service's CPU in "
                f"{SPOILED_IN_A_ROW[0]} runs in a row, past the rig's rules (> 1 ms in over 1 % of its events, "
                f"or once past the latch window) or with an update missed in its stalls: {'; '.join(lines)}")


@pytest.mark.parametrize("strategy, plant", [("six_rule", "nominal"), ("six_rule", "all_three"),
                                             ("timing_aware", "nominal")])
def test_bus_result_is_within_10_percent_of_offline_and_no_update_is_missed(tmp_path, strategy, plant):
    """timing_aware also proves the trigger's EngineSpeed and CrankAngle reach the controller
    over the bus as they do offline: without them its holds, and its result, would differ.

    Four runs, compared in sum: one run's bus/offline difference scatters by about 4 % rms on the
    all_three plant (8 runs: -6.8 % to +2.5 %; once +15 % in CI), from the bus's timing jitter
    around triggers that fall near a tick. timing_aware sits higher on this VM: 9 runs of
    `demo.run_over_bus` gave +0.0 % to +15.8 % (mean +6.5 %), the code before this
    change alike (+6.8 % to +8.5 %), and a sum of two once came to +10.5 % in CI. The sum of four
    cuts the relative spread of a sum of two by sqrt(2); the 10 % line stays."""
    pairs = [run_pair(tmp_path, strategy, plant, tag=f"-{k}") for k in range(4)]
    for rep, _ in pairs:
        # No update missed by the service. This VM freezes a CPU for 4-9 ms now and then (the
        # rig, at SCHED_FIFO 50, saw 4.4-8.8 ms stalls in runs that were otherwise on time), each
        # CPU on its own (sim/canary.py); an answer that misses its window while the rig, or the
        # watch on the service's CPU, was frozen in it is the machine's miss, as test_daemon.py
        # excuses a fallback the peer's own stall caused.
        assert rep.missed == rep.missed_in_stalls, rep.line()
        assert rep.updates >= 150 and rep.zero_force_timeouts == 0
        assert sum(rep.rejected.values()) == 0
    bus, offline = sum(rep.e2 for rep, _ in pairs), sum(off for _, off in pairs)
    assert abs(bus - offline) <= 0.10 * offline, [(rep.e2, off, rep.line()) for rep, off in pairs]


def test_under_30_percent_missed_updates_the_service_uses_the_actuators_reports(tmp_path):
    """The whole chain of issue 10: the rig misses the plan's updates (sim/actuator.py) and says
    so in ActuatorFeedback; the service corrects the forces it integrates and its supervisor
    changes the law. Offline, the same runs score 0.046-0.063 with the reports and 0.063-0.079
    without them (phases 0.5-25 ms), so a service that ignored them would sit near the second.

    The bus is not the offline run's replay here: single runs came out 4 % below to 16 % above
    their offline twin, and one sum of four +12 % (in CI), where the fault-free runs above stay
    within 10 %. The supervisor's 1 s hysteresis turns a report that arrives a millisecond
    later, or an answer late by the bus, into a different switch of law. What the bus must show
    is that the reports are used: the sum over four runs lies closer to the offline runs with
    reports than to those without."""
    from dataclasses import replace

    from ptdamp.sim.actuator import FaultPlan
    from ptdamp.sim.closed_loop import simulate
    from ptdamp.sim.study import noise_seed
    from ptdamp.sim.timing import crank_events

    cfg = replace(Config(), actuator=replace(Config().actuator, faults="miss30"))
    pairs = [run_pair(tmp_path, "six_rule", "nominal", tag=f"-miss30-{k}", cfg=cfg) for k in range(4)]
    sc, act = cfg.scenario, cfg.actuator
    events = crank_events(sc.case, sc.duration, sc.seed)
    seed = noise_seed(sc.case, sc.seed)
    plan = FaultPlan("miss30", len(events), seed, act.latch_delay, act.latch_window)
    for rep, _ in pairs:
        assert rep.injected_missed == int(plan.missed[: rep.updates + rep.missed].sum()) > 30, rep.line()
        assert rep.missed - rep.injected_missed == rep.missed_in_stalls, rep.line()
    bus, with_reports = sum(rep.e2 for rep, _ in pairs), sum(off for _, off in pairs)
    without = sum(simulate(cfg, "six_rule", events, cfg.plant, seed, tick_phase=rep.controller_tick_phase,
                           faults="miss30", feedback=False).e2 for rep, _ in pairs)
    assert with_reports < without  # the offline pair itself tells the two apart
    assert abs(bus - with_reports) < abs(bus - without), (bus, with_reports, without, [r.line() for r, _ in pairs])


@pytest.mark.parametrize("strategy, faults", [("six_rule", "miss30"), ("timing_aware", "burst")])
def test_every_command_on_the_bus_is_the_cores_for_what_the_service_received(tmp_path, strategy, faults):
    """The service's own log of a run, replayed through a fresh controller (sim/replay.py), gives
    every command it sent and every tick it traced, to one step of the DBC's resolution. This
    holds for a run the machine spoiled as well: what a stall changes is what the service
    received and when, not that its commands are the core's for it, so no run is skipped. Under
    faults, so the actuator's reports and the supervisor's rules are in it. Every command sent
    is judged (the log's count), not one per trigger the rig sent, nor a tick per period: a
    machine that stalls the service for a second stops it before it has received the last
    triggers and makes its loop skip periods, and neither is the core's doing."""
    from dataclasses import replace

    from ptdamp.sim import replay

    cfg = replace(Config(), actuator=replace(Config().actuator, faults=faults))
    rep = demo.run_over_bus(cfg, strategy, "nominal", tmp_path / "rig.log", tmp_path,
                            service_record=tmp_path / "service.log")
    got = replay.replay(str(tmp_path / "service.log"), replace(cfg, controller=replace(cfg.controller,
                                                                                       strategy=strategy)))
    print(rep.line(), got.line(), flush=True)
    assert got.equal, (got.line(), [m.line() for m in got.mismatches[:5]])


def test_report_redraws_the_run_from_its_bus_log(tmp_path):
    from ptdamp.sim import report

    rep, _ = run_pair(tmp_path, "six_rule", "nominal")
    log_path = next(tmp_path.glob("six_rule-nominal-*.log"))
    log = report.read(str(log_path))
    assert len(log.triggers) == rep.updates + rep.missed
    # one command per trigger (the very first may be fallback: it is answered before the first
    # encoder sample is learnt)
    assert len([c for c in log.commands if c[2] != 0]) == len(log.triggers)
    assert len(log.updates) == len(log.triggers)  # one full trace per update
    # the rule weights as the bus carries them (steps of 0.004): w1 + w2 = s + (1 - s) = 1, each
    # "intermediate" pair sums to its membership of s, which is at most 1
    q = 0.004
    for u in log.updates:
        w = u[6:12]
        assert abs(w[0] + w[1] - 1.0) <= q, w
        assert all(-q / 2 <= x <= 1.0 + q / 2 for x in w), w
        assert w[2] + w[3] <= 1.0 + q and w[4] + w[5] <= 1.0 + q, w
    assert 190 <= len(log.ticks) <= 205  # a tick trace every 30 ms over 6 s
    paths = report.draw(str(log_path), tmp_path / "fig")
    assert all(p.stat().st_size > 10_000 for p in paths)


def _commands_before_their_trigger(log) -> list:
    """Commands stamped at or before the latest trigger with their Event: an answer before its
    question, which a log must never show."""
    bad = []
    for tc, _, mode, ev in log.commands:
        asked = [t for t, e, _ in log.triggers if e == ev and t <= tc + 0.5]
        if mode != 0 and (not asked or max(asked) >= tc):
            bad.append((tc, ev))
    return bad


@pytest.mark.parametrize("strategy, window", [("timing_aware", None), ("six_rule", None), ("six_rule", 0.0002)])
def test_the_report_counts_the_rigs_misses_and_no_log_puts_an_answer_before_its_trigger(tmp_path, strategy, window):
    """The rig judges a latch window by the stamps a log holds (the command's receive stamp
    against the trigger's send stamp), so `ptdamp report` on its log counts the same misses.
    The default 5 ms window is rarely missed here; a 0.2 ms one, below the median round trip on
    udp_multicast with the rig at real-time priority, misses many of the updates, so the counts
    are also compared where they are not both 0. (The window was 0.3 ms, about the median round
    trip when it was set, p50 270-310 us; on an idle machine the service answered
    150 of 151 triggers between 0.15 and 0.3 ms, only 5 missed it, and the test could not judge
    the counts. Only 1 of its answers came within 0.15 ms, so a shorter window adds misses.)
    Both logs, the rig's and the service's own, are causal: a sent frame is stamped before it
    went out, a received one by the kernel when it came in."""
    from dataclasses import replace

    from ptdamp.sim import report

    cfg = Config()
    if window:
        cfg = replace(cfg, actuator=replace(cfg.actuator, latch_delay=window / 2, latch_window=window))
    window = cfg.actuator.latch_window
    rig_log, service_log = tmp_path / "rig.log", tmp_path / "service.log"
    rep = demo.run_over_bus(cfg, strategy, "nominal", rig_log, tmp_path, service_record=service_log)
    from_rig, from_service = report.read(str(rig_log), window), report.read(str(service_log), window)
    assert len(from_rig.missed) == rep.missed, (len(from_rig.missed), rep.line())
    # every miss is put down to one cause, from the answer's trace (sim/rig.py)
    assert sum(rep.missed_by_cause.values()) == rep.missed, rep.missed_by_cause
    if window < 0.001:
        assert rep.missed >= 10, rep.line()  # the comparison above was not 0 == 0
        # a 0.2 ms window is missed by the answer, not by the trigger's way to the service,
        # which takes tens of microseconds on loopback (p50 15-17 us, max 72-88 us measured)
        assert rep.missed_by_cause["service answered late"] >= 10, rep.line()
    assert len(from_rig.triggers) == len(from_service.triggers)
    assert rep.updates + rep.missed in (len(from_rig.triggers), len(from_rig.triggers) - 1)  # the last
    # trigger's latch instant may fall past the end of the run
    for log in (from_rig, from_service):
        assert _commands_before_their_trigger(log) == []
    # the service hears every trigger it answers: its log shows one command per trigger
    assert len([c for c in from_service.commands if c[2] != 0]) == len(from_service.triggers)


def mapped_example(tmp_path: Path, name: str, edit: tuple[str, str] | None = None) -> Config:
    """A worked example of configs/examples/, copied so that an edit stays in the test."""
    import shutil

    from ptdamp import configs
    from ptdamp.service.config import load

    folder = tmp_path / name
    shutil.copytree(configs.path("examples") / name, folder)
    path = folder / "ptdamp.toml"
    if edit:
        path.write_text(path.read_text().replace(*edit, 1))
    return load(str(path))


def test_a_mapped_bus_gives_the_result_of_the_shipped_contract(tmp_path):
    """Both worked examples (configs/examples/: J1939 with TSC1 in % of a reference torque and
    EEC1's engine speed; classic CAN with AUTOSAR profile 5) over the bus, two runs each, against
    the shipped contract's offline run at the same case, seed and tick phase: the mapping changes
    the frames, not the result. The same sum of four and 10 % line as the contract's own test
    above, for the same reasons. The classic example has no trace, and without it the rig cannot
    measure the service's tick phase (trace page 3): here its trace goes to a free ID (0x3F2).
    TSC1 carries the torque in steps of 0.52 N (1 % of the reference): the offline run holds the
    exact commands, so this step is inside the comparison."""
    contract = Config()
    cfgs = [mapped_example(tmp_path, "j1939"),
            mapped_example(tmp_path, "classic_p5", ("[roles.trace]\nenabled = false", "[roles.trace]\nframe_id = 0x3F2"))]
    pairs = []
    for k in range(2):
        for cfg in cfgs:
            rep, off = run_pair(tmp_path, "six_rule", "nominal", tag=f"-{Path(cfg.path).parent.name}-{k}", cfg=cfg)
            assert rep.missed == rep.missed_in_stalls, rep.line()
            assert rep.updates >= 150 and rep.zero_force_timeouts == 0 and sum(rep.rejected.values()) == 0
            # the offline run knows no bus: the mapped configuration's is the contract's
            assert off == demo.offline(contract, "six_rule", "nominal", rep.controller_tick_phase)
            pairs.append((rep, off))
    bus, offline = sum(rep.e2 for rep, _ in pairs), sum(off for _, off in pairs)
    assert abs(bus - offline) <= 0.10 * offline, [(rep.e2, off, rep.line()) for rep, off in pairs]


def test_the_commands_sent_through_a_j1939_mapping_are_the_cores(tmp_path):
    """The service's own log of a run on the J1939 example, replayed through a fresh controller:
    TSC1 echoes no event, and the replay pairs each command with its trigger as the engine does."""
    from dataclasses import replace

    from ptdamp.sim import replay

    cfg = mapped_example(tmp_path, "j1939")
    rep = demo.run_over_bus(cfg, "six_rule", "nominal", tmp_path / "rig.log", tmp_path,
                            service_record=tmp_path / "service.log")
    got = replay.replay(str(tmp_path / "service.log"), replace(cfg, controller=replace(cfg.controller,
                                                                                       strategy="six_rule")))
    print(rep.line(), got.line(), flush=True)
    assert got.equal, (got.line(), [m.line() for m in got.mismatches[:5]])


def test_a_service_killed_mid_run_leaves_a_record_of_every_command_up_to_100_ms_before(tmp_path):
    """Issue 26: SIGKILL 3 s into the tip-in. The service's live record then holds every
    command the rig received up to 0.1 s before the kill, with the same absolute times as the
    rig's log (a command is stamped before it went out, the rig's copy when it came in), and
    `ptdamp report` and `ptdamp replay` read it. The record is cut where the service last waited
    for the bus, after its answers' traces: every command in it computes again."""
    from ptdamp.drivers.codec import Codec
    from ptdamp.drivers.record import read_log
    from ptdamp.sim import replay, report

    cfg = Config()
    rig_log, service_log = tmp_path / "rig.log", tmp_path / "service.log"
    rep = demo.run_over_bus(cfg, "six_rule", "nominal", rig_log, tmp_path, service_record=service_log,
                            kill_service_at=3.0)
    killed = rep.service_killed_at
    assert killed is not None
    torque = Codec().frame_id("torque_command")
    at_rig = [f for f in read_log(str(rig_log)) if f.arbitration_id == torque]
    kept = {f.data: f.timestamp for f in read_log(str(service_log)) if f.arbitration_id == torque}
    due = [f for f in at_rig if f.timestamp <= killed - 0.1]
    assert len(due) >= 70, (len(due), rep.line())  # 2.9 s of triggers every 28-50 ms
    assert [f.timestamp for f in due if f.data not in kept] == [], (killed, rep.line())
    # absolute: each command's stamp in the service's record is the instant before it went out,
    # the rig's that of its arrival, a fraction of a millisecond later on this host
    gaps = [f.timestamp - kept[f.data] for f in at_rig if f.data in kept]
    assert all(0 < g < 0.05 for g in gaps), (min(gaps), max(gaps))
    assert len(at_rig) < rep.updates + rep.missed  # the rig went on unanswered after the kill
    log = report.read(str(service_log), cfg.actuator.latch_window)
    assert len([c for c in log.commands if c[2] != 0]) == len(kept) >= len(due)
    assert all(p.stat().st_size > 10_000 for p in report.draw(str(service_log), tmp_path / "fig"))
    got = replay.replay(str(service_log), cfg)
    assert got.equal and got.commands == len(kept), (got.line(), [m.line() for m in got.mismatches[:5]])

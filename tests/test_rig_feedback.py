"""The virtual rig's actuator faults and its ActuatorFeedback frames, run for real: VirtualRig in
this process on python-can's `virtual` bus, against a trivial answerer thread that answers every
CrankTrigger with a TorqueCommand at once and records every ActuatorFeedback.

Nothing here asserts timing. On a loaded machine an answer may still come late or miss its
window (the service's own misses and late latches, as opposed to the plan's); the assertions
hold either way: counts the plan fixes, one report per update, and the forces reported."""
from __future__ import annotations

import threading
import uuid
from dataclasses import replace

import numpy as np
import pytest

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.codec import Codec
from ptdamp.drivers.messages import ActuatorReport, TorqueOut, Trigger
from ptdamp.service.config import Config
from ptdamp.service.control.latches import Latch
from ptdamp.sim.rig import VirtualRig
from ptdamp.sim.timing import crank_events

# the rig runs in this process in real time: untraced by coverage (pyproject.toml)
pytestmark = pytest.mark.realtime

SEED = 3  # the rig's noise seed, which seeds its fault plan


def torque_of(event: int) -> float:
    """The answerer's command for a trigger: different for every event, on the Torque grid."""
    return round(1.0 + 0.1 * event, 3)


class Answerer(threading.Thread):
    """The controller's side at its most trivial: answers each trigger, records the feedback."""

    def __init__(self, channel: str):
        super().__init__(daemon=True)
        self.codec = Codec(consume=("crank_trigger", "actuator_feedback"), produce=("torque_command",))
        self.port = BusPort("virtual", channel)
        assert self.port.open()
        self.triggers: list[int] = []
        self.reports: list[ActuatorReport] = []
        self.stopping = threading.Event()

    def _take(self, timeout: float) -> bool:
        frame = self.port.recv(timeout)
        if frame is None:
            return False
        got = self.codec.decode(frame)
        if isinstance(got, Trigger):
            self.triggers.append(got.event)
            self.port.send(self.codec.pack(TorqueOut(torque_of(got.event), 1, got.event)))
        elif isinstance(got, ActuatorReport):
            self.reports.append(got)
        return True

    def run(self) -> None:
        while not self.stopping.is_set():
            self._take(0.01)  # blocks in python-can's queue: no busy loop
        while self._take(0.0):  # what the rig sent last is queued already (an in-process bus)
            pass

    def finish(self) -> None:
        self.stopping.set()
        self.join(5.0)
        assert not self.is_alive()
        self.port.close()


def run_rig(faults: str):
    """A 1 s run (about 25 updates, case 1) with `faults`; the zero-force timeout set out of
    reach, so a held force stays what was latched however many updates in a row are missed."""
    cfg = Config()
    cfg = replace(cfg, scenario=replace(cfg.scenario, duration=1.0),
                  actuator=replace(cfg.actuator, faults=faults, command_timeout=10.0))
    channel = f"rig-feedback-{uuid.uuid4().hex}"
    peer = Answerer(channel)
    port = BusPort("virtual", channel)
    assert port.open()
    rig = VirtualRig(cfg, port, crank_events(1, cfg.scenario.duration), noise_seed=SEED)
    u0 = rig.physics.u  # the force held before the first latch
    peer.start()
    try:
        rep = rig.run()
    finally:
        peer.finish()
        port.close()
    return rig, rep, peer, u0


def check_one_report_per_update_and_the_forces(rig, rep, peer, u0) -> list[ActuatorReport]:
    n = len(peer.triggers)
    assert n >= 20 and peer.triggers == list(range(n))  # every trigger heard, in order
    assert rep.updates + rep.missed == n
    reports = peer.reports
    assert sorted(r.event for r in reports) == list(range(n)), [r.event for r in reports]  # exactly one each
    latches = [r.latch for r in reports]
    assert latches.count(Latch.MISSED) == rep.missed
    assert latches.count(Latch.LATE) == rep.late_latches
    assert latches.count(Latch.ON_TIME) == rep.updates - rep.late_latches
    held = u0
    for r in reports:  # in the order the actuator sent them
        if r.latch == Latch.MISSED:
            assert r.torque == pytest.approx(held, abs=1e-3), r  # the force before it, held
        else:
            assert r.torque == pytest.approx(torque_of(r.event), abs=1e-6), r  # the answer, latched
        held = r.torque
        assert 0.0 <= r.held_for <= 0.65535
    assert sum(rep.missed_by_cause.values()) == rep.missed, rep.missed_by_cause
    return reports


def test_miss30_misses_the_plans_updates_whatever_the_answer_and_reports_each_update():
    rig, rep, peer, u0 = run_rig("miss30")
    reports = check_one_report_per_update_and_the_forces(rig, rep, peer, u0)
    n = len(peer.triggers)
    planned = [k for k in range(n) if rig.actuator.plan.fate(k).missed]
    assert len(planned) >= 3, planned  # the seed's plan misses some of this run's updates
    assert rep.injected_missed == len(planned) and rep.missed >= rep.injected_missed, rep.line()
    assert rep.missed_by_cause["injected by the fault plan"] == len(planned)
    by_event = {r.event: r for r in reports}
    for k in planned:  # answered at once, and still missed
        assert by_event[k].latch == Latch.MISSED, by_event[k]
    assert rep.faults == "miss30" and rep.injected_late == 0
    assert f"faults miss30: {len(planned)} missed" in rep.line()
    # a miss of the plan's is no stall of the machine's: only the service's own misses can be
    assert rep.missed_in_stalls <= rep.missed - rep.injected_missed


def test_late30_latches_the_plans_updates_late_at_the_answers_force():
    rig, rep, peer, u0 = run_rig("late30")
    reports = check_one_report_per_update_and_the_forces(rig, rep, peer, u0)
    n = len(peer.triggers)
    delay = rig.cfg.actuator.latch_delay
    planned = [k for k in range(n) if rig.actuator.plan.fate(k).late(delay)]
    assert len(planned) >= 3, planned
    by_event = {r.event: r for r in reports}
    for k in planned:  # late by the plan, unless the answer missed its window anyway
        assert by_event[k].latch in (Latch.LATE, Latch.MISSED), by_event[k]
    assert rep.injected_late == sum(by_event[k].latch == Latch.LATE for k in planned)
    assert rep.injected_late >= 1 and rep.late_latches >= rep.injected_late
    assert rep.injected_missed == 0
    # a late latch of the plan's is no stall of the machine's: only the service's own can be
    assert rep.late_in_stalls <= rep.late_latches - rep.injected_late


def test_without_faults_nothing_is_injected_and_every_update_is_still_reported():
    rig, rep, peer, u0 = run_rig("none")
    check_one_report_per_update_and_the_forces(rig, rep, peer, u0)
    assert rep.injected_missed == rep.injected_late == 0
    assert not np.any(rig.actuator.plan.missed) and "faults" not in rep.line()

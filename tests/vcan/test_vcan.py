"""The service and the virtual rig on a real SocketCAN vcan0 (kernel receive timestamps).

These run wherever vcan0 exists: inside User-Mode Linux via tests/vcan/run.sh (as CI does),
on a rig PC, or on a laptop with `ip link add dev vcan0 type vcan`. Elsewhere they skip.
"""
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(),
                                 reason="no vcan0 here: run tests/vcan/run.sh (User-Mode Linux) or create one")]


def test_kernel_receive_timestamps_are_on_the_wall_clock():
    from ptdamp.drivers.bus import BusPort
    from ptdamp.drivers.frame import Frame

    a, b = BusPort("socketcan", "vcan0"), BusPort("socketcan", "vcan0")
    assert a.open() and b.open()
    sent = time.time()
    a.send(Frame(0x110, bytes(8)))
    frame = b.recv(1.0)
    a.close(), b.close()
    assert frame is not None and frame.arbitration_id == 0x110
    assert 0.0 <= frame.timestamp - sent < 0.05  # the kernel stamped it, on time.time()'s clock


@pytest.fixture(scope="module")
def system_call_us():
    """What one system call costs here, in µs: the median of five batches of 20000 getppid()."""
    import os
    import statistics

    batches = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(20000):
            os.getppid()
        batches.append((time.perf_counter() - t) / 20000 * 1e6)
    print(f"a system call costs {statistics.median(batches):.1f} us here (batches {batches})", flush=True)
    return statistics.median(batches)


@pytest.mark.parametrize("plant", ["nominal", "all_three"])
def test_service_and_rig_on_vcan0(tmp_path, plant, system_call_us):
    """Two runs, compared in sum with the offline runs at the same tick phases, as
    tests/test_e2e.py does on udp_multicast. In the guest (one CPU, HZ=100, rig, service and
    kernel sharing it) a single six_rule run scattered -2.8 % to +12.5 % around offline over 10
    runs (mean +5 %: late latches, the service answering after the 2 ms latch delay), so one run
    put the 10 % line about one sigma out; the sum of two halves the variance, not the limit."""
    from dataclasses import replace

    from ptdamp.service.config import Config
    from ptdamp.sim import demo

    # One guest CPU: the rig is no hardware there but shares it with the service, so both run at
    # the rig's SCHED_FIFO priority (run.sh's chrt); with the service at its default 40 below
    # the rig, one run missed 7 updates, at the same priority 0-2 (16 of 16 runs).
    cfg = Config()
    cfg = replace(cfg, service=replace(cfg.service, realtime_priority=demo.RIG_PRIORITY))
    # The 10 % below was set in guests where a system call cost about 5.5 us
    # (docs/operation.md). On an AMD EPYC host it cost 13.2-16.8 us (system_call_us), the bare
    # echo answered 27 % of the triggers after the 2 ms latch delay (1.6 % before; `tests/vcan/
    # run.sh bench/echo_floor.py --interface socketcan --channel vcan0`), the service's round
    # trip was p50 1.5-2.6 ms, and single runs scattered +1 % to +91 % around offline. The
    # answer path is system calls (frames in, command and trace out), so where one costs more
    # than twice what it did, late latches are the machine's and the comparison cannot judge
    # the service. (An echo run as the gate let through one whose service runs were late.)
    if system_call_us > 2 * 5.5:
        pytest.skip(f"a system call costs {system_call_us:.1f} us in this guest, more than twice the 5.5 us where "
                    f"this test's limit was set")
    pairs, frozen = [], []
    # The rig flags every guest run SPOILED by its 1 ms rule (one slow CPU), so that cannot pick
    # the runs to judge. A run in which more than 2 updates were missed while the rig itself
    # stalled is one the machine froze (seen in CI: rig lateness p50 653 us against 150 us,
    # 16 of 16 misses inside its own stalls): it is run again, up to four runs per result. So is
    # one with more than 2 late latches inside those stalls: the stalled rig applies the force
    # when it runs again, so the run's timing is the machine's (a CI run with 2
    # misses, both in stalls, and 33 late latches, 0.0939 against 0.0639 offline).
    while len(pairs) < 2:
        rep = demo.run_over_bus(cfg, "six_rule", plant, tmp_path / f"run{len(pairs)}.log", tmp_path,
                                interface="socketcan", channel="vcan0")
        print(f"vcan0 {plant}: {rep.line()}; round trip {rep.answer_rtt_us}", flush=True)
        if rep.missed_in_stalls > 2 or rep.late_in_stalls > 2:
            frozen.append(rep.line())
            if len(frozen) > 2 * len(pairs) + 3:
                pytest.skip(f"no result: the machine froze the guest in {len(frozen)} runs: {frozen}")
            continue
        offline = demo.offline(cfg, "six_rule", plant, rep.controller_tick_phase)
        print(f"  offline {offline:.4f}")
        assert rep.updates + rep.missed >= 150
        # One guest CPU runs rig, service and kernel: a late answer may miss now and then, and a
        # miss while the rig itself stalled is the machine's (as tests/test_e2e.py counts them).
        # The limit is the guest's floor, not the service's: at the rig's priority the service
        # missed 0-2 per run outside the rig's stalls (16 runs; 0 in 4 runs on an idle host), and
        # the bare python-can echo in its place, doing no work at all, missed 1 of 451 outside
        # them (`tests/vcan/run.sh bench/echo_floor.py --interface socketcan --channel vcan0`).
        assert rep.missed - rep.missed_in_stalls <= 2, rep.line()
        assert sum(rep.rejected.values()) == 0
        pairs.append((rep.e2, offline))
    bus, off = sum(b for b, _ in pairs), sum(o for _, o in pairs)
    assert abs(bus - off) <= 0.10 * off, pairs


def test_every_command_on_vcan0_is_the_cores_for_what_the_service_received(tmp_path):
    """The closed loop's timing on vcan0 is the machine's as much as the service's (above: a
    guest that runs slow or freezes gives no result). What is the service's alone is that each
    command it sends is its control core's for the frames it received, in their order: its
    own log, replayed through a fresh controller (sim/replay.py), gives every command and every
    tick again, to one step of the DBC's resolution. A frozen run changes what was received and
    when, not that, so this test judges every run and skips none. Under bursts of misses, so the
    actuator's reports and the supervisor's rules are in it.

    It judges every command the service sent (its log's count), not one per trigger the rig
    sent: a guest frozen a second behind stops the service with the last triggers still in the
    kernel's queue (a CI guest: 139 commands for 151 triggers, the rig 1.0 s late at p99),
    and what the service never received it cannot answer."""
    from dataclasses import replace

    from ptdamp.service.config import Config
    from ptdamp.sim import demo, replay

    cfg = Config()
    cfg = replace(cfg, service=replace(cfg.service, realtime_priority=demo.RIG_PRIORITY),
                  actuator=replace(cfg.actuator, faults="burst"))
    rep = demo.run_over_bus(cfg, "six_rule", "nominal", tmp_path / "rig.log", tmp_path, interface="socketcan",
                            channel="vcan0", service_record=tmp_path / "service.log")
    got = replay.replay(str(tmp_path / "service.log"), cfg)
    print(f"vcan0: {rep.line()}; replay: {got.line()}", flush=True)
    assert got.equal, (got.line(), [m.line() for m in got.mismatches[:5]])


def test_logs_on_vcan0_are_stamped_by_the_kernel_and_keep_cause_before_effect(tmp_path):
    """On SocketCAN a recorded sent frame carries the kernel's timestamp of its echo: the rig's
    and the service's logs hold every frame each sent, no command before its trigger, and
    `ptdamp report` on the rig's log counts the misses the rig counted."""
    from dataclasses import replace

    from ptdamp.drivers.record import read_log
    from ptdamp.service.config import Config
    from ptdamp.sim import demo, report
    from tests.test_e2e import _commands_before_their_trigger

    # at the rig's priority, as in test_service_and_rig_on_vcan0: at its default 40 below the rig
    # on the guest's one CPU, the service with its record on answered at p50 11-13 ms in 14 of 16
    # runs on an AMD EPYC host, 149 of 151 updates missed, on this code and on older code
    cfg = Config()
    cfg = replace(cfg, service=replace(cfg.service, realtime_priority=demo.RIG_PRIORITY))
    # A run with more than 2 misses inside the rig's own stalls (the rule of
    # test_service_and_rig_on_vcan0) is run again, up to three runs. On an AMD EPYC host
    # one such run's service log lacked 10 of the 151 triggers (cause not found)
    frozen = []
    while True:
        rig_log, service_log = tmp_path / f"rig{len(frozen)}.log", tmp_path / f"service{len(frozen)}.log"
        rep = demo.run_over_bus(cfg, "six_rule", "nominal", rig_log, tmp_path, interface="socketcan",
                                channel="vcan0", service_record=service_log)
        print(rep.line(), flush=True)
        if rep.missed_in_stalls <= 2:
            break
        frozen.append(rep.line())
        if len(frozen) == 3:
            pytest.skip(f"no result: the machine froze the guest in {len(frozen)} runs: {frozen}")
    from_rig, from_service = report.read(str(rig_log)), report.read(str(service_log))
    # On SocketCAN a log stamps a sent trigger at its kernel echo, the rig at the instant before
    # its send; a guest frozen between the two (CI: one run, rig 4 misses, its log 3) delays the
    # send itself, so the rig may count more, but only misses inside its own stalls
    assert len(from_rig.missed) <= rep.missed <= len(from_rig.missed) + rep.missed_in_stalls, rep.line()
    for log in (from_rig, from_service):
        assert _commands_before_their_trigger(log) == []
    # what each side sent is in its own log, from the echo: every trigger, every command
    assert len(from_rig.triggers) == len(from_service.triggers) >= 150
    assert len([c for c in from_service.commands if c[2] != 0]) == len(from_service.triggers)
    stamps = [f.timestamp for f in read_log(str(service_log))]
    assert stamps == sorted(stamps)  # one clock, the kernel's, for both directions

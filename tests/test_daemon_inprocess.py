"""The daemon in-process, on a fake port: what it puts into ControllerStatus, frame by frame."""
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ptdamp.drivers.codec import RIG_TX, Codec
from ptdamp.drivers.messages import StatusOut
from ptdamp.service import checks
from ptdamp.service.control.safety import Fault
from ptdamp.service.daemon import Daemon
from tests.fake_port import FakePort
from tests.test_checks import finish_reload


RIG = Codec(produce=RIG_TX, consume=())


def frame(name: str, signals: dict, t: float, rig: Codec = RIG):
    """A frame the rig sends, stamped t."""
    return replace(rig.encode(name, signals), timestamp=t)


def in_process(tmp_path, text: str = "") -> tuple[Daemon, FakePort]:
    """A daemon on a fake port, from a config file with `text`."""
    path = tmp_path / "rig.toml"
    path.write_text(text)
    port = FakePort()
    return Daemon(checks.check(str(path)), port), port


def _status(daemon: Daemon, port: FakePort, t: float) -> StatusOut:
    listener = Codec(consume=("status",), produce=())
    port.sent.clear()
    daemon.tick(t)
    return next(s for s in map(listener.decode, port.sent) if isinstance(s, StatusOut))


def test_status_carries_the_clamp_and_slew_bits_of_the_commands_since_the_last_status(tmp_path):
    daemon, port = in_process(tmp_path, "[limits]\nu_min = -1.0\nu_max = 1.0\n")  # the -3 N demand is always clamped
    t = 100.0
    for k in range(40):  # 40 ms of encoder and demand, then the tick
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3))
        if k % 10 == 0:
            daemon.on_frame(frame("DriverDemand", {"Force": -3.0}, t + k * 1e-3))
    daemon.learn()
    assert not Fault(_status(daemon, port, t + 0.040).faults) & (Fault.CLAMPED | Fault.SLEW_LIMITED)
    for n in range(3):  # three updates whose commands the clamp holds back
        daemon.on_frame(frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                              "Event": n}, t + 0.041 + 0.001 * n))
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02 + 0.001 * n}, t + 0.041 + 0.001 * n))
    daemon.learn()
    assert Fault(_status(daemon, port, t + 0.050).faults) & Fault.CLAMPED
    assert not Fault(_status(daemon, port, t + 0.051).faults) & Fault.CLAMPED  # since the last status only


def test_supervisor_status_once_a_second_carries_the_mode_rules_and_counts_of_the_actuators_reports(tmp_path):
    from ptdamp.drivers.messages import SupervisorStatusOut
    from ptdamp.service.control.latches import Latch

    daemon, port = in_process(tmp_path)
    listener = Codec(consume=("supervisor_status",), produce=())

    def sent_status():
        out = [s for s in map(listener.decode, port.sent) if isinstance(s, SupervisorStatusOut)]
        port.sent.clear()
        return out

    t = 100.0
    for k in range(40):
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3))
        if k % 10 == 0:
            daemon.on_frame(frame("DriverDemand", {"Force": -3.0}, t + k * 1e-3))
    daemon.tick(t + 0.040)
    assert sent_status() == [SupervisorStatusOut(0, 0, 0, 0, 0)]
    daemon.tick(t + 0.070)
    assert sent_status() == []  # not again within the second
    for n in range(20):  # 20 updates, 12 reported missed and 2 late: the timing rule holds
        tn = t + 0.1 + 0.04 * n
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, tn))
        daemon.on_frame(frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                              "Event": n}, tn))
        latch = Latch.MISSED if n < 12 else (Latch.LATE if n < 14 else Latch.ON_TIME)
        daemon.on_frame(frame("ActuatorFeedback", {"AppliedTorque": -3.0, "Event": n, "Latch": latch,
                                                   "HeldFor": 0.04}, tn + 0.005))
        daemon.learn()
    daemon.tick(t + 1.05)
    (status,) = sent_status()
    assert (status.mode, status.rules, status.missed, status.late, status.lost) == (1, 1, 12, 2, 0)
    # the journal's counts: the body on target, so no command needed the authority bound; twelve
    # misses in a row tripped the held rule too, which the latches since have cleared
    assert ("supervisor expected_hold (missed 12, late 2, lost frames 0, capped 0; trips held 1, timing 1)"
            in daemon._status_line())


def test_a_reload_is_checked_beside_the_loop_which_answers_with_the_running_design_meanwhile(tmp_path, monkeypatch):
    import threading

    from ptdamp.drivers.messages import CommandSample

    daemon, port = in_process(tmp_path)
    path = tmp_path / "rig.toml"
    old = daemon.controller.design
    listener = Codec(consume=("torque_command",), produce=())
    release, real = threading.Event(), checks.check
    monkeypatch.setattr(checks, "check", lambda p: release.wait(10) and real(p))  # a check that takes its time
    path.write_text("[weights]\nq_xb = 2e7\n")
    daemon.reloads.start(daemon.cfg.path)
    t = 100.0
    for n in range(5):  # five triggers while the new file is being checked: each answered at once
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + 0.03 * n))
        daemon.on_frame(frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                              "Event": n}, t + 0.03 * n))
    answers = [s for s in map(listener.decode, port.sent) if isinstance(s, CommandSample)]
    assert len(answers) == 5 and not daemon.reloads.pending.done() and daemon.controller.design is old
    release.set()
    finish_reload(daemon)
    assert daemon.counts.reloads == 1 and daemon.controller.design.settings.weights.q_xb == 2e7


def test_kernel_drops_reach_the_supervisor_where_they_are_frames_it_consumes_and_never_twice(tmp_path):
    """A dropped encoder frame is also a gap in its alive counter: the larger of the two counts.
    On a port whose drops take in other IDs (udp_multicast, or SocketCAN with its own frames
    echoed for the record) only the gaps count."""
    frames = [frame("BodyEncoder", {"Position": -0.02}, 100.0 + 1e-3 * k) for k in range(8)]
    lost = {}
    for consumed in (True, False):
        daemon, port = in_process(tmp_path)
        port.drops_are_consumed = consumed
        for f in frames[:3] + frames[5:]:  # two frames lost on the way: a gap of 2 in the counter
            daemon.on_frame(f)
        port.drops = 3  # the kernel dropped three (two of them the gap's, one of another ID)
        daemon.tick(100.01)
        lost[consumed] = daemon.controller.supervisor.counts["lost frames"]
    assert lost == {True: 3, False: 2}


def running(daemon: Daemon, t: float = 100.0) -> float:
    """60 ms of the rig's encoder and demand frames from t, ticked every 30 ms and learnt: a
    daemon at rest and active. Returns t."""
    for k in range(60):
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3))
        if k % 10 == 0:
            daemon.on_frame(frame("DriverDemand", {"Force": -3.0}, t + k * 1e-3))
        if k % 30 == 29:
            daemon.tick(t + k * 1e-3)
    daemon.learn()
    return t


def test_after_a_stall_a_trigger_is_answered_on_the_queued_samples_not_in_fallback(tmp_path):
    """The loop froze for 30 ms (the host, a collection): the samples of that time wait in the
    queue, and the last one learnt is older than the encoder timeout (20 ms). Answered first,
    as triggers are, the command would go out in fallback."""
    from ptdamp.drivers.messages import CommandSample

    daemon, port = in_process(tmp_path)
    listener = Codec(consume=("torque_command",), produce=())
    t = running(daemon)
    for k in range(60, 90):  # the stall: 30 samples queued, none learnt
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3))
    port.sent.clear()
    daemon.on_frame(frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                          "Event": 7}, t + 0.0895))
    answer = next(s for s in map(listener.decode, port.sent) if isinstance(s, CommandSample))
    assert answer.mode == 1 and answer.event == 7  # active


def test_a_tick_the_loop_was_late_for_is_decided_on_the_frames_queued_meanwhile(tmp_path):
    """The loop froze for 30 ms past a deadline: the samples of that time wait in the socket, and
    the last one learnt is older than the encoder timeout (20 ms) at the deadline. Ticked
    before it drains them, the service would report fallback, and the next answer would go out
    on feed-forward alone (the tick's u(k) invalid), with fresh measurements in the queue."""
    daemon, port = in_process(tmp_path)
    t = running(daemon)
    port.queued = [frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3) for k in range(60, 90)]
    status = _status(daemon, port, t + 0.089)
    assert status.mode == 1 and not port.queued  # active, on the samples of the stall


def test_a_late_loop_answers_each_trigger_on_the_tick_before_it_in_time(tmp_path, monkeypatch):
    """The loop comes to the deadline t_k 10 ms late: a trigger stamped before t_k and one after
    it wait in the socket. Offline the second would be answered on the tick at t_k; answered
    first, as frames are, it went out on the tick a period before, a period stale, and beside
    busy loops six_rule ran away with no update missed (service/daemon.py, tick)."""
    daemon, port = in_process(tmp_path)
    t = running(daemon)  # ticks at t + 29 ms and t + 59 ms
    answered = {}
    answer = daemon.answer
    monkeypatch.setattr(daemon, "answer", lambda trig, held=None: answered.setdefault(
        trig.event, answer(trig, held).trace.t_k))

    def trigger(event, at):
        return frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002, "Event": event}, at)

    port.queued = [frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3) for k in range(60, 100)]
    port.queued.insert(25, trigger(7, t + 0.085))
    port.queued.insert(36, trigger(8, t + 0.0955))
    daemon.tick(t + 0.089)
    assert answered == {7: pytest.approx(t + 0.059), 8: pytest.approx(t + 0.089)}
    assert not port.queued


def test_a_late_answer_is_counted_against_the_part_of_its_way_that_took_longest():
    from ptdamp.service.counts import AnswerSplit

    split = AnswerSplit(late_after=0.002, missed_after=0.005)
    ms = 1e-3
    # arrived, loop turned to the bus, loop held it decoded, command sent (s)
    assert split.add(0.0, -0.010, 0.5 * ms, 0.8 * ms) is None  # in time: nothing counted
    assert split.add(0.0, 2.5 * ms, 2.6 * ms, 3.0 * ms) is None  # late, in the window: the loop was busy
    missed = split.add(0.0, -0.010, 6.0 * ms, 6.4 * ms)  # past the window: the wake-up took 6 ms
    assert missed == pytest.approx({"loop busy": 0.0, "delivery": 6.0 * ms, "answering": 0.4 * ms})
    split.add(0.0, 0.1 * ms, 0.3 * ms, 5.5 * ms)  # past the window: the update and the send
    assert split.late == {"loop busy": 1, "delivery": 1, "answering": 1}
    assert split.missed == {"loop busy": 0, "delivery": 1, "answering": 1}
    assert split.summary() == ("after the latch delay 3 (loop busy 1, delivery 1, answering 1), of them past "
                               "the latch window 2 (delivery 1, answering 1)")


@given(st.floats(0, 0.02), st.floats(-0.05, 0.02), st.floats(0, 0.02), st.floats(0, 0.02))
def test_the_parts_of_a_late_answer_add_up_to_its_latency(arrived, turned, wait, work):
    """The loop holds a frame only after it turned to the bus and after the frame arrived."""
    from ptdamp.service.counts import AnswerSplit

    held = max(arrived, turned) + wait
    parts = AnswerSplit(0.0, 0.0).add(arrived, turned, held, held + work)
    if held + work > arrived:
        assert min(parts.values()) >= 0 and sum(parts.values()) == pytest.approx(held + work - arrived, abs=1e-12)


def test_the_journal_gives_each_answer_past_the_window_and_the_count_by_cause_as_the_demo_reads_them(tmp_path, caplog):
    """The rig's report carries the service's own account of its late answers (sim/demo.py)."""
    import logging

    from ptdamp.sim.demo import service_account

    daemon, port = in_process(tmp_path)
    t = daemon.wall() - 0.5
    for k in range(40):
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3))
    daemon.learn()
    port.recv_began = daemon.mono()  # the loop turned to the bus long after the trigger came
    send = port.send

    def stamped(f):
        port.now = daemon.wall()
        return send(f)
    port.send = stamped
    with caplog.at_level(logging.INFO, logger="ptdamp"):
        daemon.on_frame(frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                              "Event": 9}, t + 0.040))
        daemon.shutdown()
    late, misses = service_account(caplog.text)
    assert late == "after the latch delay 1 (loop busy 1), of them past the latch window 1 (loop busy 1)"
    assert len(misses) == 1 and misses[0].startswith("answer to event 9 past the latch window (")
    assert "loop busy 4" in misses[0]  # 0.46 s and more, in ms


def test_the_warm_up_of_the_answer_path_changes_nothing_the_service_sends_counts_or_decides(tmp_path, monkeypatch):
    """Daemon.rehearse runs decode, answer and pack dry before every wait of the loop. Run
    before every call here, it must leave every frame sent (commands with their alive counters,
    traces, statuses), every count and every decision as they are without it: a rehearsal that
    moved a counter, counted a frame or counted a cap would show. The body swings off target and
    encoder frames go missing, so the loss rule puts the supervisor in gentle, whose cap the
    answer computes and the settling counts."""
    from ptdamp.drivers.codec import Codec as Real

    def run(warm: bool):
        (tmp_path / "rig.toml").write_text("")
        clock, port = [100.0], FakePort()
        daemon = Daemon(checks.check(str(tmp_path / "rig.toml")), port, wall=lambda: clock[0])
        dry, rig = [], Codec(produce=RIG_TX, consume=())  # the rig's counters from the start in each run
        monkeypatch.setattr(daemon.codec, "rehearse_pack", lambda m: dry.append(m) or Real.rehearse_pack(daemon.codec, m))

        def at(t, call, *args):
            clock[0] = port.now = t
            if warm:
                daemon.rehearse()
            call(*args)

        t = 100.0
        for n in range(60):
            tn = t + 0.04 * n
            for k in range(4):
                sample = frame("BodyEncoder", {"Position": -0.02 + 0.012 * (-1) ** (n // 3)}, tn + 0.01 * k, rig)
                if not (n >= 10 and k == 2):  # from the tenth period on, one frame in four lost on the way
                    at(tn + 0.01 * k, daemon.on_frame, sample)
            at(tn, daemon.on_frame, frame("DriverDemand", {"Force": -3.0}, tn, rig))
            at(tn + 0.031, daemon.learn)
            at(tn + 0.032, daemon.on_frame, frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0,
                                                                   "LatchDelay": 0.002, "Event": n % 256}, tn + 0.032, rig))
            at(tn + 0.037, daemon.learn)
            at(tn + 0.039, daemon.tick, tn + 0.039)
        c = daemon.controller
        return ([(f.arbitration_id, bytes(f.data)) for f in port.sent], vars(daemon.counts),
                dict(daemon.codec.rejected), dict(daemon.codec.lost), dict(c.supervisor.counts),
                dict(c.supervisor.trips), daemon._status_line(),
                [vars(rx.counter) for rx in daemon.codec._rx.values()]), dry  # the alive-counter checks' state

    cold, none = run(False)
    warm, dry = run(True)
    assert not none and len(dry) > 200 and any(m.mode == 1 for m in dry)  # the fuzzy blend's way, not only fallback
    assert cold[4]["capped"] > 0 and cold[5]["loss"] > 0
    assert warm == cold


def test_a_frame_that_comes_in_during_the_warm_up_is_taken_at_once_and_the_warm_up_given_up(tmp_path, monkeypatch):
    """A trigger that comes in while the loop warms its answer path waits for one step of the
    warm-up at most: it is answered there and then, what came with it is learnt, and the rest
    of the warm-up is dropped (Daemon._came_in)."""
    from ptdamp.drivers.messages import CommandSample

    daemon, port = in_process(tmp_path)
    listener = Codec(consume=("torque_command",), produce=())
    t = 100.0
    for k in range(40):
        daemon.on_frame(frame("BodyEncoder", {"Position": -0.02}, t + k * 1e-3))
    daemon.on_frame(frame("DriverDemand", {"Force": -3.0}, t))
    daemon.tick(t + 0.040)
    trigger = {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002}
    daemon.on_frame(frame("CrankTrigger", {**trigger, "Event": 0}, t + 0.041))  # the frame the warm-up answers dry
    packed = []
    monkeypatch.setattr(daemon.codec, "rehearse_pack", packed.append)
    port.queued = [frame("BodyEncoder", {"Position": -0.021}, t + 0.0415),
                   frame("CrankTrigger", {**trigger, "Event": 1}, t + 0.042)]
    port.sent.clear()
    daemon.rehearse()
    commands = [c for c in map(listener.decode, port.sent) if isinstance(c, CommandSample)]
    assert [c.event for c in commands] == [1] and not port.queued
    assert not daemon._inputs and daemon._taken_in == daemon._received  # the sample with it learnt as well
    assert packed == []  # the rest of the warm-up dropped: the trigger's own way has run
    port.sent.clear()
    daemon.rehearse()  # nothing in the socket: the whole warm-up, and nothing sent
    assert len(packed) == 1 and port.sent == []

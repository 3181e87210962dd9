"""`ptdamp replay`: the service's log of a run is enough to compute every command again.

In-process here, with the loop's wake-ups drawn at random (punctual, or stalled for up to
40 ms so frames come in batches): the daemon's commands depend on those wake-ups, and the
replay must find every one of them from the log alone. A daemon that takes its input in in
another order than received (as it did before page 4: the actuator's reports at once, the
samples later) is caught. tests/test_e2e.py and tests/vcan/test_vcan.py replay real runs.
"""
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ptdamp.drivers.codec import RIG_TX, Codec
from ptdamp.drivers.messages import ActuatorReport, CommandSample
from ptdamp.service.control.latches import Latch
from ptdamp.drivers.record import Recorder
from ptdamp.service import checks
from ptdamp.service.config import load
from ptdamp.service.daemon import Daemon
from ptdamp.sim import replay
from tests.fake_port import FakePort

RIG = Codec(produce=RIG_TX, consume=())
LISTENER = Codec(consume=("torque_command",), produce=())
PERIOD, LATCH_DELAY, WINDOW = 0.030, 0.002, 0.005
TRIGGER_ID = RIG.frame_id("crank_trigger")


def _frame(name, signals, t):
    return replace(RIG.encode(name, signals), timestamp=t)


class ReportsAtOnce(Daemon):
    """The daemon as it was before page 4: the actuator's reports taken in as they came, ahead
    of the samples received before them and still queued."""

    def on_frame(self, frame):
        super().on_frame(frame)
        if self._inputs and isinstance(self._inputs[-1], ActuatorReport):
            r = self._inputs.pop()
            self.controller.actuator(r.t, r.event, r.torque, r.latch)


def run_in_process(tmp_path, seed: int, daemon_class=Daemon, strategy: str = "six_rule"):
    """1.5 s of encoder (1 kHz), demand (100 Hz) and crank triggers, the actuator reporting each
    update latched or (a third of them) missed; the loop wakes every millisecond or stalls.
    Returns the log's path and the configuration."""
    rng = np.random.default_rng(seed)
    path = tmp_path / "rig.toml"
    path.write_text(f'[controller]\nstrategy = "{strategy}"\n')
    port = FakePort()
    daemon = daemon_class(checks.check(str(path)), port)
    t0 = 1.8e9  # a wall-clock stamp, as the bus gives (a BLF log takes nothing before 1990 for one)
    end = t0 + 1.5
    timeline = []  # (t, frame) the rig sends, not yet delivered
    for k in range(int((end - t0) * 1000)):
        t = t0 + k * 1e-3 + rng.uniform(0, 50e-6)
        x = -0.02 + 0.003 * np.sin(2 * np.pi * 4 * (t - t0)) * (t - t0 > 0.4)
        timeline.append((t, _frame("BodyEncoder", {"Position": round(x, 5)}, t)))
        if k % 10 == 3:
            timeline.append((t + 2e-4, _frame("DriverDemand", {"Force": -3.0 if t - t0 < 0.4 else 3.0}, t + 2e-4)))
    t, event = t0 + 0.05, 0
    while t < end:
        timeline.append((t, _frame("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 1000.0,
                                                    "LatchDelay": LATCH_DELAY, "Event": event % 256}, t)))
        t, event = t + rng.uniform(0.028, 0.050), event + 1
    timeline.sort(key=lambda x: x[0])
    deadline, now, answered, applied = t0 + PERIOD, t0, 0, 0.0
    triggered = {}  # event -> the stamp of its latest trigger delivered
    while timeline or now < end:
        stalled = rng.random() < 0.03
        now += rng.uniform(0.005, 0.040) if stalled else 1e-3
        port.now = now
        while timeline and timeline[0][0] <= now:
            t, f = timeline.pop(0)
            port.queued.append(f)
            if f.arbitration_id == TRIGGER_ID:
                triggered[RIG.decode_any(f)[1]["Event"]] = t
        if now >= deadline:
            daemon.tick(deadline)
            deadline += PERIOD * (1 + int((now - deadline) // PERIOD))
        else:
            daemon.drain()
            daemon.learn()
        # the actuator reports each update at its latch instant, or when its window closes
        for f in port.sent[answered:]:
            cmd = LISTENER.decode(f)
            if isinstance(cmd, CommandSample):
                missed = rng.random() < 0.3
                at = triggered[cmd.event] + (WINDOW if missed else LATCH_DELAY)
                applied = applied if missed else cmd.torque
                report = _frame("ActuatorFeedback", {"AppliedTorque": applied, "Event": cmd.event,
                                                     "Latch": Latch.MISSED if missed else Latch.ON_TIME,
                                                     "HeldFor": 0.03}, max(at, now + 1e-6))
                timeline.append((report.timestamp, report))
        answered = len(port.sent)
        timeline.sort(key=lambda x: x[0])
    log = tmp_path / "service.log"
    recorder = Recorder(str(log))
    for f, received in port.log:
        recorder.write(f, rx=received)
    recorder.close()
    return log, load(str(path)), daemon


@pytest.mark.study
@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_the_log_is_enough_to_compute_every_command_whatever_the_loops_wake_ups(tmp_path_factory, seed):
    log, cfg, daemon = run_in_process(tmp_path_factory.mktemp("replay"), seed)
    got = replay.replay(str(log), cfg)
    assert got.commands == daemon.counts.commands > 30
    # every tick the daemon computed, but the last, whose trace waits for a quiet moment the run
    # ends before (a fixed floor of 45 ticks failed for seed 45: its stalls skipped 6 periods)
    assert daemon.counts.ticks - 1 <= got.ticks <= daemon.counts.ticks and daemon.counts.ticks > 30
    assert got.equal, (got.line(), [m.line() for m in got.mismatches[:5]])


@pytest.mark.parametrize("strategy", ["timing_aware", "none"])
def test_other_laws_replay_too(tmp_path, strategy):
    log, cfg, daemon = run_in_process(tmp_path, 7, strategy=strategy)
    got = replay.replay(str(log), cfg)
    assert got.commands == daemon.counts.commands and got.equal, (got.line(), [m.line() for m in got.mismatches[:5]])


def test_a_daemon_that_takes_reports_in_out_of_order_is_caught(tmp_path):
    """The same wake-ups, the reports taken in ahead of the samples received before them: some
    commands then come out otherwise than the order of the log gives, and the replay says so."""
    caught = 0
    for seed in range(3):
        (tmp_path / str(seed)).mkdir()
        log, cfg, _ = run_in_process(tmp_path / str(seed), seed, daemon_class=ReportsAtOnce)
        caught += len(replay.replay(str(log), cfg).mismatches)
    assert caught > 0


def test_a_retuned_configuration_does_not_replay_the_run(tmp_path):
    log, cfg, _ = run_in_process(tmp_path, 3)
    retuned = replace(cfg, controller=replace(cfg.controller, v_max=0.5 * cfg.controller.v_max))
    got = replay.replay(str(log), retuned)
    assert len(got.mismatches) > 0.3 * got.commands


def test_a_command_the_log_holds_without_its_trace_is_not_called_replayed(tmp_path):
    """A command whose trace frames the bus refused (ENOBUFS on SocketCAN) cannot be computed
    again: the replay counts it as sent and not compared, and does not call the run equal."""
    _, cfg, daemon = run_in_process(tmp_path, 5)
    torque, trace = RIG.frame_id("torque_command"), RIG.frame_id("trace")
    last = max(i for i, (f, _) in enumerate(daemon.port.log) if f.arbitration_id == torque)
    log = tmp_path / "traceless.log"
    recorder = Recorder(str(log))
    for i, (f, received) in enumerate(daemon.port.log):
        if not (i > last and f.arbitration_id == trace):
            recorder.write(f, rx=received)
    recorder.close()
    got = replay.replay(str(log), cfg)
    assert (got.sent, got.commands, got.equal) == (daemon.counts.commands, daemon.counts.commands - 1, False)
    assert "1 of the" in got.line()

"""The daemon as a real subprocess on a real bus interface (udp_multicast), with a unix
datagram socket as its systemd."""
import signal
import time

import numpy as np
import pytest

from ptdamp.drivers.messages import Reason
from ptdamp.service.control.model import PlantParams
from ptdamp.service.control.sdc import H2Weights, NoiseModel, design
from tests.rig_peer import RigPeer, ServiceProcess, free_udp_port

# the rig (or the peer) runs in this process in real time: a coverage tracer would slow it
# until the rig flags its runs spoiled (pyproject.toml)
pytestmark = pytest.mark.realtime

CONFIG = """
[bus]
interface = "udp_multicast"
port = {port}
[limits]
encoder_timeout = 0.02
[service]
log_level = "{level}"
"""


@pytest.fixture
def rig(tmp_path):
    port = free_udp_port()
    made = []

    def start(extra: str = "", level: str = "INFO"):
        daemon = ServiceProcess(tmp_path, CONFIG.format(port=port, level=level) + extra, name="rig",
                                watchdog_usec=200000)
        peer = RigPeer(port)
        made.append((daemon, peer))
        # READY needs valid encoder frames: keep the rig playing until it comes
        assert daemon.wait_for("READY=1", 15.0, while_doing=lambda: peer.play(0.05)), daemon.log_text()
        return daemon, peer

    yield start
    for daemon, peer in made:
        peer.close()
        daemon.close()


def _since(items, t0):
    return [x for x in items if x[0] >= t0]


def assert_active_unless_the_peer_stalled(peer, t0, timeout=0.02):
    """Every command and every ControllerStatus after t0 is `active`, except within 0.1 s after
    the peer itself left a gap of more than the encoder timeout between valid frames (then
    fallback is the right answer). The status frames once had no such excuse: on a frozen CI
    host (every e2e run there spoiled) one failed `Mode == 1 and RejectedCrc == 0`
    in a run whose commands this check passed (which half, its log did not say)."""
    stalls = peer.stalls(t0, timeout * 0.9)
    excused = lambda t: any(a < t <= b + 0.1 for a, b in stalls)
    wrong = [(t, c) for t, c in _since(peer.heard.commands, t0) if c.mode != 1 and not excused(t)]
    wrong += [(t, s) for t, s in _since(peer.heard.status, t0) if s["Mode"] != 1 and not excused(t)]
    assert not wrong, (wrong[:3], stalls)


def test_ready_one_valid_command_per_trigger_watchdog_and_status(rig):
    daemon, peer = rig()
    sent0, t0 = len(peer.sent_events), time.time()
    peer.play(2.0)
    peer.play(0.05, trigger_every=10.0)  # let the last answers arrive
    events = peer.sent_events[sent0:]
    assert len(events) >= 50
    answers = peer.answers(events)
    assert set(answers.values()) == {1}, {e: n for e, n in answers.items() if n != 1}  # exactly one each
    assert not peer.heard.bad_commands, peer.heard.bad_commands[:3]  # every command: good counter and CRC
    assert_active_unless_the_peer_stalled(peer, t0)
    # at rest on target: the demand, to half a DBC step, from the very first command (before
    # READY too) and whatever either side's stalls did, since a fallback at rest also sends the
    # demand. A service that acted on 0 N before its first demand frame once kicked itself here
    # (-4.8 N) and rang for over a second; a warm-up hid that until a frozen CI host stretched it.
    torques = [c.torque for _, c in peer.heard.commands]
    assert np.allclose(torques, -3.0, atol=0.001), torques
    msgs = daemon.drain()
    assert any(m == "WATCHDOG=1" for m in msgs)
    assert any(m.startswith("STATUS=mode active") for m in msgs)
    # nothing the loop does raised on the way: the answers, the learning, the warm-up before each wait
    assert "; internal errors 0;" in [m for m in msgs if m.startswith("STATUS=")][-1]
    status = _since(peer.heard.status, t0)
    assert len(status) >= 55, (len(status), daemon.log_text()[-500:])  # one per 30 ms period
    assert all(s["RejectedCrc"] == 0 for _, s in status), [s for s in status if s[1]["RejectedCrc"]][:3]
    pages = {int(s["Page"]) for _, s in peer.heard.trace}
    assert pages == {0, 1, 2, 3, 4}  # commands, t* and r, weights, the tick instant and hold, newest sample
    # the peer's triggers say 800 rpm: 180 deg of crank to the next one take 37.5 ms
    holds = {round(s["Hold"], 5) for t, s in peer.heard.trace if t > t0 and int(s["Page"]) == 3}
    assert holds == {0.0375}, holds


def test_encoder_dropout_falls_back_and_recovers(rig):
    daemon, peer = rig()
    peer.play(0.5)
    t_gap = time.time()
    peer.play(0.4, encoder=False)
    t_back = time.time()
    peer.play(0.6)
    during = [c for t, c in peer.heard.commands if t_gap + 0.05 < t < t_back]
    after = [c for t, c in peer.heard.commands if t > t_back + 0.1]
    assert during and all(c.mode == 2 for c in during)  # fallback
    assert np.allclose([c.torque for c in during], -3.0, atol=1e-6)  # feed-forward only
    assert after
    assert_active_unless_the_peer_stalled(peer, t_back + 0.1)
    fb_status = [s for t, s in peer.heard.status if t_gap + 0.05 < t < t_back]
    assert fb_status and all(s["Mode"] == 2 and int(s["Faults"]) & 1 for s in fb_status)
    assert "mode fallback" in daemon.log_text() and daemon.log_text().rfind("mode active") > \
        daemon.log_text().find("mode fallback")


@pytest.mark.parametrize("corruption,reason_signal", [("crc", "RejectedCrc"), ("counter", "RejectedCounter"),
                                                       ("length", "RejectedOther")])
def test_corrupted_stream_is_rejected_and_counted_while_commands_continue(rig, corruption, reason_signal):
    daemon, peer = rig()
    t0 = time.time()
    sent0 = len(peer.sent_events)
    peer.play(1.5, corrupt_every=10, corrupt=corruption)  # 150 bad encoder frames
    peer.play(0.1, trigger_every=10.0)
    assert set(peer.answers(peer.sent_events[sent0:]).values()) == {1}
    assert_active_unless_the_peer_stalled(peer, t0)  # 9 of 10 good: the corruption never causes a fallback
    last = peer.heard.status[-1][1]
    assert last[reason_signal] >= 100
    msgs = daemon.drain()
    status_lines = [m for m in msgs if m.startswith("STATUS=")]
    assert f"{ {'crc': Reason.CRC, 'counter': Reason.COUNTER, 'length': Reason.LENGTH}[corruption].value} " \
        in status_lines[-1]


def _steady_uk(trace, t_from):
    uk = [s["UK"] for t, s in trace if t > t_from and int(s["Page"]) == 0]
    return float(np.median(uk[-20:]))


def test_sighup_bad_file_keeps_running_good_file_changes_gains(rig):
    daemon, peer = rig()
    # hold the body 1 mm above the target: u(k) settles at demand + DC gain x 1 mm
    peer.play(2.0, x_b=-0.019)
    dc = {}
    for q in (1e7, 1e8):
        d = design(PlantParams(), H2Weights(q_xb=q), NoiseModel(), 0.03)
        dc[q] = (d.c_c @ np.linalg.solve(np.eye(6) - d.a_c, d.b_c) + d.d_c).item()
    before = _steady_uk(peer.heard.trace, 0)
    assert before == pytest.approx(-3.0 + dc[1e7] * 1e-3, abs=0.02)

    good_text = daemon.config.read_text()
    daemon.config.write_text(good_text + "[weights]\nq_xb = -5.0\n")
    t_bad = time.time()
    daemon.signal(signal.SIGHUP)
    peer.play(1.0, x_b=-0.019)
    assert "reload refused" in daemon.log_text() and "[weights] q_xb = -5.0: allowed range" in daemon.log_text()
    assert daemon.proc.poll() is None
    assert _steady_uk(peer.heard.trace, t_bad) == pytest.approx(before, abs=0.01)
    assert any(m.startswith("RELOADING=1") for m in daemon.drain())

    daemon.config.write_text(good_text + "[weights]\nq_xb = 1.0e8\n")
    t_good = time.time()
    daemon.signal(signal.SIGHUP)
    # the new design solves beside the loop (about a second for timing_aware's gain table,
    # which every design holds for the supervisor): the loop keeps answering meanwhile
    deadline = time.monotonic() + 20.0
    while "reloaded" not in daemon.log_text() and time.monotonic() < deadline:
        peer.play(0.1, x_b=-0.019)
    assert "reloaded" in daemon.log_text()
    t_applied = time.time()
    peer.play(1.5, x_b=-0.019)
    after = _steady_uk(peer.heard.trace, t_applied)
    assert after == pytest.approx(-3.0 + dc[1e8] * 1e-3, abs=0.02)
    cmds = _since(peer.heard.commands, t_good)
    assert cmds
    assert_active_unless_the_peer_stalled(peer, t_good)  # no fallback across the reload


def test_sigterm_sends_off_and_exits_zero_within_a_second(rig):
    daemon, peer = rig()
    peer.play(0.3)
    t0 = time.monotonic()
    daemon.signal(signal.SIGTERM)
    while daemon.proc.poll() is None and time.monotonic() - t0 < 3.0:
        peer.play(0.01, trigger_every=10.0)
    elapsed = time.monotonic() - t0
    assert daemon.proc.returncode == 0, daemon.log_text()
    assert elapsed < 1.0
    peer.play(0.05, trigger_every=10.0)
    assert peer.heard.commands[-1][1].mode == 0 and peer.heard.commands[-1][1].torque == 0.0
    assert any(m == "STOPPING=1" for m in daemon.drain())

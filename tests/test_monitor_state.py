"""The monitor's picture of a bus (service/monitor/state.py), from frames made here: the
reduction to pixel columns against brute force, the queue's bound, and what the counters, the
lanes and the latency histogram make of the service's and the rig's frames."""
import time

import numpy as np
import pytest

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.codec import CONTROLLER_TX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import (ActuatorFeedbackOut, EncoderSample, StatusOut, SupervisorStatusOut, TorqueOut,
                                     TraceCommandsOut, TraceInputOut, TraceTickOut, TraceTimingOut, TraceWeightsOut,
                                     Trigger)
from ptdamp.service.config import Config
from ptdamp.service.control.latches import Latch
from ptdamp.service.monitor.state import Aggregator, DropOldest, Ring, decimate


def test_decimate_keeps_each_columns_min_max_and_last_as_brute_force_finds_them():
    rng = np.random.default_rng(26)
    for trial in range(300):
        n = int(rng.integers(0, 400))
        t = np.sort(rng.uniform(-1.0, 11.0, n))
        if trial % 3 == 0:  # repeated stamps and samples on the edges themselves
            t = np.sort(np.round(t, 1))
        v = rng.normal(size=n)
        t0, t1 = sorted(rng.uniform(-0.5, 10.5, 2))
        columns = int(rng.integers(1, 120))
        got = decimate(t, v, t0, t1, columns)
        edges = t0 + (t1 - t0) / columns * np.arange(columns + 1)
        want = {}
        for i in range(columns):
            inside = [k for k in range(n) if edges[i] <= t[k] < edges[i + 1]]
            if inside:
                want[i] = (min(v[inside]), max(v[inside]), v[inside[-1]])
        assert list(got.index) == list(want), trial
        for j, i in enumerate(got.index):
            assert (got.lo[j], got.hi[j], got.last[j]) == want[i], (trial, i)


def test_the_drop_oldest_queue_never_holds_more_than_its_bound_and_keeps_the_newest():
    q = DropOldest(5)
    for i in range(1000):
        q.put(i)
        assert len(q) <= 5
    assert q.dropped == 995
    assert q.take_all() == [995, 996, 997, 998, 999]
    assert len(q) == 0 and q.take_all() == []
    q.put("a")
    assert q.take_all() == ["a"] and q.dropped == 995
    with pytest.raises(ValueError):
        DropOldest(0)


def test_a_ring_keeps_the_latest_samples_sorted_whatever_the_stamps_do():
    r = Ring(10)
    for i in range(25):
        r.append(float(i), float(i))
    t, v = r.since(-1.0)
    assert list(t) == list(range(15, 25)) and list(v) == list(range(15, 25)) and r.oldest == 15.0
    for t0 in np.arange(-1.0, 27.0, 0.5):  # from either part of the wrapped ring, or both
        t, _ = r.since(t0)
        assert list(t) == [x for x in range(15, 25) if x >= t0], t0
    r.append(3.0, -1.0)  # a stamp from the past is held at the latest
    t, v = r.since(24.0)
    assert list(t) == [24.0, 24.0] and list(v) == [24.0, -1.0]


class Bus:
    """The frames of a run as the monitor hears them: the rig's and the service's, stamped."""

    def __init__(self):
        self.rig = Codec((), RIG_TX)
        self.service = Codec((), CONTROLLER_TX)
        self.agg = Aggregator(Config().mapping(), seconds=10.0)
        self.t = 1000.0

    def send(self, codec, message, dt=0.001):
        self.t += dt
        for f in codec.frames(message) if codec is self.rig else [codec.pack(message)]:
            self.agg.ingest(Frame(f.arbitration_id, f.data, self.t, f.is_extended_id))

    def tick(self, r, u_k=1.0, u_k1=2.0, taken_in=7):
        for page in (TraceCommandsOut(u_k, u_k1, 0.5), TraceTimingOut(0.0, r), TraceTickOut(self.t, 0.03),
                     TraceInputOut(taken_in, None)):
            self.send(self.service, page, dt=0.0)

    def answer(self, delay):
        for page in (TraceCommandsOut(1.0, 2.0, 1.5), TraceTimingOut(0.002, 0.0), TraceWeightsOut((0.5,) * 6),
                     TraceInputOut(8, delay)):
            self.send(self.service, page, dt=0.0)


def test_the_counters_count_what_the_rig_and_the_service_say():
    bus = Bus()
    for event in range(12):
        bus.send(bus.rig, Trigger(0, 90.0, 800.0, 0.002, event))
        bus.send(bus.service, TorqueOut(1.0, 1, event))
        bus.send(bus.rig, ActuatorFeedbackOut(1.0, event, list(Latch)[event % 3], 0.03))
    bus.send(bus.service, TorqueOut(0.0, 0, 11))
    bus.send(bus.service, SupervisorStatusOut(1, 0b11, 300, 4, 2))
    c = bus.agg.figures()["counts"]
    assert (c["triggers"], c["commands"], c["off_commands"]) == (12, 13, 1)
    assert (c["latched"], c["late"], c["missed"]) == (8, 4, 4)
    assert c["supervisor"] == {"missed": 300, "late": 4, "lost": 2}
    assert c["rejected"] == {} and c["lost"] == {} and c["unknown"] == 0


def test_garbage_is_counted_by_reason_and_nothing_of_it_is_drawn():
    bus = Bus()
    bus.send(bus.rig, EncoderSample(0, 0.001))
    good = bus.rig.pack(EncoderSample(0, 0.002))
    bad_crc = bytes([good.data[0] ^ 0xFF]) + good.data[1:]
    for data, ext, fd in ((bad_crc, False, False), (good.data[:5], False, False), (good.data, False, True)):
        bus.agg.ingest(Frame(good.arbitration_id, data, bus.t, ext, fd))
    bus.agg.ingest(Frame(0x7A5, b"\x00" * 8, bus.t))  # an ID the DBC does not have
    bus.agg.ingest(Frame(0x1ABCDEF, b"\xff" * 3, bus.t, True))
    c = bus.agg.figures()["counts"]
    assert c["rejected"] == {"crc": 1, "length": 1, "fd": 1} and c["unknown"] == 2
    assert bus.agg.rings["x_b"].n == 1


def test_updates_carry_the_buckets_of_decimate_and_each_lane_change_once():
    bus = Bus()
    rng = np.random.default_rng(3)
    assert bus.agg.take_update()["series"] == {}  # a page that came before the first frame
    bus.tick(r=0.01)
    xs, updates = [], []
    for k in range(500):  # 0.5 s of encoder with a status each 30 ms, the mode going to fallback at 0.2 s
        x = float(np.round(rng.normal(0.01, 0.002), 5))
        bus.send(bus.rig, EncoderSample(0, x))
        xs.append((bus.t, x))
        if k % 30 == 0:
            bus.send(bus.service, StatusOut(2 if k >= 200 else 1, 1 if k >= 200 else 4 * (k % 60 == 0), 0, 0, 0, 0),
                     dt=0.0)
        if k in (0, 100):  # the first update only starts the grid
            updates.append(bus.agg.take_update())
    updates.append(bus.agg.take_update())
    first, rest = updates[1], updates[2]
    b = bus.agg.bucket
    t, v = bus.agg.rings["x_b"].since(-np.inf)  # as decoded: 10 um counts
    assert list(t) == [p[0] for p in xs] and np.allclose(v, [p[1] for p in xs], rtol=0, atol=1e-9)
    got = {}
    for upd in (first, rest):
        s = upd["series"]["x_b"]
        for k, lo, hi, last in zip(s["k"], s["lo"], s["hi"], s["last"]):
            assert k not in got  # each bucket goes out once
            got[k] = (lo, hi, last)
    k0, k1 = min(got), max(got)
    want = decimate(t, v, k0 * b, (k1 + 1) * b, k1 + 1 - k0)
    assert {int(i) + k0: (lo, hi, last) for i, lo, hi, last in zip(want.index, want.lo, want.hi, want.last)} == got
    assert (k1 + 1) * b <= bus.t  # no bucket goes out before the bus has passed its end
    error = rest["series"]["error"]
    assert np.allclose(error["hi"], np.array(rest["series"]["x_b"]["hi"]) - 0.01)  # x_B - r, against the tick's r
    changes = [c for u in updates for c in u["changes"]]
    modes = [(lane, v) for _, lane, v in changes if lane == "mode"]
    assert modes == [("mode", 1), ("mode", 2)]
    faults = [v for _, lane, v in changes if lane == "faults"]
    assert faults == [4, 0, 4, 0, 4, 0, 4, 1]  # clamped at every 60th sample, then the encoder timeout
    assert rest["lanes_now"]["mode"] == 2


def test_the_target_is_drawn_from_the_first_tick_that_had_taken_in_a_frame():
    """Ticks before the service's first input carry its placeholder target of 0 mm: neither the
    target nor the error is drawn from them, and their u(k), u(k+1) are."""
    bus = Bus()
    for _ in range(3):
        bus.tick(r=0.0, taken_in=0)
        bus.send(bus.rig, EncoderSample(0, -0.02))
    assert bus.agg.rings["r"].n == 0 and bus.agg.rings["error"].n == 0 and bus.agg.rings["u_k"].n == 3
    bus.tick(r=-0.02, taken_in=3)
    bus.send(bus.rig, EncoderSample(0, -0.0199))
    bus.tick(r=-0.0199, taken_in=0)  # 2^32 frames later the count wraps to 0: the target stays known
    t, r = bus.agg.rings["r"].since(-np.inf)
    assert r == pytest.approx([-0.02, -0.0199], abs=1e-9) and bus.agg.rings["error"].n == 1
    assert bus.agg.rings["error"].since(-np.inf)[1][0] == pytest.approx(0.0001, abs=1e-9)


def test_the_latency_histogram_takes_the_answers_delays_and_no_tick():
    bus = Bus()
    for d in (0.00012, 0.00031, 0.00035, 0.0021, 0.05):
        bus.tick(r=0.0)
        bus.answer(d)
    lat = bus.agg.figures()["latency"]
    counts = lat["counts"]
    assert lat["n"] == 5 and counts[1] == 1 and counts[3] == 2 and counts[21] == 1 and counts[-1] == 1
    assert lat["p50"] == pytest.approx(0.00035, abs=1e-5)


def test_the_window_reduces_the_kept_samples_to_the_columns_asked():
    bus = Bus()
    for k in range(1000):
        bus.send(bus.rig, EncoderSample(0, 0.001 * (k % 7)))
    t, v = bus.agg.rings["x_b"].since(-np.inf)
    w = bus.agg.window(float(t[100]), float(t[900]), 37)
    want = decimate(t, v, float(t[100]), float(t[900]), 37)
    assert w["series"]["x_b"]["k"] == want.index.tolist() and w["series"]["x_b"]["hi"] == want.hi.tolist()
    assert w["oldest"] == pytest.approx(float(t[0]))


def test_the_monitor_never_sends_on_the_bus_it_watches(tmp_path):
    """A peer on the same virtual channel hears nothing from the monitor, which hears the peer."""
    from ptdamp.service.monitor.server import Monitor

    channel = f"monitor-{time.monotonic_ns()}"
    cfg = Config()
    port = BusPort("virtual", channel, None)
    assert port.open()
    mon = Monitor(cfg, port, 5.0, tmp_path)
    mon.start()
    peer = BusPort("virtual", channel, None)
    assert peer.open()
    rig = Codec((), RIG_TX)
    try:
        for k in range(50):
            peer.send(rig.pack(EncoderSample(0, 0.001)))
        end = time.monotonic() + 5
        while mon.state()["counts"]["frames"] < 50 and time.monotonic() < end:
            time.sleep(0.01)
        assert mon.state()["counts"]["frames"] == 50
        assert peer.recv(0.2) is None
        assert mon.state()["monitor"]["sent"] == 0
        written = mon.record_stretch(0.0, time.time() + 1)
        assert written["frames"] == 50 and (tmp_path / written["written"]).exists()
    finally:
        mon.close()
        peer.close()


def test_a_mapped_bus_is_read_through_its_roles():
    """The J1939 example (configs/examples/j1939): 29-bit IDs received by PGN, the engine speed
    from EEC1, TSC1 in % of a reference torque; the monitor counts and draws it as the contract's."""
    from ptdamp import configs
    from ptdamp.service.config import load

    mapping = load(str(configs.path("examples") / "j1939" / "ptdamp.toml")).mapping()
    rig, service = Codec((), RIG_TX, mapping=mapping), Codec((), CONTROLLER_TX, mapping=mapping)
    agg = Aggregator(mapping, seconds=5.0)
    t = 50.0
    for event in range(5):
        for f in (*rig.frames(EncoderSample(0, 0.003)), *rig.frames(Trigger(0, 90.0, 800.0, 0.002, event)),
                  service.pack(TorqueOut(5.2, 1, event))):
            t += 0.001
            agg.ingest(Frame(f.arbitration_id, f.data, t, f.is_extended_id))
    c = agg.figures()["counts"]
    assert (c["triggers"], c["commands"], c["unknown"], c["rejected"]) == (5, 5, 0, {})
    t_x, v_x = agg.rings["x_b"].since(0.0)
    assert len(t_x) == 5 and np.allclose(v_x, 0.003, atol=1e-5)
    _, v_cmd = agg.rings["command"].since(0.0)
    assert np.allclose(v_cmd, 5.2, atol=0.6)  # TSC1 carries 1 % steps of its reference torque

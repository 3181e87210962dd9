"""The rig's side of the bus for daemon tests: a paced encoder stream, demand, crank triggers,
and a record of everything the controller sends. The daemon itself runs as a real subprocess
through sim/service_process.py."""
from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.codec import RIG_RX, RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.messages import CommandSample, Rejection
from ptdamp.sim.demo import free_udp_port  # noqa: F401  (the tests' too)
from ptdamp.sim.service_process import ServiceProcess  # noqa: F401  (the tests' too)

GROUP = "239.74.163.2"


@dataclass
class Heard:
    commands: list = field(default_factory=list)  # (t, CommandSample)
    bad_commands: list = field(default_factory=list)  # Rejections of TorqueCommand frames
    status: list = field(default_factory=list)  # (t, signals)
    trace: list = field(default_factory=list)  # (t, signals)


class RigPeer:
    def __init__(self, port: int, interface: str = "udp_multicast", channel: str = GROUP):
        self.codec = Codec(consume=RIG_RX, produce=RIG_TX)
        self.bus = BusPort(interface, channel, None, port)
        assert self.bus.open(), self.bus.stats.last_error
        self.heard = Heard()
        self.event = 0
        self.sent_events: list[int] = []
        self.good_encoder_times: list[float] = []  # wall clock of every valid encoder frame sent

    def send(self, name: str, signals: dict, corrupt: str | None = None) -> None:
        frame = self.codec.encode(name, signals)
        data = bytearray(frame.data)
        if corrupt == "crc":
            data[0] ^= 0x5A
        elif corrupt == "length":
            data = data[:6]
        elif corrupt == "counter":  # a repeated frame: same counter as the one before
            tx = self.codec._tx_by_name[name]
            tx.counter = (tx.counter - 2) % tx.modulus
            data = self.codec.encode(name, signals).data
        self.bus.send(Frame(frame.arbitration_id, bytes(data)))

    def _listen(self, until: float) -> None:
        while (left := until - time.monotonic()) > 0:
            frame = self.bus.recv(left)
            if frame is None:
                continue
            t = frame.timestamp
            got = self.codec.decode(frame)
            if isinstance(got, CommandSample):
                self.heard.commands.append((t, got))
            elif isinstance(got, Rejection):
                self.heard.bad_commands.append(got)
            else:
                named = self.codec.decode_any(frame)
                if named and named[0] == "ControllerStatus":
                    self.heard.status.append((t, named[1]))
                elif named and named[0] == "ControllerTrace":
                    self.heard.trace.append((t, named[1]))

    def play(self, duration: float, x_b: float = -0.02, force: float = -3.0, encoder: bool = True,
             trigger_every: float = 0.037, corrupt_every: int = 0, corrupt: str = "crc") -> None:
        """Encoder at 1 kHz, demand at 100 Hz, a trigger every `trigger_every` s, for `duration` s.
        With corrupt_every = N, every Nth encoder frame is corrupted the named way. The
        collector is off while it plays: it stands in for rig hardware, and a full collection of
        a large heap stalls it (3 million objects: 0.45 s here), past the encoder timeout."""
        gc.disable()
        try:
            self._play(duration, x_b, force, encoder, trigger_every, corrupt_every, corrupt)
        finally:
            gc.enable()

    def _play(self, duration, x_b, force, encoder, trigger_every, corrupt_every, corrupt) -> None:
        t0 = time.monotonic()
        next_enc, next_dem, next_trig = t0, t0, t0 + trigger_every
        n = 0
        while (now := time.monotonic()) < t0 + duration:
            if now >= next_enc:
                if encoder:
                    n += 1
                    bad = corrupt if corrupt_every and n % corrupt_every == 0 else None
                    self.send("BodyEncoder", {"Position": x_b}, corrupt=bad)
                    if bad is None:  # its send stamp, taken just before it went out
                        self.good_encoder_times.append(self.bus.last_send_at)
                next_enc += 0.001
            if now >= next_dem:
                self.send("DriverDemand", {"Force": force})
                next_dem += 0.01
            if now >= next_trig:
                self.event = (self.event + 1) % 256
                self.send("CrankTrigger", {"CrankAngle": 180.0 * (self.event % 4), "EngineSpeed": 800.0,
                                           "LatchDelay": 0.002, "Event": self.event})
                self.sent_events.append(self.event)
                next_trig += trigger_every
            self._listen(min(next_enc, next_dem, next_trig))

    def stalls(self, t_from: float, longer_than: float) -> list[tuple[float, float]]:
        """(start, end) of the gaps between this peer's valid encoder frames after t_from that
        were longer than `longer_than`: when the test machine stalls the peer itself past the
        encoder timeout, the service is right to fall back."""
        t = [x for x in self.good_encoder_times if x >= t_from]
        return [(a, b) for a, b in zip(t, t[1:]) if b - a > longer_than]

    def answers(self, events) -> dict[int, int]:
        """How many commands answered each of `events`."""
        got = [c.event for _, c in self.heard.commands]
        return {e: got.count(e) for e in events}

    def close(self) -> None:
        self.bus.close()

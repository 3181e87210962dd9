"""The floor under the service's round trip: a bare python-can echo that answers each
CrankTrigger with a TorqueCommand and does nothing else.

    python -m ptdamp.drivers.echo --interface socketcan --channel can0

Its replies are packed before the loop starts (one per Event, the alive counter following the
Event as it does when no trigger is lost), so the loop is python-can's recv() and send() and a
table look-up: what the bus and the interpreter cost before any controller work. The virtual
rig takes them as commands (torque 0, mode active), so it measures the echo's round trip the
way it measures the service's (bench/echo_floor.py), on the same bus, in the same run.
"""
from __future__ import annotations

import argparse
import signal

import can

from .codec import CONTROLLER_RX, CONTROLLER_TX, Codec
from .messages import TorqueOut
from .open_bus import open_bus


def replies(dbc: str | None = None) -> dict[int, bytes]:
    """Event -> the TorqueCommand answering it; 256 Events cycle the 16 counters exactly."""
    codec = Codec(CONTROLLER_RX, CONTROLLER_TX, dbc=dbc)
    return {event: bytes(codec.pack(TorqueOut(0.0, 1, event)).data) for event in range(256)}


def whole_byte(signal) -> int:
    """The byte a signal fills by itself, so the loop reads it without decoding the frame."""
    if signal.length != 8 or signal.start % 8 or signal.byte_order != "little_endian":
        raise ValueError(f"{signal.name} does not fill one byte (start {signal.start}, length {signal.length})")
    return signal.start // 8


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default="239.74.163.2")
    ap.add_argument("--port", type=int, default=43113)
    ap.add_argument("--dbc", default=None)
    args = ap.parse_args()
    codec = Codec(CONTROLLER_RX, CONTROLLER_TX, dbc=args.dbc)
    trigger, command = codec.frame_id("crank_trigger"), codec.frame_id("torque_command")
    event_byte = whole_byte(codec.field_signal("crank_trigger", "event"))
    table = replies(args.dbc)
    bus = open_bus(args.interface, args.channel, [{"can_id": trigger, "can_mask": 0x7FF, "extended": False}],
                   args.port)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    print("echoing", flush=True)
    try:
        while not stopping:
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id == trigger:
                bus.send(can.Message(arbitration_id=command, data=table[msg.data[event_byte]], is_extended_id=False))
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main()

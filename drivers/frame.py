"""One CAN data frame as it crosses the drivers' boundary, in either direction.

The daemon and the simulator never see a python-can Message: the bus port hands them this,
and the codec turns it into a typed sample or makes one from a typed message.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Frame:
    arbitration_id: int
    data: bytes
    # Received: the bus's receive timestamp (the kernel's on SocketCAN and udp_multicast), on
    # time.time()'s clock. Made by the codec to be sent: 0.0, the port stamps what it sends.
    timestamp: float = 0.0
    is_extended_id: bool = False
    # a CAN FD frame (the contract is classic CAN: the codec rejects it by name, docs/bus.md)
    is_fd: bool = False

    @classmethod
    def of(cls, msg, timestamp: float | None = None) -> "Frame":
        """The frame of a python-can Message (from a bus or a log), with its own stamp or `timestamp`."""
        return cls(msg.arbitration_id, bytes(msg.data), msg.timestamp if timestamp is None else timestamp,
                   msg.is_extended_id, msg.is_fd)

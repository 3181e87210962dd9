"""One CAN data frame as it crosses the drivers' boundary, in either direction.

The daemon and the simulator never see a python-can Message: the bus port hands them this,
and the codec turns it into a typed sample or makes one from a typed message.
"""
from __future__ import annotations

from dataclasses import dataclass

STAMP_DIGITS = 6  # decimals of a second a bus stamp keeps: the microsecond of a candump log


def on_grid(t: float) -> float:
    """A bus stamp on the microsecond grid, as the live record (drivers/record.py) writes it: the
    controller is given exactly the stamps its record holds, so a replay of the record feeds the
    same ones. The estimator rounds intervals to 10 us (service/control/estimator.py), and a
    stamp the log had moved by a fraction of a microsecond could land in the next step."""
    return round(t, STAMP_DIGITS)


@dataclass(frozen=True)
class Frame:
    arbitration_id: int
    data: bytes
    # Received: the bus's receive timestamp (the kernel's on SocketCAN and udp_multicast), on
    # time.time()'s clock and, from the port, on the microsecond grid (on_grid). Made by the
    # codec to be sent: 0.0, the port stamps what it sends.
    timestamp: float = 0.0
    is_extended_id: bool = False
    # a CAN FD frame (the contract is classic CAN: the codec rejects it by name, docs/bus.md)
    is_fd: bool = False

    @classmethod
    def of(cls, msg, timestamp: float | None = None) -> "Frame":
        """The frame of a python-can Message (from a bus or a log), with its own stamp or `timestamp`."""
        return cls(msg.arbitration_id, bytes(msg.data), msg.timestamp if timestamp is None else timestamp,
                   msg.is_extended_id, msg.is_fd)

"""A bus port in memory, for running the daemon in-process: frames handed to it are kept,
frames queued on it are received in order."""
from __future__ import annotations

from ptdamp.drivers.bus import PortStats
from ptdamp.drivers.frame import Frame


class FakePort:
    def __init__(self):
        self.sent: list[Frame] = []
        self.queued: list[Frame] = []
        self.up = True
        self.last_send_at = 0.0
        self.recv_began = 0.0
        self.stats = PortStats()
        self.drops = 0  # what the kernel is to have dropped by the next poll
        self.drops_are_consumed = False

    def send(self, frame: Frame) -> bool:
        self.sent.append(frame)
        return True

    def recv(self, timeout):
        return self.queued.pop(0) if self.queued else None

    def open(self):
        return True

    def take_dropped(self) -> int:
        dropped, self.drops = self.drops, 0
        return dropped

    def close(self):
        pass

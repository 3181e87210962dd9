"""A bus port in memory, for running the daemon in-process: frames handed to it are kept,
frames queued on it are received in order, and both go into `log` as a recording port would
write them (a sent frame stamped `now`), every stamp on the port's microsecond grid."""
from __future__ import annotations

from dataclasses import replace

from ptdamp.drivers.bus import PortStats
from ptdamp.drivers.frame import Frame, on_grid


class FakePort:
    def __init__(self):
        self.sent: list[Frame] = []
        self.queued: list[Frame] = []
        self.up = True
        self.last_send_at = 0.0
        self.now = 0.0  # the stamp of what is sent: a test's clock
        self.log: list[tuple[Frame, bool]] = []  # (frame, received), in order
        self.recv_began = 0.0
        self.stats = PortStats()
        self.drops = 0  # what the kernel is to have dropped by the next poll
        self.drops_are_consumed = False

    def send(self, frame: Frame) -> bool:
        self.sent.append(frame)
        self.last_send_at = on_grid(self.now)
        self.log.append((replace(frame, timestamp=self.last_send_at), False))
        return True

    def recv(self, timeout):
        if not self.queued:
            return None
        frame = self.queued.pop(0)
        frame = replace(frame, timestamp=on_grid(frame.timestamp))
        self.log.append((frame, True))
        return frame

    def open(self):
        return True

    def take_dropped(self) -> int:
        dropped, self.drops = self.drops, 0
        return dropped

    def close(self):
        pass

"""Bus logs in python-can's formats: written while a run goes, read back for analysis.

The format follows the file's suffix (.blf, .asc, .log for candump, ...), so a log can be
replayed with `python -m can.player` or opened in any CAN tool.
"""
from __future__ import annotations

from typing import Iterator

import can


class Recorder:
    """Both directions of one bus into one log."""

    def __init__(self, path: str):
        self.path = path
        self._writer = can.Logger(path)

    def write(self, arbitration_id: int, data: bytes, t: float, rx: bool) -> None:
        self._writer.on_message_received(can.Message(arbitration_id=arbitration_id, data=data, timestamp=t,
                                                     is_extended_id=False, is_rx=rx))

    def close(self) -> None:
        self._writer.stop()


def read_log(path: str) -> Iterator[tuple[float, int, bytes]]:
    """(timestamp, id, payload) of every data frame in a log."""
    with can.LogReader(path) as reader:
        for msg in reader:
            if not (msg.is_error_frame or msg.is_remote_frame):
                yield msg.timestamp, msg.arbitration_id, bytes(msg.data)

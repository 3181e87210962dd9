"""Bus logs in python-can's formats: written while a run goes, read back for analysis.

The format follows the file's suffix (.blf, .asc, .log for candump, ...), so a log can be
replayed with `python -m can.player` or opened in any CAN tool.
"""
from __future__ import annotations

from typing import Iterator

import can

from .frame import Frame


class Recorder:
    """Both directions of one bus into one log."""

    def __init__(self, path: str):
        self.path = path
        self._writer = can.Logger(path)

    def write(self, frame: Frame, rx: bool) -> None:
        self._writer.on_message_received(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                                     timestamp=frame.timestamp, is_extended_id=frame.is_extended_id,
                                                     is_rx=rx))

    def close(self) -> None:
        self._writer.stop()


def read_log(path: str) -> Iterator[Frame]:
    """Every data frame in a log, in its order."""
    with can.LogReader(path) as reader:
        for msg in reader:
            if not (msg.is_error_frame or msg.is_remote_frame):
                yield Frame(msg.arbitration_id, bytes(msg.data), msg.timestamp, msg.is_extended_id)

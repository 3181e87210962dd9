"""Bus logs in python-can's formats: written while a run goes, read back for analysis.

The format follows the file's suffix (.blf, .asc, .log for candump, ...), so a log can be
replayed with `python -m can.player` or opened in any CAN tool.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import can
from can.io.logger import MESSAGE_WRITERS

from .frame import Frame


def record_problem(path: str) -> str | None:
    """Why a bus log could not be written at `path`, or None: a format python-can writes (by
    its suffix, optionally compressed with .gz) in a folder this process may write to."""
    p = Path(path)
    suffixes = [x.lower() for x in p.suffixes]
    suffix = suffixes[-2] if suffixes[-1:] == [".gz"] and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
    if suffix not in MESSAGE_WRITERS:
        return f"{p.name}: no log format for {suffix or 'a name without a suffix'}; one of {', '.join(MESSAGE_WRITERS)}"
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        return f"folder {folder} does not exist"
    if p.is_dir():
        return f"{p} is a folder"
    if not os.access(folder, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        return f"{p if p.exists() else folder} is not writable by this user"
    # the permission bits are not the whole story (root in /proc, a read-only mount): try it,
    # leaving no file behind that was not there
    existed = p.exists()
    try:
        with open(p, "ab"):
            pass
    except OSError as exc:
        return f"cannot be written: {exc.strerror}"
    if not existed:
        p.unlink()
    return None


class Recorder:
    """Both directions of one bus into one log."""

    def __init__(self, path: str):
        self.path = path
        self._writer = can.Logger(path)

    def write(self, frame: Frame, rx: bool) -> None:
        self._writer.on_message_received(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                                     timestamp=frame.timestamp, is_extended_id=frame.is_extended_id,
                                                     is_fd=frame.is_fd, is_rx=rx))

    def close(self) -> None:
        self._writer.stop()


def read_log(path: str) -> Iterator[Frame]:
    """Every data frame in a log, in its order, CAN FD frames marked as such: a log from
    candump -L holds whatever was on the bus, not only what the contract allows."""
    with can.LogReader(path) as reader:
        for msg in reader:
            if not (msg.is_error_frame or msg.is_remote_frame):
                yield Frame.of(msg)

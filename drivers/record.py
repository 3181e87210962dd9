"""Bus logs: the live record a run writes, read back for analysis, and exported to other formats.

The live record is a candump log (`.log`, python-can's canutils writer): one line per frame,
with the frame's absolute time (the bus clock, time.time()'s epoch). A crash cuts it short but
leaves it readable to its last line, which no container format does: BLF writes its start time
at close and its frames in compressed blocks, MF4 writes everything at stop. What a crash can
lose, measured: docs/operation.md, "What a crash can lose". Those formats, and any other
python-can writes, are made from a finished log by `export`.
"""
from __future__ import annotations

import importlib.util
import io
import os
import threading
import time
from pathlib import Path
from typing import Iterator

import can
from can.io.logger import MESSAGE_WRITERS

from .frame import Frame

LIVE = ".log"
# s: the longest a frame waits in the writer's buffer, the port's waits allowing. A quarter of
# the 0.1 s a power cut may lose, so the data sync that follows each flush has 75 ms: the
# slowest sync bench/crash_loss.py saw on a loaded VM's disk took 62 ms (docs/operation.md)
FLUSH_EVERY = 0.025
# why a format python-can writes makes no live record, in the words the refusal gives
NOT_LIVE = {
    ".blf": "BLF writes its start time only at close and its frames in compressed blocks of 128 KiB, "
            "so a crash loses the last blocks and the absolute time",
    ".mf4": "MF4 is written only at stop: a crash loses all of it",
    ".asc": "ASC holds times relative to a start written to the millisecond, too coarse for `ptdamp replay`",
    ".gz": "a compressed stream cut by a crash cannot be read to its end",
}


def _suffix(p: Path) -> str:
    suffixes = [x.lower() for x in p.suffixes]
    return suffixes[-2] if suffixes[-1:] == [".gz"] and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")


def export_problem(path: str) -> str | None:
    """Why python-can cannot write a log at `path`, by its suffix (optionally .gz), or None."""
    p = Path(path)
    suffix = _suffix(p)
    if suffix not in MESSAGE_WRITERS:
        return f"{p.name}: no log format for {suffix or 'a name without a suffix'}; one of {', '.join(MESSAGE_WRITERS)}"
    if suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
        return f"{p.name}: MF4 needs python-can's mf4 extra (asammdf): pip install 'ptdamp[mf4]'"
    return None


def record_problem(path: str) -> str | None:
    """Why a live record could not be written at `path`, or None: a candump log (.log) in a
    folder this process may write to."""
    p = Path(path)
    if why := export_problem(path):
        return why
    if p.suffix.lower() != LIVE:
        reason = NOT_LIVE.get(p.suffix.lower()) or NOT_LIVE.get(_suffix(p)) or \
            f"python-can's {_suffix(p)} writer is not one ptdamp keeps readable through a crash"
        live = (Path(p.stem).stem if p.suffix.lower() == ".gz" else p.stem) + LIVE
        return (f"{p.name}: a live record is a candump log ({LIVE}), which a crash leaves readable, with "
                f"absolute times, to within 0.1 s of it; {reason}. Record to {live} and convert the finished "
                f"log: ptdamp export {live} --to {p.name}")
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


def _message(frame: Frame, rx: bool) -> can.Message:
    return can.Message(arbitration_id=frame.arbitration_id, data=frame.data, timestamp=frame.timestamp,
                       is_extended_id=frame.is_extended_id, is_fd=frame.is_fd, is_rx=rx)


class Recorder:
    """Both directions of one bus into one live record.

    A frame's line goes to the writer's buffer when it is written (the answer path pays the
    formatting only); `flush_due`, called where the loop has nothing else to do, hands the buffer
    to the kernel once FLUSH_EVERY has passed, which a SIGKILL cannot take back, and wakes a
    thread that syncs it to the disk against a power cut. The sync (milliseconds on a disk)
    runs beside the loop: os.fdatasync leaves the GIL while it waits."""

    def __init__(self, path: str, clock=time.monotonic):
        if why := record_problem(path):
            raise ValueError(why)
        self.path = path
        self._writer = can.Logger(path)
        # its writer puts a frame stamped before the first one at the first one's stamp; the
        # port's stamps are as received (a frame that came in during a send is stamped before
        # it), and a replay needs each as the controller was given it
        self._writer.last_timestamp = 0.0
        self._file = self._writer.file
        self._clock = clock
        self._flushed_at = clock()
        self._pending = False  # lines written since the last flush
        self._flushed = threading.Event()  # a flush the thread has not synced yet
        self._closing = False
        self._syncer = threading.Thread(target=self._sync, name="record-sync", daemon=True)
        self._syncer.start()

    def write(self, frame: Frame, rx: bool) -> None:
        self._writer.on_message_received(_message(frame, rx))
        self._pending = True

    def flush_due(self) -> None:
        now = self._clock()
        if self._pending and now - self._flushed_at >= FLUSH_EVERY:
            self._file.flush()
            self._flushed_at, self._pending = now, False
            self._flushed.set()

    def _sync(self) -> None:
        fd = self._file.fileno()
        while True:
            self._flushed.wait()
            self._flushed.clear()
            if self._closing:
                return
            os.fdatasync(fd)

    def close(self) -> None:
        self._closing = True
        self._flushed.set()
        self._syncer.join()
        self._file.flush()
        os.fdatasync(self._file.fileno())
        self._writer.stop()


def cut_tail(path: str) -> int:
    """How many bytes of a live record (.log) follow its last whole line: a crash, or a copy cut
    short, leaves part of a frame's line at the end (the writer's buffer can fill mid-line), which
    python-can's reader refuses with the whole file. 0 for a whole log or another format."""
    return _split_tail(path)[1]


def _split_tail(path: str) -> tuple[bytes | None, int]:
    """A cut live record's whole lines and the length of its cut tail; (None, 0) if it has none,
    so a whole log is read by python-can from the file itself."""
    if Path(path).suffix.lower() != LIVE:
        return None, 0
    with open(path, "rb") as fh:
        data = fh.read()
    whole = data.rfind(b"\n") + 1
    return (data[:whole], len(data) - whole) if whole < len(data) else (None, 0)


def _reader(path: str):
    """python-can's reader of `path`; a live record without its cut last line."""
    whole, cut = _split_tail(path)
    return can.CanutilsLogReader(io.StringIO(whole.decode())) if cut else can.LogReader(path)


def read_log(path: str) -> Iterator[Frame]:
    """Every data frame in a log, in its order, CAN FD frames marked as such: a log from
    candump -L holds whatever was on the bus, not only what the contract allows. A live record
    cut by a crash is read to its last whole line (cut_tail says what was left out)."""
    with _reader(path) as reader:
        for msg in reader:
            if not (msg.is_error_frame or msg.is_remote_frame):
                yield Frame.of(msg)


def export(log: str, to: str) -> int:
    """Every frame of `log` (any format python-can reads; a live record to its last whole line)
    into `to` (any it writes, by suffix: .blf, .asc, .mf4 with python-can's mf4 extra, ...), with
    its time, direction and channel; the number of frames."""
    n = 0
    with _reader(log) as reader, can.Logger(to) as writer:
        for msg in reader:
            writer.on_message_received(msg)
            n += 1
    return n

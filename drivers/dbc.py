"""The DBC file: loading it (by default the one shipped in configs/), and what a signal's own
numbers imply: whether its bits can carry its range, the range a saturating encode pins it to,
and a message's receive timeout from its cycle time. What the codec relies on in a DBC, its
messages and signals by name, is the codec's (codec.py, CONTRACT).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cantools

from ptdamp import configs


class DbcError(ValueError):
    """A DBC that does not load, or lacks what the codec relies on; the text says what."""


def load_dbc(dbc: str | Path | None = None):
    """The parsed DBC, shared (read-only) by every codec made from the same file as it is now:
    parsing takes about 6 ms, and the tests make thousands of codecs. The key is
    the file's content, not its time stamp (two writes within one clock tick share one), so a
    file that changed (a reload after an edit) is parsed again."""
    path = str(dbc or default_dbc())
    try:
        content = Path(path).read_bytes()
    except FileNotFoundError:
        raise DbcError("no such file") from None
    except OSError as exc:  # a folder, no permission
        raise DbcError(f"does not load: {exc.strerror}") from None
    return _parsed(path, content)


@lru_cache(maxsize=8)
def _parsed(path: str, content: bytes):
    try:
        return cantools.database.load_file(path)
    except FileNotFoundError:
        raise DbcError("no such file") from None
    except Exception as exc:  # cantools' parse errors share no base class
        raise DbcError(f"does not load: {exc}") from None


def unrepresentable(sig) -> str | None:
    """Why a signal cannot carry its own DBC range in its bits, or None: a Torque cut to 8 bits
    still loads, and every command beyond 0.25 N would then fail to encode."""
    if sig.minimum is None or sig.maximum is None or not sig.scale:
        return None
    raw = sorted(((sig.minimum - sig.offset) / sig.scale, (sig.maximum - sig.offset) / sig.scale))
    lo, hi = (-(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1) if sig.is_signed else (0, 2 ** sig.length - 1)
    if raw[0] < lo - 0.5 or raw[1] > hi + 0.5:
        return (f"{sig.length} bits{' signed' if sig.is_signed else ''} at scale {sig.scale:g} cannot carry its range "
                f"[{sig.minimum:g}, {sig.maximum:g}]")
    return None


# A receive timeout is TIMEOUT_CYCLES of the message's GenMsgCycleTime, as opendbc's CAN parser
# judges a message (10 cycle times), but never below TIMEOUT_FLOOR: a rig PC without real-time
# priority stalls a process for tens of milliseconds now and then (a 20.7 ms stall was measured
# on the development VM), and a 1 kHz encoder would then read as dead (docs/bus.md, "Receive
# timeouts").
TIMEOUT_CYCLES = 10
TIMEOUT_FLOOR = 0.02  # s


def pin_range(sig) -> tuple[float, float]:
    """The range a saturating encode pins a signal to: the DBC's [min, max], narrowed to the
    values whose raw step decodes inside it. A bound off the signal's grid in floating point
    (HeldFor's 0.65535 s is raw 65535 x 1e-5 = 0.6553500000000001) would otherwise go out as
    a frame that the receiver's range check refuses: a pinned value would be a lost frame."""
    lo, hi = sig.minimum, sig.maximum
    if sig.conversion.is_float or lo is None or hi is None:
        return lo, hi

    def value(raw):
        return sig.raw_to_scaled(raw, decode_choices=False)

    step = 1 if sig.scale > 0 else -1  # the raw step that raises the value
    raw_lo, raw_hi = sig.scaled_to_raw(lo), sig.scaled_to_raw(hi)
    if value(raw_lo) < lo:  # rounding is at most one step off
        raw_lo += step
    if value(raw_hi) > hi:
        raw_hi -= step
    return value(raw_lo), value(raw_hi)


def receive_timeout(cycle_time: float) -> float:
    return max(TIMEOUT_CYCLES * cycle_time, TIMEOUT_FLOOR)


def cycle_times(dbc: str | Path | None = None) -> dict[str, float]:
    """GenMsgCycleTime of every periodic message of a DBC, in seconds (DbcError if it does not load)."""
    return {m.name: m.cycle_time / 1000.0 for m in load_dbc(dbc).messages if m.cycle_time}


def default_dbc() -> Path:
    return configs.path("rig.dbc")

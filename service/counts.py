"""What the daemon counts as it runs: its events (Counts: triggers, commands, ticks, overruns,
reloads, internal errors), its answer latencies (LatencyRing) and where the late ones lost their
time (AnswerSplit), for the STATUS line and the journal.
"""
from __future__ import annotations

import logging
from array import array
from dataclasses import dataclass

log = logging.getLogger("ptdamp.daemon")


class LatencyRing:
    """The last N answer latencies (trigger receive timestamp -> the instant before the command
    was handed to the bus, its stamp in a recording),
    in a fixed array, so the record costs the same on the first trigger and the millionth."""

    def __init__(self, size: int = 65536):
        self._a = array("d", bytes(8 * size))
        self._n = 0

    def add(self, seconds: float) -> None:
        self._a[self._n % len(self._a)] = seconds
        self._n += 1

    def summary(self) -> str:
        n = min(self._n, len(self._a))
        if not n:
            return "no triggers"
        v = sorted(self._a[:n])
        pick = lambda q: v[min(n - 1, int(q * n))] * 1e6
        return f"p50 {pick(0.5):.0f} us, p99 {pick(0.99):.0f} us, p99.9 {pick(0.999):.0f} us over {n} triggers"


class AnswerSplit:
    """Where each answer's time went, so a late one names its cause: a rig engineer gives the
    service more priority for one, lightens its loop for another.

    - "loop busy": the trigger waited in the socket while the loop was on other work (a tick,
      the filter's steps, frames queued before it);
    - "delivery": from its arrival (or from when the loop turned to the bus, if later) until
      the loop held it decoded: the kernel's wake-up of a waiting service and the bus library;
    - "answering": the controller's update and the send (after a stall of the loop, the
      queued samples' filter steps first: Daemon.on_frame).

    An answer later than `late_after` (the latch delay) counts against its largest part; one
    later than `missed_after` (the latch window) is a miss and is also returned, for the journal."""

    PARTS = ("loop busy", "delivery", "answering")

    def __init__(self, late_after: float, missed_after: float):
        self.late_after, self.missed_after = late_after, missed_after
        self.late = dict.fromkeys(self.PARTS, 0)
        self.missed = dict.fromkeys(self.PARTS, 0)

    def add(self, arrived: float, turned: float, held: float, sent: float) -> dict[str, float] | None:
        """All four on one clock: the trigger's receive stamp, when the receive call that
        returned it began, when the loop held it decoded, when its command went out."""
        total = sent - arrived
        if total <= self.late_after:
            return None
        parts = {"loop busy": max(0.0, turned - arrived), "delivery": held - max(arrived, turned),
                 "answering": sent - held}
        cause = max(parts, key=parts.get)
        self.late[cause] += 1
        if total <= self.missed_after:
            return None
        self.missed[cause] += 1
        return parts

    def summary(self) -> str:
        def line(counts: dict[str, int]) -> str:
            n = sum(counts.values())
            return f"{n}" + (f" ({', '.join(f'{k} {v}' for k, v in counts.items() if v)})" if n else "")
        return (f"after the latch delay {line(self.late)}, of them past the latch window "
                f"{line(self.missed)}")


@dataclass
class Counts:
    triggers: int = 0
    commands: int = 0
    ticks: int = 0
    overruns: int = 0
    out_of_order: int = 0
    reloads: int = 0
    reloads_refused: int = 0
    internal_errors: int = 0
def guarded(counts: Counts, fn, *args) -> None:
    """A bug met by one frame or one tick is logged and counted; the loop, its fallback and its
    record go on (the first ten in full, then every hundredth)."""
    try:
        fn(*args)
    except Exception:
        counts.internal_errors += 1
        n = counts.internal_errors
        if n <= 10 or n % 100 == 0:
            log.exception("internal error #%d in %s", n, fn.__name__)

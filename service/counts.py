"""What the daemon counts as it runs: its events (Counts: triggers, commands, ticks, overruns,
reloads, internal errors) and its answer latencies (LatencyRing), for the STATUS line and the
journal.
"""
from __future__ import annotations

from array import array
from dataclasses import dataclass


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

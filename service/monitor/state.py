"""What `ptdamp monitor` makes of the bus, frame by frame: the plotted series, the lanes and
their changes, the counters, the rates and the latency histogram.

No socket, clock, thread or file here: every instant is a frame's own stamp, handed in. So the
server (server.py) is plumbing, and everything a person reads off the page is computed by code
the unit tests drive with made-up frames (tests/test_monitor_state.py).
"""
from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from ptdamp.drivers.codec import PAGE_OF, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.mapping import Mapping, pgn_of
from ptdamp.drivers.messages import (ActuatorReport, CommandSample, DemandSample, EncoderSample, StatusOut,
                                     SupervisorStatusOut, TraceCommandsOut, TraceInputOut, TraceTickOut,
                                     TraceTimingOut, TraceWeightsOut, Trigger)
from ptdamp.drivers.roles import ROLES
from ptdamp.service.control.latches import Latch
from ptdamp.service.control.safety import Fault, Mode
from ptdamp.service.control.supervisor import RULES, Degrade


class DropOldest:
    """A bounded first-in first-out queue that makes room by dropping its oldest item.

    Between the bus and a browser: a page that reads slowly loses the oldest updates it has
    not read yet (and is told how many), and the monitor neither waits for it nor grows."""

    def __init__(self, maxlen: int):
        if maxlen < 1:
            raise ValueError("a queue needs room for one item")
        self._items: deque = deque(maxlen=maxlen)
        self.dropped = 0

    def put(self, item) -> None:
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(item)

    def take_all(self) -> list:
        items = list(self._items)
        self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


@dataclass(frozen=True)
class Columns:
    """One signal reduced to pixel columns: the columns that hold samples, each column's
    smallest and largest sample and the last one (a step drawn on holds it to the next)."""
    index: np.ndarray  # int: the column's number, 0 for the one starting at t0
    lo: np.ndarray
    hi: np.ndarray
    last: np.ndarray


def decimate(t: np.ndarray, v: np.ndarray, t0: float, t1: float, columns: int) -> Columns:
    """The samples (t sorted) in [t0, t1) reduced to `columns` equal columns, column i holding
    t0 + i w <= t < t0 + (i + 1) w: a 1 kHz signal drawn on 1000 pixels of 10 s keeps every
    peak, where drawing every 10th sample would lose the shuffle's narrow ones."""
    edges = t0 + (t1 - t0) / columns * np.arange(columns + 1)
    bounds = np.searchsorted(t, edges, side="left")
    full = np.flatnonzero(bounds[1:] > bounds[:-1])
    if full.size == 0:
        empty = np.zeros(0)
        return Columns(np.zeros(0, dtype=int), empty, empty, empty)
    starts = bounds[full]
    chunk = v[: bounds[-1]]  # the samples past t1 stay out of the last column
    return Columns(full, np.minimum.reduceat(chunk, starts), np.maximum.reduceat(chunk, starts),
                   chunk[bounds[full + 1] - 1])


class Ring:
    """The latest `capacity` samples of one signal, in place: its memory is fixed however long
    the monitor runs. Stamps that go backwards (two senders' clocks, a reordered socket) are
    held at the latest, so the samples stay sorted for decimate's binary search."""

    def __init__(self, capacity: int):
        self.t = np.zeros(capacity)
        self.v = np.zeros(capacity)
        self.n = 0  # samples written, ever

    def append(self, t: float, v: float) -> None:
        cap = len(self.t)
        if self.n and t < self.t[(self.n - 1) % cap]:
            t = self.t[(self.n - 1) % cap]
        i = self.n % cap
        self.t[i], self.v[i] = t, v
        self.n += 1

    def since(self, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """The samples kept at or after t0, oldest first. The page's updates ask for the last
        30 ms of a minute kept: only the part asked for is copied."""
        cap = len(self.t)
        if self.n <= cap:
            i = np.searchsorted(self.t[: self.n], t0, side="left")
            return self.t[i: self.n], self.v[i: self.n]
        cut = self.n % cap  # the ring holds t[cut:] then t[:cut], each sorted
        if cut and t0 >= self.t[0]:  # all of it in the newer part
            i = np.searchsorted(self.t[:cut], t0, side="left")
            return self.t[i:cut], self.v[i:cut]
        i = cut + np.searchsorted(self.t[cut:], t0, side="left")
        return np.concatenate((self.t[i:], self.t[:cut])), np.concatenate((self.v[i:], self.v[:cut]))

    @property
    def oldest(self) -> float | None:
        if not self.n:
            return None
        return float(self.t[self.n % len(self.t)] if self.n > len(self.t) else self.t[0])


# every series the page draws: (name, plot, unit); the plots are the position, the error, the forces
SERIES = (("x_b", "position", "m"), ("r", "position", "m"), ("error", "error", "m"),
          ("command", "force", "N"), ("u_k", "force", "N"), ("u_k1", "force", "N"),
          ("demand", "force", "N"), ("applied", "force", "N"))

# the lanes: each value a small integer, each change a marker; with the names of their values or bits
LANES = {
    "mode": {"values": {m.value: m.name.lower() for m in Mode}},
    "faults": {"bits": {f.value: f.name.lower() for f in Fault if f.value}},
    "supervisor": {"values": {d.value: d.name.lower().replace("_", " ") for d in Degrade}},
    "rules": {"bits": {1 << i: r.name for i, r in enumerate(RULES)}},
}

LATENCY_BIN = 1e-4  # s: the answer-latency histogram's bins, 0.1 ms ...
LATENCY_BINS = 60  # ... up to 6 ms, past the 5 ms latch window; the last bin holds everything later
RATE_EVERY = 1.0  # s of bus time between two readings of each message's frame rate


@dataclass
class Counts:
    """What the page's counters show: the monitor's own counts of what crossed the bus, and
    the service's and the supervisor's counts as their last status frames carried them."""
    frames: int = 0
    unknown: int = 0  # frames of an ID the configuration's DBC does not have
    triggers: int = 0
    commands: int = 0  # TorqueCommand frames, every mode
    off_commands: int = 0  # ... of them with mode 0: the service signing off
    latched: int = 0  # ActuatorFeedback: on time and late, the updates that took effect
    late: int = 0
    missed: int = 0
    service: dict = field(default_factory=dict)  # the last ControllerStatus: rejected by cause, missed deadlines
    supervisor: dict = field(default_factory=dict)  # the last SupervisorStatus: missed, late, lost


class Aggregator:
    """The monitor's picture of one bus: fed every received frame (`ingest`), asked for what
    changed since the last ask (`take_update`) and for the whole picture (`snapshot`).

    The plots go out in buckets of `bucket` s on one grid of the bus clock (bucket k holds
    k b <= t < (k + 1) b), each a column of decimate: a page merges them into its own pixel
    columns without losing a peak, however wide it is drawn. A bucket goes out once the bus
    has passed its end, so no page gets one that is still filling."""

    def __init__(self, mapping: Mapping, seconds: float = 60.0, bucket: float = 0.005, history_changes: int = 2000):
        self.codec = Codec(tuple(ROLES), (), mapping=mapping)
        self.mapping = mapping
        self.bucket = bucket
        self.seconds = seconds
        rate = {"x_b": 1.0, "error": 1.0}  # samples per ms at most: the encoder's 1 kHz, the rest far fewer
        self.rings = {name: Ring(int(seconds * 1000 * rate.get(name, 0.2)) + 16) for name, _, _ in SERIES}
        self.counts = Counts()
        self.rejected: Counter[str] = self.codec.rejected  # by reason, counted by the codec as it checks
        self.lane_now: dict[str, int | None] = {lane: None for lane in LANES}
        self.changes: deque = deque(maxlen=history_changes)  # (t, lane, value): the markers
        self._new_changes: list = []
        self.latency = np.zeros(LATENCY_BINS + 1, dtype=np.int64)
        self.latencies: deque = deque(maxlen=4096)  # the last answers' delays, for percentiles
        self._percentiles: tuple = (0, -math.inf, None, None)  # (answers counted, at, p50, p99) when computed
        # message name -> frames, and the rate at the last reading (frames/s) with its instant
        self.per_message: Counter[str] = Counter()
        self.rates: dict[str, float] = {}
        self._rate_mark: tuple[float, Counter] | None = None
        self.names = {(b.frame_id, b.extended): b.message.name for b in mapping.bindings.values()}
        self.names_pgn = {b.pgn: b.message.name for b in mapping.bindings.values() if b.pgn is not None}
        self.cycle = {b.message.name: b.cycle_time for b in mapping.bindings.values()}
        self.multiplexed = {b.message.name for b in mapping.bindings.values() if b.message.is_multiplexed()}
        self.now = 0.0  # the latest frame's stamp: the monitor's clock is the bus's
        self._sent_upto: float | None = None  # the end of the last bucket handed out
        self._r: float | None = None  # the latest target, from the tick trace
        self._target_known = False  # a tick has said that the service had taken in a frame
        self._group: dict = {}  # the trace pages of the tick or answer being received

    # --- frames in ---------------------------------------------------------------------------
    def ingest(self, frame: Frame) -> None:
        t = frame.timestamp
        self.now = max(self.now, t)
        c = self.counts
        c.frames += 1
        name = self.names.get((frame.arbitration_id, frame.is_extended_id))
        if name is None and frame.is_extended_id and self.names_pgn:
            name = self.names_pgn.get(pgn_of(frame.arbitration_id))
        if name is None:
            c.unknown += 1
            self._rate_tick(t)
            return
        self.per_message[name] += 1
        got = self.codec.decode(frame)
        for item in got if isinstance(got, tuple) else (got,):
            self._take(t, item)
        self._rate_tick(t)

    def _take(self, t: float, got) -> None:
        c, rings = self.counts, self.rings
        if isinstance(got, EncoderSample):
            rings["x_b"].append(t, got.x_b)
            if self._r is not None:
                rings["error"].append(t, got.x_b - self._r)
        elif isinstance(got, Trigger):
            c.triggers += 1
        elif isinstance(got, CommandSample):
            c.commands += 1
            rings["command"].append(t, got.torque)
            if got.mode == Mode.OFF:
                c.off_commands += 1
                self._lane(t, "mode", Mode.OFF)
        elif isinstance(got, DemandSample):
            rings["demand"].append(t, got.force)
        elif isinstance(got, ActuatorReport):
            rings["applied"].append(t, got.torque)
            if got.latch == Latch.MISSED:
                c.missed += 1
            else:
                c.latched += 1
                c.late += got.latch == Latch.LATE
        elif isinstance(got, StatusOut):
            c.service = {"rejected_crc": got.rejected_crc, "rejected_counter": got.rejected_counter,
                         "rejected_other": got.rejected_other, "missed_deadlines": got.missed_deadlines}
            self._lane(t, "mode", got.mode)
            self._lane(t, "faults", got.faults)
        elif isinstance(got, SupervisorStatusOut):
            c.supervisor = {"missed": got.missed, "late": got.late, "lost": got.lost}
            self._lane(t, "supervisor", got.mode)
            self._lane(t, "rules", got.rules)
        elif type(got) in PAGE_OF:
            self._trace(t, got)
        # a Rejection is counted by the codec (self.rejected); None: a frame no role reads

    def _trace(self, t: float, page) -> None:
        """A tick's pages come as 0, 1, 3, 4 and an answer's as 0, 1, 2, 4 (docs/bus.md): page 3
        closes a tick, whose u(k), u(k+1) are drawn at its page 0. Its target is drawn once its
        page 4 says the service had taken in a frame: before any, the service's target is a
        placeholder of 0 mm (control/reference.py), and drawn it would jump to the real one
        (a rig's first frames are its encoder's, the input that sets the target). Page 4 of an
        answer carries the delay from the trigger to the command."""
        g = self._group
        if isinstance(page, TraceCommandsOut):
            self._group = {"t": t, 0: page}
        elif isinstance(page, TraceTimingOut):
            g[1] = page
        elif isinstance(page, TraceWeightsOut):
            g[2] = page
        elif isinstance(page, TraceTickOut) and 0 in g and 1 in g:
            g[3] = page
            for name, v in (("u_k", g[0].u_k), ("u_k1", g[0].u_k1)):
                self.rings[name].append(g["t"], v)
        elif isinstance(page, TraceInputOut) and 3 in g:
            self._target_known = self._target_known or page.taken_in > 0
            if self._target_known:
                self._r = g[1].r
                self.rings["r"].append(g["t"], g[1].r)
        elif isinstance(page, TraceInputOut) and page.answer_delay is not None and 2 in g:
            d = page.answer_delay
            self.latency[min(int(d / LATENCY_BIN), LATENCY_BINS)] += 1
            self.latencies.append(d)

    def _lane(self, t: float, lane: str, value: int) -> None:
        if self.lane_now[lane] != value:
            self.lane_now[lane] = value
            change = (t, lane, int(value))
            self.changes.append(change)
            self._new_changes.append(change)

    def _rate_tick(self, t: float) -> None:
        if self._rate_mark is None:
            self._rate_mark = (t, Counter(self.per_message))
            return
        t0, then = self._rate_mark
        if t - t0 >= RATE_EVERY:
            self.rates = {n: (self.per_message[n] - then[n]) / (t - t0) for n in self.per_message}
            self._rate_mark = (t, Counter(self.per_message))

    # --- what the page is sent -----------------------------------------------------------------
    def take_update(self) -> dict:
        """Everything new since the last call: the buckets the bus has passed, the lane changes,
        and the counters as they stand (whole, so a page that lost an update loses no count)."""
        b = self.bucket
        end = math.floor(self.now / b) * b
        # from the first frame on; after a silence (or a stamp far ahead) no further back than kept
        start = max(self._sent_upto, end - self.seconds) if self._sent_upto is not None else end
        series = {}
        if end > start:
            for name, ring in self.rings.items():
                t, v = ring.since(start)
                cols = decimate(t, v, start, end, int(round((end - start) / b)))
                if cols.index.size:
                    series[name] = columns_json(cols, int(round(start / b)))
        if self.counts.frames:
            self._sent_upto = end
        changes, self._new_changes = self._new_changes, []
        return {"kind": "update", "now": self.now, "series": series, "changes": changes, **self.figures()}

    def window(self, t0: float, t1: float, columns: int) -> dict:
        """The kept samples of [t0, t1) reduced to `columns` columns: a frozen picture zoomed
        in past the buckets' resolution, down to the samples themselves."""
        columns = max(1, min(int(columns), 10000))
        out = {}
        for name, ring in self.rings.items():
            t, v = ring.since(t0)
            cols = decimate(t, v, t0, t1, columns)
            if cols.index.size:
                out[name] = columns_json(cols, 0)
        kept = [r.oldest for r in self.rings.values() if r.oldest is not None]
        return {"kind": "window", "t0": t0, "t1": t1, "columns": columns, "series": out,
                "oldest": min(kept) if kept else None}

    def snapshot(self) -> dict:
        """What a page that has just connected needs besides the updates to come: the grid, the
        series' plots and units, the lanes' names and the changes still kept."""
        return {"kind": "hello", "bucket": self.bucket, "seconds": self.seconds, "now": self.now,
                "series": [{"name": n, "plot": p, "unit": u} for n, p, u in SERIES], "lanes": LANES,
                "changes": list(self.changes), "latency_bin": LATENCY_BIN,
                "cycle": {n: c for n, c in self.cycle.items()}, "multiplexed": sorted(self.multiplexed),
                **self.figures()}

    def figures(self) -> dict:
        c = self.counts
        n = int(self.latency.sum())
        # asked 30 times a second, computed at most once a second of the bus: over 4096 answers
        # that took a tenth of the monitor's CPU when done for each answer
        if self._percentiles[0] != n and self.now - self._percentiles[1] >= 1.0:
            lat = np.array(self.latencies)
            self._percentiles = (n, self.now, float(np.percentile(lat, 50)), float(np.percentile(lat, 99)))
        return {"counts": {"frames": c.frames, "unknown": c.unknown, "triggers": c.triggers, "commands": c.commands,
                           "off_commands": c.off_commands, "latched": c.latched, "late": c.late, "missed": c.missed,
                           "rejected": {r.value: n for r, n in self.rejected.items()},
                           "lost": dict(self.codec.lost), "service": c.service, "supervisor": c.supervisor},
                "lanes_now": self.lane_now,
                "rates": {n: {"measured": self.rates.get(n, 0.0), "frames": self.per_message[n],
                              "cycle": self.cycle.get(n)} for n in self.cycle},
                "latency": {"counts": self.latency.tolist(), "p50": self._percentiles[2],
                            "p99": self._percentiles[3], "n": n}}


def columns_json(cols: Columns, first: int) -> dict:
    """Columns as the page reads them: bucket numbers on the bus's grid, and the three values."""
    return {"k": (cols.index + first).tolist(), "lo": cols.lo.tolist(), "hi": cols.hi.tolist(),
            "last": cols.last.tolist()}

"""Frames <-> typed values, through the mapping of roles onto the DBC (mapping.py): cantools
decodes and encodes, each message's protection (protection.py) checks and seals.

A received frame becomes a typed sample, or a Rejection with its reason, or None for an
ID this side does not consume. Nothing unvalidated reaches the controller. A typed outgoing
message becomes a frame with its counter and checksum: the daemon hands over values, never
signal names, and the DBC's names live here and in the mapping alone (docs/bus.md). What can be
worked out once (messages, protections, signal ranges, the sample builders) is worked out when
the codec is made, so decoding a frame is a dictionary lookup, a checksum and a cantools decode.
"""
from __future__ import annotations

import math
import operator
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from .bitfields import Layout
from .dbc import DbcError, pin_range
from .frame import Frame
from .mapping import Binding, Mapping, MappingError, data_id, pgn_of  # noqa: F401  (data_id: the contract's)
from .messages import (ActuatorFeedbackOut, ActuatorReport, CommandSample, DemandSample, EncoderSample, Reason,
                       Rejection, StatusOut, SupervisorStatusOut, TorqueOut, TraceCommandsOut, TraceInputOut,
                       TraceTickOut, TraceTimingOut, TraceWeightsOut, Trigger)
from .roles import CONTROLLER_RX, CONTROLLER_TX, RIG_RX, RIG_TX, ROLES  # noqa: F401  (the sides' roles)


# outgoing type -> (role, its fields, saturate): the trace saturates, since a pinned value in a
# diagnostic beats a lost frame; a command or a status out of range is an error. A tuple of field
# names saturates those only: ActuatorFeedback pins held_for (a hold past 0.655 s is long, however
# long) and refuses anything else out of range. The fields of ptdamp's own frames (status, trace,
# supervisor status) are their signals; the others are the roles' fields (roles.py), which the
# mapping carries in the rig's signals
OUTGOING: dict[type, tuple[str, Callable[[Any], dict], bool | tuple[str, ...]]] = {
    TorqueOut: ("torque_command", lambda m: {"torque": m.torque, "mode": m.mode, "event": m.event}, False),
    StatusOut: ("status", lambda m: {
        "Mode": m.mode, "Faults": m.faults, "RejectedCrc": m.rejected_crc % 256,
        "RejectedCounter": m.rejected_counter % 256, "RejectedOther": m.rejected_other % 256,
        "MissedDeadlines": m.missed_deadlines % 256}, False),
    TraceCommandsOut: ("trace", lambda m: {"Page": 0, "UK": m.u_k, "UK1": m.u_k1, "UTStar": m.u_cmd}, True),
    TraceTimingOut: ("trace", lambda m: {"Page": 1, "TStar": m.t_star, "R": m.r}, True),
    TraceWeightsOut: ("trace", lambda m: {"Page": 2, **{f"W{i + 1}": w for i, w in enumerate(m.weights)}}, True),
    TraceTickOut: ("trace", lambda m: {"Page": 3, "TickTime": int(round(m.t_k * 1e6)) % 2**32, "Hold": m.hold}, True),
    TraceInputOut: ("trace", lambda m: {"Page": 4, "TakenIn": m.taken_in % 2**32,
                                        "AnswerDelay": m.answer_delay or 0.0,
                                        "Sent": int(m.answer_delay is not None)}, True),
    SupervisorStatusOut: ("supervisor_status", lambda m: {
        "Mode": m.mode, "Rules": m.rules, "MissedUpdates": m.missed % 65536, "LateUpdates": m.late % 256,
        "LostFrames": m.lost % 256}, False),
    # what the rig sends
    EncoderSample: ("body_position", lambda m: {"x_b": m.x_b}, False),
    Trigger: ("crank_trigger", lambda m: {"crank_angle": m.crank_angle, "engine_speed": m.engine_speed,
                                          "latch_delay": m.latch_delay, "event": m.event}, False),
    DemandSample: ("driver_demand", lambda m: {"force": m.force}, False),
    ActuatorFeedbackOut: ("actuator_feedback", lambda m: {"torque": m.torque, "event": m.event, "latch": m.latch,
                                                          "held_for": m.held_for}, ("held_for",)),
}


# --- ptdamp's own frames, received by a listener (the rig, a test, a log reader): by signal
OWN_BUILDERS: dict[str, Callable[[float, dict], Any]] = {
    "status": lambda t, s: StatusOut(int(s["Mode"]), int(s["Faults"]), int(s["RejectedCrc"]),
                                     int(s["RejectedCounter"]), int(s["RejectedOther"]), int(s["MissedDeadlines"])),
    "trace": lambda t, s: TRACE_PAGES[int(s["Page"])](s),
    "supervisor_status": lambda t, s: SupervisorStatusOut(int(s["Mode"]), int(s["Rules"]), int(s["MissedUpdates"]),
                                                          int(s["LateUpdates"]), int(s["LostFrames"])),
}
_ZERO: dict = {s: 0 for s in ("UK", "UK1", "UTStar", "TStar", "R", "TickTime", "Hold", "TakenIn", "AnswerDelay",
                               "Sent", *(f"W{i}" for i in range(1, 7)))}
TRACE_PAGES: dict[int, Callable[[dict], Any]] = {
    0: lambda s: TraceCommandsOut(s["UK"], s["UK1"], s["UTStar"]),
    1: lambda s: TraceTimingOut(s["TStar"], s["R"]),
    2: lambda s: TraceWeightsOut(tuple(s[f"W{i}"] for i in range(1, 7))),
    3: lambda s: TraceTickOut(s["TickTime"] * 1e-6, s["Hold"]),  # the microseconds modulo 2^32
    4: lambda s: TraceInputOut(int(s["TakenIn"]), s["AnswerDelay"] if s["Sent"] else None),
}


PAGE_OF = {type(page(_ZERO)): n for n, page in TRACE_PAGES.items()}  # typed page -> its number


class _Stale(Exception):
    """A field from another message that has not been received fresh."""


class CounterCheck:
    """The alive-counter check of one message, in the manner of opendbc's CAN parser.

    A step of 1 is good; a step of 2 is one lost frame and is tolerated; a repeat is a
    stale frame and is refused. Every other step adds to a failure count that good steps
    pay back; at MAX_BAD the message is invalid and its frames are refused until the
    count has come down again.
    """

    MAX_BAD = 5

    def __init__(self, modulus: int = 16) -> None:
        self.modulus = modulus
        self.last: int | None = None
        self.fails = 0
        self.step: int | None = None  # the step of the latest frame; None for the first one
        # frames the latest step skipped: k - 1 for a step of k from 2 to modulus - 1, else 0 (a
        # repeat loses nothing; a gap of a whole modulus or more aliases to a shorter one)
        self.gap = 0

    def accept(self, counter: int) -> bool:
        """On every frame received: no call inside."""
        if self.last is None:
            self.last, self.step, self.gap = counter, None, 0
            return True
        step = self.step = (counter - self.last) % self.modulus
        self.last = counter
        self.gap = step - 1 if step >= 2 else 0
        if step == 1:
            if self.fails:
                self.fails -= 1
        elif step != 2 and self.fails < self.MAX_BAD:
            self.fails += 1
        return step != 0 and self.fails < self.MAX_BAD


@dataclass
class _Rx:
    msg: Any
    name: str  # the message's DBC name, as rejections and losses are counted
    protection: Any
    ranges: list[tuple[str, float, float]]
    build: Callable[[float, dict], Any]
    counter: CounterCheck

    # the content read at the signals' bit positions (bitfields.py), for a role whose fields are
    # its signals as they are: (layout, typed, ranges by position, the integer fields' positions,
    # how many of the layout's signals are the role's fields)
    fast: tuple | None = None

    def __post_init__(self) -> None:  # read on every frame received: bound once here
        self.length, self.intact, self.counter_of = self.msg.length, self.protection.intact, self.protection.counter

    def read(self, t: float, data: bytes):
        """The typed sample from a payload that passed its checks, or None where a value is
        outside its DBC range (decode's cantools path then rejects it, with the detail)."""
        layout, typed, ranges, ints, n = self.fast
        values = layout.read(data)
        for i, lo, hi in ranges:
            if not lo <= values[i] <= hi:
                return None
        for i in ints:
            values[i] = int(values[i])
        return typed(t, *values[:n])


def _defaults(msg, carried) -> dict:
    """A value for each signal of `msg` that no field, constant or protection carries: its
    start value (GenSigStartValue) where the DBC gives one, else 0 if its range allows, else its
    minimum. cantools encodes a message only whole."""
    out = {}
    for sig in msg.signals:
        if sig.name in carried or sig.multiplexer_ids:
            continue
        if sig.initial is not None:
            out[sig.name] = sig.raw_to_scaled(sig.initial, decode_choices=False)
        else:
            lo, hi = sig.minimum, sig.maximum
            out[sig.name] = 0 if (lo is None or lo <= 0) and (hi is None or hi >= 0) else lo
    return out


class _Tx:
    """One message this side sends: its binding, ranges, pins and counter, and how a role's
    fields become its signals."""

    def __init__(self, b: Binding, saturate):
        self.b, self.msg = b, b.message
        m = self.msg
        self.ranges = {s.name: (s.minimum, s.maximum) for s in m.signals if s.minimum is not None}
        self.pins = {s.name: pin_range(s) for s in m.signals if s.minimum is not None}
        self.signals = {s.name: s for s in m.signals}
        self.counter = 0
        # what each encode reads, held here: attribute chains cost the answer path
        self.protection, self.modulus = b.protection, b.protection.modulus or 16
        self.frame_id, self.extended = b.frame_id, b.extended
        self.fields = {k: fm for k, fm in b.fields.items() if fm.value is None and fm.source is None}
        self.identity = all(fm.identity for fm in self.fields.values())
        self.rename = {k: fm.signal for k, fm in self.fields.items()}
        self._pairs = tuple(self.rename.items())
        carried = {*self.rename.values(), *b.constants, *b.protection.signals}
        self.fixed = {**_defaults(m, carried), **b.constants} if not (b.role and b.role.own) else {}
        if saturate is True or not saturate or b.role is None or b.role.own:
            self.saturate = saturate
        else:  # field names -> the signals that carry them
            self.saturate = tuple(self.rename[f] for f in saturate if f in self.rename)
        self.fast = self._fast_layout()

    def _fast_layout(self):
        """What place() needs, for a role message whose fields are its signals as they are and
        whose range is never saturated (the torque command): else None."""
        if not self.rename or not self.identity or self.saturate or not self.b.role or self.b.role.own:
            return None
        names = (*self.rename.values(), *self.protection.prepare({}, 0), *self.fixed)
        layout = Layout.of(self.msg, tuple(dict.fromkeys(names)))
        if layout is None or len(layout.fields) != len(names):
            return None
        # a signal without a DBC range: any finite value (an infinite one has no raw value)
        ranges = tuple(self.ranges.get(sig, (-sys.float_info.max, sys.float_info.max)) for sig in self.rename.values())
        return layout, ranges, tuple(self.fixed.values())

    def place(self, values: tuple, counter: int) -> bytes | None:
        """The payload for a role's field values (in the binding's order) with alive counter
        `counter`, unsealed; None where a value is outside its DBC range or its bits (the cantools
        path then says which). The caller moves the counter on."""
        layout, ranges, fixed = self.fast
        for v, (lo, hi) in zip(values, ranges):
            if not lo <= v <= hi:  # a NaN fails it too
                return None
        return layout.place((*values, *self.protection.prepare({}, counter).values(), *fixed), self.msg.length)

    def signals_of(self, fields: dict) -> dict:
        """The message's signals for a role's fields (ptdamp's own frames: they are the signals)."""
        if not self.rename:
            return fields
        if self.identity:  # the answer path's: every outgoing message has all its role's fields
            return {sig: fields[k] for k, sig in self._pairs}
        return {fm.signal: fm.to_signal(fields[k]) for k, fm in self.fields.items() if k in fields}


class Codec:
    def __init__(self, consume=CONTROLLER_RX, produce=CONTROLLER_TX, dbc: str | Path | None = None,
                 mapping: Mapping | None = None):
        """`consume`, `produce`: roles (roles.py). `mapping`: the configuration's (mapping.py);
        without one, the shipped contract on `dbc`. Raises DbcError for a DBC that does not load
        or lacks what the mapping relies on."""
        wanted = tuple(dict.fromkeys((*consume, *produce)))
        if mapping is None:
            try:
                mapping = Mapping.contract(dbc, wanted)
            except MappingError as exc:
                raise DbcError("; ".join(exc.problems)) from None
        self.mapping = mapping
        self._rx: dict[int, _Rx] = {}  # 11-bit IDs
        self._rx_ext: dict[int, _Rx] = {}  # 29-bit IDs
        self._rx_pgn: dict[int, _Rx] = {}  # J1939, by PGN whatever the source address
        self._latest: dict[str, tuple[float, float]] = {}  # a source's signal: (stamp, value)
        self.consumed = tuple(r for r in consume if mapping.role(r) is not None)
        for role in self.consumed:
            self._add_rx(mapping.role(role), self._builder(mapping.role(role)))
        for name, b in mapping.bindings.items():
            if b.role is None and name.split(".")[0] in self.consumed:
                self._add_rx(b, self._source_builder(b))
        self._tx = {role: _Tx(mapping.role(role), next(sat for r, _, sat in OUTGOING.values() if r == role)
                              if role != "trace" else True)
                    for role in produce if mapping.role(role) is not None}
        # the sources of the fields the rig sends (EEC1 beside the timing module's frame)
        self._tx_sources = {name: _Tx(b, False) for name, b in mapping.bindings.items()
                            if b.role is None and name.split(".")[0] in self._tx}
        self._tx_by_name = {tx.msg.name: tx for tx in self._tx.values()}
        self._by_id: dict[tuple[int, bool], list[Binding]] = {}  # every role of the mapping, for read()
        self._by_pgn: dict[int, list[Binding]] = {}  # ... and those received by PGN
        for b in mapping.bindings.values():
            self._by_id.setdefault((b.frame_id, b.extended), []).append(b)
            if b.pgn is not None:
                self._by_pgn.setdefault(b.pgn, []).append(b)
        self._read_build = {name: self._builder(b) for name, b in mapping.bindings.items() if b.role}
        self._read_keep = {name: self._source_builder(b) for name, b in mapping.bindings.items() if b.role is None}
        self.rejected: Counter[Reason] = Counter()
        # frames lost by consumed message, from the gaps in its alive counter (CounterCheck.gap)
        self.lost: Counter[str] = Counter()
        self._lost_untaken = 0

    # --- building -------------------------------------------------------------------------
    def _add_rx(self, b: Binding, build) -> None:
        table = self._rx_pgn if b.pgn is not None else self._rx_ext if b.extended else self._rx
        key = b.pgn if b.pgn is not None else b.frame_id
        used = {fm.signal for fm in b.fields.values() if fm.signal and fm.source is None} if b.fields else None
        ranges = [(s.name, s.minimum, s.maximum) for s in b.message.signals
                  if s.name not in b.protection.signals and s.minimum is not None and
                  (used is None or s.name in used or not self.mapping.mapped)]
        if key in table:  # two roles on one frame (mapping.py refused clashing fields)
            first = table[key]
            one, two = first.build, build
            first.build = lambda t, s: (*each(one(t, s)), *each(two(t, s)))
            first.ranges += [r for r in ranges if r not in first.ranges]
            first.fast = None
            return
        table[key] = _Rx(b.message, b.message.name, b.protection, ranges, build, CounterCheck(b.protection.modulus or 16),
                         self._fast_read(b, ranges))

    @staticmethod
    def _fast_read(b: Binding, ranges: list) -> tuple | None:
        """_Rx.read's plan, for a role whose fields are its signals as they are: else None."""
        role = b.role
        if role is None or role.own or len(b.fields) != len(role.fields) or \
                not all(fm.identity and fm.value is None and fm.source is None for fm in b.fields.values()):
            return None
        names = [b.fields[f.name].signal for f in role.fields]
        order = list(dict.fromkeys([*names, *(name for name, _, _ in ranges)]))
        layout = Layout.of(b.message, tuple(order))
        if layout is None or len(set(names)) != len(names):
            return None
        ints = tuple(i for i, f in enumerate(role.fields) if b.fields[f.name].integer)
        return layout, role.typed, tuple((order.index(n), lo, hi) for n, lo, hi in ranges), ints, len(names)

    def _builder(self, b: Binding) -> Callable[[float, dict], Any]:
        role = b.role
        if role.own:
            return OWN_BUILDERS[role.name]
        typed, convs = role.typed, []
        for f in role.fields:
            fm = b.fields.get(f.name)
            convs.append(self._converter(fm))
        if all(fm.identity and fm.value is None and fm.source is None for fm in b.fields.values()) \
                and len(b.fields) == len(role.fields):  # the shipped contract's: no call per field
            names = [b.fields[f.name].signal for f in role.fields]
            ints = [b.fields[f.name].integer for f in role.fields]
            if len(names) == 1 and not ints[0]:
                only = names[0]
                return lambda t, s: typed(t, s[only])
            if len(names) > 2 and ints[-1] and not any(ints[:-1]):  # floats, then the event: the trigger
                get, last = operator.itemgetter(*names[:-1]), names[-1]
                return lambda t, s: typed(t, *get(s), int(s[last]))
        return lambda t, s: typed(t, *[c(s) for c in convs])

    def _converter(self, fm) -> Callable[[dict], Any]:
        if fm is None:
            return lambda s: None
        if fm.value is not None:
            v = fm.value
            return lambda s: v
        if fm.source is not None:
            source, timeout = fm.source, self.mapping.bindings[fm.source].timeout or math.inf
            latest = self._latest

            def sourced(s):
                got = latest.get(source)
                if got is None or self._now - got[0] > timeout:
                    raise _Stale(source)
                return fm.to_core(got[1])
            return sourced
        sig = fm.signal
        if fm.identity:
            return (lambda s: int(s[sig])) if fm.integer else (lambda s: s[sig])
        return lambda s: fm.to_core(s[sig])

    def _source_builder(self, b: Binding):
        role, field_name = b.name.split(".")
        sig = self.mapping.role(role).fields[field_name].signal
        latest = self._latest

        def keep(t, s):
            latest[b.name] = (t, s[sig])
        return keep

    # --- queries ----------------------------------------------------------------------------
    def take_lost(self) -> int:
        """Frames lost, all consumed messages together, since the last call (Codec.lost keeps
        the running counts by message)."""
        n, self._lost_untaken = self._lost_untaken, 0
        return n

    def produces(self, role: str) -> bool:
        return role in self._tx

    def frame_id(self, role: str) -> int:
        return self.mapping.role(role).frame_id

    def tx_ids(self) -> tuple[int, ...]:
        """The IDs of the messages this side sends."""
        return tuple(tx.b.frame_id for tx in self._tx.values())

    def filters(self) -> list[dict]:
        """python-can receive filters for exactly the consumed messages (J1939: their PGNs)."""
        out = []
        for table, ext in ((self._rx, False), (self._rx_ext, True), (self._rx_pgn, True)):
            for key, rx in table.items():
                b = next(b for b in self.mapping.bindings.values() if b.message is rx.msg)
                can_id, mask = b.match
                out.append({"can_id": can_id, "can_mask": mask, "extended": ext})
        return out

    def field_range(self, role: str, field: str) -> tuple[float, float]:
        """The range of a role's field in the core's units, from its signal's DBC range."""
        b = self.mapping.role(role)
        fm = b.fields[field]
        sig = b.message.get_signal_by_name(fm.signal)
        ends = sorted((fm.to_core(sig.minimum), fm.to_core(sig.maximum)))
        return ends[0], ends[1]

    def resolution(self, role: str, field: str) -> float:
        """One bit of a role's field (for ptdamp's own frames: of the signal), in the core's units."""
        b = self.mapping.role(role)
        fm = b.fields.get(field)
        if fm is None:
            return b.message.get_signal_by_name(field).scale
        return abs(b.message.get_signal_by_name(fm.signal).scale * fm.scale)

    def field_signal(self, role: str, field: str):
        """The DBC signal that carries a role's field (a tool that reads bytes itself needs it)."""
        b = self.mapping.role(role)
        return b.message.get_signal_by_name(b.fields[field].signal)

    def signal_range(self, role: str, signal: str) -> tuple[float, float]:
        """The DBC range of a signal of one of ptdamp's own frames (the trace, the status)."""
        s = self.mapping.role(role).message.get_signal_by_name(signal)
        return s.minimum, s.maximum

    # --- receiving --------------------------------------------------------------------------
    def decode(self, frame: Frame):
        """A typed sample (a tuple of them for a frame two roles share), a Rejection (counted),
        or None for an ID not consumed here (or a source message, whose value is kept)."""
        rx = self._rx_of(frame)
        if rx is None:
            return None
        data, t = frame.data, frame.timestamp
        unsound = self._unsound(rx, frame)
        if unsound is not None:
            return self._reject(t, rx, *unsound)
        # the CRC is good, so the counter is the sender's: check it before the content
        counter = rx.counter_of(data)
        if counter is not None:
            accepted = rx.counter.accept(counter)
            if gap := rx.counter.gap:  # counted whether or not this frame is accepted
                self.lost[rx.name] += gap
                self._lost_untaken += gap
            if not accepted:
                return self._reject(t, rx, Reason.COUNTER, f"counter {counter}")
        if rx.fast is not None:  # at the bit positions; a value out of range takes cantools' path to its rejection
            got = rx.read(t, data)
            if got is not None:
                self._now = t
                return got
        try:
            signals = rx.msg.decode(data, decode_choices=False)
        except Exception as exc:  # a mux page the DBC does not know, and the like
            return self._reject(t, rx, Reason.UNDECODABLE, str(exc))
        for name, lo, hi in rx.ranges:
            v = signals.get(name)
            if v is None:  # a multiplexed signal of another page
                continue
            if not math.isfinite(v):
                return self._reject(t, rx, Reason.NON_FINITE, name)
            if not lo <= v <= hi:
                return self._reject(t, rx, Reason.RANGE, f"{name} = {v:g} outside [{lo:g}, {hi:g}]")
        self._now = t
        try:
            return rx.build(t, signals)
        except _Stale as exc:
            return self._reject(t, rx, Reason.STALE, f"no fresh {self.mapping.bindings[str(exc)].message.name}")
        except ValueError as exc:  # a raw value that no core value maps to
            return self._reject(t, rx, Reason.RANGE, str(exc))

    _now = 0.0

    def _rx_of(self, frame: Frame) -> _Rx | None:
        if frame.is_extended_id:
            fid = frame.arbitration_id
            return self._rx_ext.get(fid) or (self._rx_pgn.get(pgn_of(fid)) if self._rx_pgn else None)
        return self._rx.get(frame.arbitration_id)

    @staticmethod
    def _unsound(rx: _Rx, frame: Frame) -> tuple | None:
        """Why a frame's bytes are refused before its counter is looked at: (reason, detail)."""
        data = frame.data
        # before the length and the CRC: an FD frame of 8 bytes can carry a valid E2E payload
        if frame.is_fd:
            return Reason.FD, f"CAN FD frame of {len(data)} bytes"
        if len(data) != rx.length:
            return Reason.LENGTH, f"{len(data)} bytes, expected {rx.length}"
        if not rx.intact(data, frame.arbitration_id):
            return (Reason.CRC,)
        return None

    def rehearse_decode(self, frame: Frame):
        """decode's way through a frame of the answer path, dry: its checks and its content at the
        bit positions, with no counter moved and nothing counted (the daemon's warm-up of the
        path, docs/operation.md "A warm answer path"). The typed value, or None where decode
        would not take that way."""
        rx = self._rx_of(frame)
        if rx is None or rx.fast is None or self._unsound(rx, frame) is not None:
            return None
        rx.counter_of(frame.data)
        return rx.read(frame.timestamp, frame.data)

    def _reject(self, t: float, rx: _Rx, reason: Reason, detail: str = "") -> Rejection:
        self.rejected[reason] += 1
        return Rejection(t, rx.name, reason, detail)

    def read(self, frame: Frame):
        """Any frame of the mapping's roles as a typed value, for the analysis of a log: no
        protection or counter is checked and nothing is counted. A source message's value is
        kept, as decode keeps it, for the frames after it (EEC1's engine speed for the crank
        frames). None for a frame of no role, a source message, or one that does not decode."""
        found = self._by_id.get((frame.arbitration_id, frame.is_extended_id))
        if found is None and frame.is_extended_id:
            found = self._by_pgn.get(pgn_of(frame.arbitration_id))
        if found is None or frame.is_fd:
            return None
        try:
            signals = found[0].message.decode(frame.data, decode_choices=False)
            self._now = frame.timestamp
            if found[0].role is None:
                self._read_keep[found[0].name](frame.timestamp, signals)
                return None
            got = tuple(x for b in found if b.role for x in each(self._read_build[b.name](frame.timestamp, signals)))
        except Exception:  # a truncated frame, a page it does not know, a stale source
            return None
        return got[0] if len(got) == 1 else got

    # --- sending ----------------------------------------------------------------------------
    def as_sent(self, role: str, signal: str, value: float) -> float | None:
        """`value` as a frame of ours carries it, rounded to the signal's step: what its reader
        decodes. None where the frame would carry a bound of the signal's range instead."""
        tx = self._tx[role]
        sig = tx.signals[signal]
        lo, hi = tx.pins[signal]
        carried = sig.raw_to_scaled(sig.scaled_to_raw(value), decode_choices=False)
        return carried if lo < carried < hi else None

    def carried(self, role: str, field: str, value):
        """A core value of a role's field as its frame carries it back (an enumeration that maps
        two core values onto one raw value reads back as the first); None for a field not mapped."""
        fm = self.mapping.role(role).fields.get(field)
        return None if fm is None else fm.to_core(fm.to_signal(value))

    def pack(self, message) -> Frame:
        """The frame for a typed outgoing message (OUTGOING), with its counter and checksum."""
        role, fields, _ = OUTGOING[type(message)]
        tx = self._tx[role]
        values = fields(message)
        if tx.fast is not None:  # at the bit positions; a value out of range takes cantools' path to its error
            frame = self._placed(tx, values)
            if frame is not None:
                tx.counter = (tx.counter + 1) % tx.modulus
                return frame
        return self._encode(tx, tx.signals_of(values), tx.saturate)

    @staticmethod
    def _placed(tx: _Tx, values: dict) -> Frame | None:
        payload = tx.place(tuple(values[k] for k in tx.rename), tx.counter)
        return None if payload is None else Frame(tx.frame_id, tx.protection.seal(payload, tx.frame_id), 0.0, tx.extended)

    def rehearse_pack(self, message) -> Frame | None:
        """pack's way to the frame for a message of the answer path, dry: the frame it would make
        now, the alive counter not moved on (the daemon's warm-up of the path). None where pack
        would take cantools' way."""
        role, fields, _ = OUTGOING[type(message)]
        tx = self._tx[role]
        return None if tx.fast is None else self._placed(tx, fields(message))

    def frames(self, message) -> list[Frame]:
        """The frames that carry a typed message the rig sends: those of its fields' sources
        (EEC1's engine speed before a timing module's trigger), then its own."""
        role, fields, _ = OUTGOING[type(message)]
        tx = self._tx[role]
        values = fields(message)
        out = [self._encode(self._tx_sources[fm.source], {fm.signal: fm.to_signal(values[k])}, False)
               for k, fm in tx.b.fields.items() if fm.source is not None]
        return [*out, self._encode(tx, tx.signals_of(values), tx.saturate)]

    def encode(self, name: str, signals: dict, saturate: bool | tuple[str, ...] = False) -> Frame:
        """The frame of message `name` (its DBC name) with these signals, the next alive counter
        and the checksum: a frame built signal by signal, for a test or a tool.

        `saturate` clips values to the DBC ranges (for diagnostics such as the trace, where a
        pinned value beats a lost frame), every signal with True or the named ones with a
        tuple; any other value out of range raises.
        """
        return self._encode(self._tx_by_name[name], signals, saturate)

    def _encode(self, tx: _Tx, signals: dict, saturate) -> Frame:
        name, ranges, pins = tx.msg.name, tx.ranges, tx.pins
        for k, v in signals.items():
            if not math.isfinite(v):
                raise ValueError(f"{name}.{k} = {v}: not finite; refusing to send it")
        if saturate is True:
            signals = {k: min(max(v, pins[k][0]), pins[k][1]) if k in pins else v for k, v in signals.items()}
        else:
            clip, pinned = saturate or (), {}
            for k, v in signals.items():
                if k in clip and k in pins:
                    pinned[k] = min(max(v, pins[k][0]), pins[k][1])
                    continue
                lo, hi = ranges.get(k, (v, v))
                if not lo <= v <= hi:
                    raise ValueError(f"{name}.{k} = {v:g}: outside the DBC range [{lo:g}, {hi:g}]")
            if pinned:
                signals = {**signals, **pinned}
        counter = tx.counter
        tx.counter = (counter + 1) % tx.modulus
        if tx.fixed:
            signals = {**tx.fixed, **signals}
        # ranges are checked above against the same DBC numbers; cantools' strict check would
        # only repeat that work, a quarter of the cost of an encode on the answer path
        p = tx.protection
        payload = tx.msg.encode(p.prepare(signals, counter), strict=False)
        return Frame(tx.frame_id, p.seal(payload, tx.frame_id), 0.0, tx.extended)

    def decode_any(self, frame: Frame) -> tuple[str, dict] | None:
        """Every message of the mapping's DBC, by name, for a tool that shows all of a log:
        (name, signals), or None if unknown or undecodable."""
        found = self._by_id.get((frame.arbitration_id, frame.is_extended_id))
        if found is None or frame.is_fd:
            return None
        try:
            return found[0].message.name, found[0].message.decode(frame.data, decode_choices=False)
        except Exception:
            return None


def each(item) -> tuple:
    """A decoded item as a tuple: none, one, or the samples of a frame that roles share."""
    return item if isinstance(item, tuple) else (item,) if item is not None else ()

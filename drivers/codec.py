"""Frames <-> typed values, through the DBC and AUTOSAR E2E profile 2 (cantools).

A received frame becomes a typed sample, or a Rejection with its reason, or None for an
ID this side does not consume. Nothing unvalidated reaches the controller. A typed outgoing
message becomes a frame with its counter and CRC: the daemon hands over values, never signal
names, and the DBC's names live here alone (docs/bus.md). What can be worked out once
(message objects, data IDs, signal ranges, the sample builders) is worked out when the codec
is made, so decoding a frame is a dictionary lookup, a CRC and a cantools decode.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

from .dbc import DbcError, load_dbc, pin_range, unrepresentable
from .frame import Frame
from .messages import (ActuatorFeedbackOut, ActuatorReport, CommandSample, DemandSample, EncoderSample, Reason,
                       Rejection, StatusOut, SupervisorStatusOut, TorqueOut, TraceCommandsOut, TraceInputOut,
                       TraceTickOut, TraceTimingOut, TraceWeightsOut, Trigger)


# outgoing type -> (message, its signals, saturate): the trace saturates, since a pinned value
# in a diagnostic beats a lost frame; a command or a status out of range is an error. A tuple
# of signal names saturates those only: ActuatorFeedback pins HeldFor (a hold past 0.655 s is
# long, however long) and refuses anything else out of range
OUTGOING: dict[type, tuple[str, Callable[[Any], dict], bool | tuple[str, ...]]] = {
    TorqueOut: ("TorqueCommand", lambda m: {"Torque": m.torque, "Mode": m.mode, "Event": m.event}, False),
    StatusOut: ("ControllerStatus", lambda m: {
        "Mode": m.mode, "Faults": m.faults, "RejectedCrc": m.rejected_crc % 256,
        "RejectedCounter": m.rejected_counter % 256, "RejectedOther": m.rejected_other % 256,
        "MissedDeadlines": m.missed_deadlines % 256}, False),
    TraceCommandsOut: ("ControllerTrace", lambda m: {"Page": 0, "UK": m.u_k, "UK1": m.u_k1, "UTStar": m.u_cmd}, True),
    TraceTimingOut: ("ControllerTrace", lambda m: {"Page": 1, "TStar": m.t_star, "R": m.r}, True),
    TraceWeightsOut: ("ControllerTrace", lambda m: {"Page": 2, **{f"W{i + 1}": w for i, w in enumerate(m.weights)}},
                      True),
    TraceTickOut: ("ControllerTrace", lambda m: {"Page": 3, "TickTime": int(round(m.t_k * 1e6)) % 2**32,
                                                 "Hold": m.hold}, True),
    TraceInputOut: ("ControllerTrace", lambda m: {"Page": 4, "TakenIn": m.taken_in % 2**32,
                                                  "AnswerDelay": m.answer_delay or 0.0,
                                                  "Sent": int(m.answer_delay is not None)}, True),
    SupervisorStatusOut: ("SupervisorStatus", lambda m: {
        "Mode": m.mode, "Rules": m.rules, "MissedUpdates": m.missed % 65536, "LateUpdates": m.late % 256,
        "LostFrames": m.lost % 256}, False),
    ActuatorFeedbackOut: ("ActuatorFeedback", lambda m: {"AppliedTorque": m.torque, "Event": m.event,
                                                         "Latch": m.latch, "HeldFor": m.held_for}, ("HeldFor",)),
}


# --- incoming: message name -> builder from (timestamp, decoded signals); the contract's names
BUILDERS: dict[str, Callable[[float, dict], Any]] = {
    "BodyEncoder": lambda t, s: EncoderSample(t, s["Position"]),
    "CrankTrigger": lambda t, s: Trigger(t, s["CrankAngle"], s["EngineSpeed"], s["LatchDelay"], int(s["Event"])),
    "DriverDemand": lambda t, s: DemandSample(t, s["Force"]),
    "TorqueCommand": lambda t, s: CommandSample(t, s["Torque"], int(s["Mode"]), int(s["Event"])),
    "ActuatorFeedback": lambda t, s: ActuatorReport(t, s["AppliedTorque"], int(s["Event"]), int(s["Latch"]),
                                                    s["HeldFor"]),
    # the controller's own diagnostics, for a listener (the rig, a test, a log reader)
    "ControllerStatus": lambda t, s: StatusOut(int(s["Mode"]), int(s["Faults"]), int(s["RejectedCrc"]),
                                               int(s["RejectedCounter"]), int(s["RejectedOther"]),
                                               int(s["MissedDeadlines"])),
    "ControllerTrace": lambda t, s: TRACE_PAGES[int(s["Page"])](s),
    "SupervisorStatus": lambda t, s: SupervisorStatusOut(int(s["Mode"]), int(s["Rules"]), int(s["MissedUpdates"]),
                                                         int(s["LateUpdates"]), int(s["LostFrames"])),
}
TRACE_PAGES: dict[int, Callable[[dict], Any]] = {
    0: lambda s: TraceCommandsOut(s["UK"], s["UK1"], s["UTStar"]),
    1: lambda s: TraceTimingOut(s["TStar"], s["R"]),
    2: lambda s: TraceWeightsOut(tuple(s[f"W{i}"] for i in range(1, 7))),
    3: lambda s: TraceTickOut(s["TickTime"] * 1e-6, s["Hold"]),  # the microseconds modulo 2^32
    4: lambda s: TraceInputOut(int(s["TakenIn"]), s["AnswerDelay"] if s["Sent"] else None),
}
CONTROLLER_RX = ("BodyEncoder", "CrankTrigger", "DriverDemand", "ActuatorFeedback")
CONTROLLER_TX = ("TorqueCommand", "ControllerStatus", "ControllerTrace", "SupervisorStatus")
RIG_RX = ("TorqueCommand",)
RIG_TX = ("BodyEncoder", "CrankTrigger", "DriverDemand", "ActuatorFeedback")
E2E_SIGNALS = ("CRC", "Counter")
# What the codec relies on in a DBC, message by message: the signals it reads or writes (for a
# multiplexed message, per page). Every message is classic CAN with 8 bytes, E2E profile 2: the
# CRC in byte 0 and the alive counter in the low nibble of byte 1 (docs/bus.md).
CONTRACT: dict[str, dict[int | None, tuple[str, ...]]] = {
    "BodyEncoder": {None: ("Position",)},
    "CrankTrigger": {None: ("CrankAngle", "EngineSpeed", "LatchDelay", "Event")},
    "DriverDemand": {None: ("Force",)},
    "TorqueCommand": {None: ("Torque", "Mode", "Event")},
    "ActuatorFeedback": {None: ("AppliedTorque", "Event", "Latch", "HeldFor")},
    "ControllerStatus": {None: ("Mode", "Faults", "RejectedCrc", "RejectedCounter", "RejectedOther",
                                "MissedDeadlines")},
    "SupervisorStatus": {None: ("Mode", "Rules", "MissedUpdates", "LateUpdates", "LostFrames")},
    "ControllerTrace": {0: ("UK", "UK1", "UTStar"), 1: ("TStar", "R"), 2: tuple(f"W{i}" for i in range(1, 7)),
                        3: ("TickTime", "Hold"), 4: ("TakenIn", "AnswerDelay", "Sent")},
}
E2E_LAYOUT = {"CRC": (0, 8), "Counter": (8, 4)}  # signal -> (start bit, length), little endian
FRAME_LENGTH = 8


def contract_problems(db, messages) -> list[str]:
    """What `messages` of `db` lack of CONTRACT, one line each; empty if the codec can use them."""
    problems = []
    for name in messages:
        try:
            m = db.get_message_by_name(name)
        except KeyError:
            problems.append(f"no message {name}")
            continue
        if m.length != FRAME_LENGTH or m.is_extended_frame or m.is_fd:
            problems.append(f"{name}: must be a classic CAN frame of {FRAME_LENGTH} bytes with an 11-bit ID")
        by_name = {s.name: s for s in m.signals}
        for e2e, (start, length) in E2E_LAYOUT.items():
            sig = by_name.get(e2e)
            if sig is None or sig.start != start or sig.length != length or sig.byte_order != "little_endian":
                problems.append(f"{name}: E2E profile 2 needs signal {e2e} at bit {start}, {length} bits, "
                                f"little endian")
        for page, signals in CONTRACT[name].items():
            problems += [f"{name}.{x}: {why}" for x in signals if x in by_name and (why := unrepresentable(by_name[x]))]
            missing = [x for x in signals if x not in by_name]
            if page is not None:
                missing += [x for x in signals if x in by_name and page not in (by_name[x].multiplexer_ids or ())]
            if missing:
                where = f" page {page}" if page is not None else ""
                problems.append(f"{name}{where}: no signal {', '.join(missing)}")
    return problems


def data_id(frame_id: int) -> int:
    """The E2E data ID of a message: the low 8 bits of its CAN ID (docs/bus.md, "E2E protection"). The one place."""
    return frame_id & 0xFF


class CounterCheck:
    """The alive-counter check of one message, in the manner of opendbc's CAN parser.

    A step of 1 is good; a step of 2 is one lost frame and is tolerated; a repeat is a
    stale frame and is refused. Every other step adds to a failure count that good steps
    pay back; at MAX_BAD the message is invalid and its frames are refused until the
    count has come down again.
    """

    MAX_BAD = 5

    def __init__(self) -> None:
        self.last: int | None = None
        self.fails = 0
        self.step: int | None = None  # the step of the latest frame; None for the first one

    @property
    def gap(self) -> int:
        """Frames the latest step skipped: k - 1 for a step of k from 2 to 15, else 0 (a repeat
        loses nothing; a gap of 16 or more aliases to a shorter one, modulo 16)."""
        return self.step - 1 if self.step is not None and self.step >= 2 else 0

    def accept(self, counter: int) -> bool:
        if self.last is None:
            self.last = counter
            self.step = None
            return True
        step = self.step = (counter - self.last) % 16
        self.last = counter
        if step == 1:
            self.fails = max(self.fails - 1, 0)
        elif step != 2:
            self.fails = min(self.fails + 1, self.MAX_BAD)
        return step != 0 and self.fails < self.MAX_BAD


@dataclass
class _Rx:
    msg: Any
    name: str
    data_id: int
    ranges: list[tuple[str, float, float]]
    build: Callable[[float, dict], Any]
    counter: CounterCheck


class Codec:
    def __init__(self, consume=CONTROLLER_RX, produce=CONTROLLER_TX, dbc: str | Path | None = None):
        """Raises DbcError for a DBC that does not load or lacks what the codec relies on."""
        self.db = load_dbc(dbc)
        problems = contract_problems(self.db, dict.fromkeys((*consume, *produce)))
        if problems:
            raise DbcError("; ".join(problems))
        self._rx: dict[int, _Rx] = {}
        for name in consume:
            m = self.db.get_message_by_name(name)
            ranges = [(s.name, s.minimum, s.maximum) for s in m.signals
                      if s.name not in E2E_SIGNALS and s.minimum is not None]
            self._rx[m.frame_id] = _Rx(m, name, data_id(m.frame_id), ranges, BUILDERS[name], CounterCheck())
        self._tx = {name: self.db.get_message_by_name(name) for name in produce}
        self._tx_ranges = {name: {s.name: (s.minimum, s.maximum) for s in m.signals if s.minimum is not None}
                           for name, m in self._tx.items()}
        self._tx_pins = {name: {s.name: pin_range(s) for s in m.signals if s.minimum is not None}
                         for name, m in self._tx.items()}
        self._tx_signals = {name: {s.name: s for s in m.signals} for name, m in self._tx.items()}
        self._tx_counter = {name: 0 for name in produce}
        self.rejected: Counter[Reason] = Counter()
        # frames lost by consumed message, from the gaps in its alive counter (CounterCheck.gap)
        self.lost: Counter[str] = Counter()
        self._lost_untaken = 0

    def take_lost(self) -> int:
        """Frames lost, all consumed messages together, since the last call (Codec.lost keeps
        the running counts by message)."""
        n, self._lost_untaken = self._lost_untaken, 0
        return n

    def frame_id(self, name: str) -> int:
        return self.db.get_message_by_name(name).frame_id

    def tx_ids(self) -> tuple[int, ...]:
        """The IDs of the messages this side sends."""
        return tuple(m.frame_id for m in self._tx.values())

    def filters(self) -> list[dict]:
        """python-can receive filters for exactly the consumed IDs."""
        return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in self._rx]

    def decode(self, frame: Frame):
        """A typed sample, a Rejection (counted), or None for an ID not consumed here."""
        rx = None if frame.is_extended_id else self._rx.get(frame.arbitration_id)
        if rx is None:
            return None
        data, t = frame.data, frame.timestamp
        # before the length and the CRC: an FD frame of 8 bytes can carry a valid E2E payload
        if frame.is_fd:
            return self._reject(t, rx, Reason.FD, f"CAN FD frame of {len(data)} bytes")
        if len(data) != rx.msg.length:
            return self._reject(t, rx, Reason.LENGTH, f"{len(data)} bytes, expected {rx.msg.length}")
        if not check_profile2_crc(data, rx.data_id):
            return self._reject(t, rx, Reason.CRC)
        # the CRC is good, so the counter is the sender's: check it before the content
        accepted = rx.counter.accept(data[1] & 0x0F)
        if gap := rx.counter.gap:  # counted whether or not this frame is accepted
            self.lost[rx.name] += gap
            self._lost_untaken += gap
        if not accepted:
            return self._reject(t, rx, Reason.COUNTER, f"counter {data[1] & 0x0F}")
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
        return rx.build(t, signals)

    def _reject(self, t: float, rx: _Rx, reason: Reason, detail: str = "") -> Rejection:
        self.rejected[reason] += 1
        return Rejection(t, rx.name, reason, detail)

    def signal_range(self, message: str, signal: str) -> tuple[float, float]:
        m = self.db.get_message_by_name(message)
        s = m.get_signal_by_name(signal)
        return s.minimum, s.maximum

    def as_sent(self, message: str, signal: str, value: float) -> float | None:
        """`value` as a frame of ours carries it, rounded to the signal's step: what its reader
        decodes. None where the frame would carry a bound of the signal's range instead."""
        sig = self._tx_signals[message][signal]
        lo, hi = self._tx_pins[message][signal]
        carried = sig.raw_to_scaled(sig.scaled_to_raw(value), decode_choices=False)
        return carried if lo < carried < hi else None

    def pack(self, message) -> Frame:
        """The frame for a typed outgoing message (OUTGOING), with its counter and CRC."""
        name, signals, saturate = OUTGOING[type(message)]
        return self.encode(name, signals(message), saturate)

    def encode(self, name: str, signals: dict, saturate: bool | tuple[str, ...] = False) -> Frame:
        """The frame of message `name` with these signals, the next alive counter and the CRC.

        `saturate` clips values to the DBC ranges (for diagnostics such as the trace, where a
        pinned value beats a lost frame), every signal with True or the named ones with a
        tuple; any other value out of range raises.
        """
        msg = self._tx[name]
        ranges, pins = self._tx_ranges[name], self._tx_pins[name]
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
        counter = self._tx_counter[name]
        self._tx_counter[name] = (counter + 1) % 16
        # ranges are checked above against the same DBC numbers; cantools' strict check would
        # only repeat that work, a quarter of the cost of an encode on the answer path
        payload = msg.encode({**signals, "CRC": 0, "Counter": counter}, strict=False)
        return Frame(msg.frame_id, bytes(apply_profile2_crc(payload, data_id(msg.frame_id))))

    def decode_any(self, frame: Frame) -> tuple[str, dict] | None:
        """Every DBC message, for analysis of a log: (name, signals), or None if unknown. An
        extended-ID or CAN FD frame is none of the contract's, whatever its ID's low bits
        (a candump log holds every frame on the bus)."""
        if frame.is_extended_id or frame.is_fd:
            return None
        try:
            m = self.db.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            return None
        try:
            return m.name, m.decode(frame.data, decode_choices=False)
        except Exception:
            return None

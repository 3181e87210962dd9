"""A message's signals read and placed at their DBC bit positions, for the answer path's two
frames: the crank trigger the service reads and the torque command it packs.

cantools decodes and encodes any message (multiplexing, both byte orders, choices, containers),
and that generality costs: its decode of the trigger and its encode of the command were a
third of what the service adds to a bare echo's round trip (docs/results.md, "The answer path,
step by step"). A plain layout (little-endian integer signals, no multiplexing) is a shift and a
mask per signal, scaled by cantools' own conversion of the signal, so the numbers are cantools'
numbers; tests/test_bitfields.py holds both ways equal to cantools' decode and encode over random
values. Any other layout has no Layout (of() returns None) and keeps the codec's cantools path.
"""
from __future__ import annotations

from typing import Callable, NamedTuple


class Field(NamedTuple):
    start: int  # the least significant bit, counted from bit 0 of byte 0 (cantools' little-endian start)
    mask: int
    sign: int  # the sign bit's value for a signed signal, else 0
    to_value: Callable  # the signal's raw_to_scaled
    to_raw: Callable  # the signal's numeric_scaled_to_raw
    raw_min: int  # what its bits can carry
    raw_max: int


class Layout:
    """The named signals of one message, in the order given."""

    def __init__(self, fields: tuple[Field, ...]):
        self.fields = fields

    @classmethod
    def of(cls, message, names: tuple[str, ...]) -> "Layout | None":
        """The layout of `names` in a cantools message, or None where it is not plain."""
        if message.is_multiplexed() or getattr(message, "is_container", False):
            return None
        fields = []
        for name in names:
            s = message.get_signal_by_name(name)
            if s.byte_order != "little_endian" or s.is_float or s.conversion.is_float:
                return None
            sign = 1 << (s.length - 1) if s.is_signed else 0
            fields.append(Field(s.start, (1 << s.length) - 1, sign, s.conversion.raw_to_scaled,
                                s.conversion.numeric_scaled_to_raw, -sign, (1 << s.length) - 1 - sign if sign else
                                (1 << s.length) - 1))
        return cls(tuple(fields))

    def read(self, data: bytes) -> list:
        """The signals' values (scaled, choices not decoded) from a payload of the message's length."""
        n = int.from_bytes(data, "little")
        out = []
        for f in self.fields:
            raw = (n >> f.start) & f.mask
            if raw & f.sign:
                raw -= f.mask + 1
            out.append(f.to_value(raw, False))
        return out

    def place(self, values, length: int) -> bytes | None:
        """The payload carrying `values` (scaled) and zeros elsewhere; None for a value whose raw
        value its bits cannot carry (cantools' encode then says why)."""
        n = 0
        for f, v in zip(self.fields, values):
            raw = f.to_raw(v)
            if not f.raw_min <= raw <= f.raw_max:
                return None
            n |= (raw & f.mask) << f.start
        return n.to_bytes(length, "little")

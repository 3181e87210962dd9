"""The protection of one message, chosen by name in the configuration (docs/bus.md, "Protection").

A frame is protected by a checksum or CRC over its payload and an alive counter, so that a
receiver can tell a corrupted, repeated or stale frame from a good one. A rig built by someone
else picks its own: AUTOSAR E2E profile 2 or 5 (cantools' definitions; profile 2's CRC-8 by a
table here, since it runs twice on every answer: see profile2_crc), a J1939 message
counter and checksum in byte 8 (TSC1's of J1939-71, or the Digital Annex's of XBR), an alive
counter alone, or nothing.
Each is a small class with one interface, so the codec never asks which one it has:

- `prepare(signals, counter)` adds the protection's own signals to those being encoded;
- `seal(payload, frame_id)` writes the checksum into the encoded payload;
- `intact(data, frame_id)` says whether a received payload's checksum is good;
- `counter(data)` reads the alive counter back, `modulus` says where it wraps.

Other AUTOSAR profiles (P1, P4, P6, P7, P11) are not offered: the one PyPI package that
implements them is a C extension with a single maintainer, and no rig this service was asked for
uses them. A rig that does is one class here away.
"""
from __future__ import annotations

from dataclasses import dataclass

from cantools.autosar.end_to_end import apply_profile5_crc, check_profile5_crc

NAMES = ("autosar_p2", "autosar_p5", "j1939", "j1939_da", "counter", "none")
# where each profile puts its signals: signal role -> (start bit, length), little endian (cantools'
# numbering); the counter of `counter` is wherever the configuration names it
LAYOUT = {
    "autosar_p2": {"crc": (0, 8), "counter": (8, 4)},
    "autosar_p5": {"crc": (0, 16), "counter": (16, 8)},
    "j1939": {"counter": (56, 4), "checksum": (60, 4)},
    "j1939_da": {"counter": (56, 4), "checksum": (60, 4)},
}


def _crc8_table(poly: int) -> bytes:
    """The CRC-8 register after each byte value, most significant bit first."""
    table = bytearray(256)
    for value in range(256):
        r = value
        for _ in range(8):
            r = ((r << 1) ^ poly) & 0xFF if r & 0x80 else (r << 1) & 0xFF
        table[value] = r
    return bytes(table)


_CRC8H2F = _crc8_table(0x2F)


def profile2_crc(payload: bytes, data_id: int) -> int:
    """AUTOSAR E2E profile 2's CRC-8 (polynomial 0x2F, start and final XOR 0xFF) over bytes 2..n
    and the data ID: cantools' compute_profile2_crc, one table look-up a byte. cantools runs
    crccheck's bit loop in Python, the larger part of a frame's decode or pack, and the answer
    path checks one and seals one (tests/test_protection.py keeps the two equal)."""
    crc = 0xFF
    for byte in payload[1:]:
        crc = _CRC8H2F[crc ^ byte]
    return _CRC8H2F[crc ^ data_id] ^ 0xFF


class ProtectionError(ValueError):
    """A protection that cannot be built for a message; the text says what is missing."""


@dataclass(frozen=True)
class NoProtection:
    """No checksum, no counter: the receiver cannot tell a repeated or a stale frame (check-config
    and the service's STATUS= line say so)."""

    name = "none"
    modulus = 0

    @property
    def signals(self) -> tuple[str, ...]:
        return ()

    def prepare(self, signals: dict, counter: int) -> dict:
        return signals

    def seal(self, payload: bytes, frame_id: int) -> bytes:
        return bytes(payload)

    def intact(self, data: bytes, frame_id: int) -> bool:
        return True

    def counter(self, data: bytes) -> int | None:
        return None


@dataclass(frozen=True)
class AliveCounter(NoProtection):
    """An alive counter alone, in a signal the configuration names: a repeat or a gap shows, a
    corrupted payload does not."""

    counter_signal: str = "Counter"
    start: int = 0
    length: int = 4
    name = "counter"

    @property
    def modulus(self) -> int:  # type: ignore[override]: a class constant elsewhere
        return 2 ** self.length

    @property
    def signals(self) -> tuple[str, ...]:
        return (self.counter_signal,)

    def prepare(self, signals: dict, counter: int) -> dict:
        return {**signals, self.counter_signal: counter}

    def counter(self, data: bytes) -> int | None:
        return (int.from_bytes(data, "little") >> self.start) & (self.modulus - 1)


@dataclass(frozen=True)
class _CrcAndCounter(NoProtection):
    """An AUTOSAR profile: a CRC signal and a counter signal that the encode fills in."""

    crc_signal: str = "CRC"
    counter_signal: str = "Counter"

    @property
    def signals(self) -> tuple[str, ...]:
        return (self.crc_signal, self.counter_signal)

    def prepare(self, signals: dict, counter: int) -> dict:
        return {**signals, self.crc_signal: 0, self.counter_signal: counter}


@dataclass(frozen=True)
class AutosarP2(_CrcAndCounter):
    """AUTOSAR E2E profile 2: CRC-8 (0x2F) in byte 0 over the payload and a data ID that the
    4-bit counter in the low nibble of byte 1 picks from a list of 16 (sixteen times the same ID
    for one ID, as the shipped contract uses)."""

    data_ids: tuple[int, ...] = (0,) * 16
    name = "autosar_p2"
    modulus = 16

    def seal(self, payload: bytes, frame_id: int) -> bytes:
        return bytes((profile2_crc(payload, self.data_ids[payload[1] & 0x0F]),)) + bytes(payload[1:])

    def intact(self, data: bytes, frame_id: int) -> bool:  # on every frame received: no call more
        return len(data) >= 2 and data[0] == profile2_crc(data, self.data_ids[data[1] & 0x0F])

    def counter(self, data: bytes) -> int | None:
        return data[1] & 0x0F


@dataclass(frozen=True)
class AutosarP5(_CrcAndCounter):
    """AUTOSAR E2E profile 5: CRC-16 in bytes 0-1 over the payload and a 16-bit data ID, and an
    8-bit counter in byte 2."""

    data_id: int = 0
    name = "autosar_p5"
    modulus = 256

    def seal(self, payload: bytes, frame_id: int) -> bytes:
        return bytes(apply_profile5_crc(payload, self.data_id))

    def intact(self, data: bytes, frame_id: int) -> bool:
        return check_profile5_crc(data, self.data_id)

    def counter(self, data: bytes) -> int | None:
        return data[2]


def _j1939_sum(data: bytes, frame_id: int) -> int:
    """Bytes 1-7, the message counter (the low nibble of byte 8) and the four bytes of the
    29-bit identifier: what both J1939 checksums fold."""
    return sum(data[:7]) + (data[7] & 0x0F) + sum(frame_id.to_bytes(4, "little"))


def j1939_checksum(data: bytes, frame_id: int) -> int:
    """TSC1's message checksum (J1939-71, SPN 4207), as engine makers publish it: the sum folded
    to three bits, (((sum >> 6) & 3) + (sum >> 3) + sum) & 7."""
    total = _j1939_sum(data, frame_id)
    return (((total >> 6) & 0x03) + (total >> 3) + total) & 0x07


def j1939_da_checksum(data: bytes, frame_id: int) -> int:
    """The J1939 Digital Annex's four-bit checksum (XBR and later messages): the sum folded as
    ((sum >> 4) + sum) & 0x0F."""
    total = _j1939_sum(data, frame_id)
    return ((total >> 4) + total) & 0x0F


@dataclass(frozen=True)
class J1939Counter(NoProtection):
    """A J1939 message counter (the low nibble of byte 8) and checksum (the high nibble). The
    checksum covers the identifier, so a frame from another source address fails it even where
    its payload is the same. `j1939` is TSC1's (J1939-71: a counter 0-7, a three-bit checksum);
    `j1939_da` the Digital Annex's (XBR: a counter 0-15, a four-bit checksum)."""

    counter_signal: str = "MessageCounter"
    checksum_signal: str = "MessageChecksum"
    name: str = "j1939"

    @property
    def modulus(self) -> int:  # type: ignore[override]: a class constant elsewhere
        return 8 if self.name == "j1939" else 16

    def _checksum(self, data: bytes, frame_id: int) -> int:
        return (j1939_checksum if self.name == "j1939" else j1939_da_checksum)(data, frame_id)

    @property
    def signals(self) -> tuple[str, ...]:
        return (self.counter_signal, self.checksum_signal)

    def prepare(self, signals: dict, counter: int) -> dict:
        return {**signals, self.counter_signal: counter, self.checksum_signal: 0}

    def seal(self, payload: bytes, frame_id: int) -> bytes:
        out = bytearray(payload)
        out[7] = (out[7] & 0x0F) | (self._checksum(out, frame_id) << 4)
        return bytes(out)

    def intact(self, data: bytes, frame_id: int) -> bool:
        return len(data) == 8 and data[7] >> 4 == self._checksum(data, frame_id)

    def counter(self, data: bytes) -> int | None:
        return data[7] & 0x0F


def signals_at(message, layout: dict[str, tuple[int, int]]) -> tuple[dict[str, str], list[str]]:
    """The message's signals where a profile puts them (role -> name), and a line per one absent."""
    found, missing = {}, []
    for role, (start, length) in layout.items():
        hit = [s.name for s in message.signals
               if s.start == start and s.length == length and s.byte_order == "little_endian"]
        if hit:
            found[role] = hit[0]
        else:
            missing.append(f"no {role} signal at bit {start}, {length} bits, little endian")
    return found, missing


def build(name: str, message, *, data_id=None, counter: str | None = None):
    """The protection `name` for `message` (a cantools Message). Raises ProtectionError naming
    what the profile needs and the message lacks."""
    if name == "none":
        return NoProtection()
    if name == "counter":
        sig = next((s for s in message.signals if s.name == (counter or "Counter")), None)
        if sig is None:
            raise ProtectionError(f"no counter signal {counter or 'Counter'!r} (name it with counter = \"...\")")
        if sig.byte_order != "little_endian" or sig.is_signed:
            raise ProtectionError(f"counter signal {sig.name} must be unsigned and little endian")
        return AliveCounter(sig.name, sig.start, sig.length)
    if name not in LAYOUT:
        raise ProtectionError(f"unknown protection {name!r}; known: {', '.join(NAMES)}")
    found, missing = signals_at(message, LAYOUT[name])
    if missing:
        raise ProtectionError(f"{name} needs " + "; ".join(missing))
    if name in ("j1939", "j1939_da"):  # its signals in byte 8: an 8-byte message
        return J1939Counter(found["counter"], found["checksum"], name)
    if data_id is None:
        raise ProtectionError(f"{name} needs a data_id (AUTOSAR data IDs come from the ARXML, never the DBC)")
    if name == "autosar_p2":
        ids = tuple(data_id) if isinstance(data_id, (list, tuple)) else (data_id,)
        if len(ids) not in (1, 16) or not all(isinstance(i, int) and 0 <= i <= 0xFF for i in ids):
            raise ProtectionError("autosar_p2 data_id must be one integer 0-255, or a list of 16 (one per counter)")
        return AutosarP2(found["crc"], found["counter"], ids * 16 if len(ids) == 1 else ids)
    if not isinstance(data_id, int) or not 0 <= data_id <= 0xFFFF:
        raise ProtectionError("autosar_p5 data_id must be an integer 0-65535")
    return AutosarP5(found["crc"], found["counter"], data_id)

"""Roles mapped onto the rig's DBC: for each role its message, the signal of each field with its
conversion to the core's units, constants, cycle time, receive timeout and protection (docs/bus.md,
"Mapping a rig's own bus").

Read from the configuration's `[roles.*]` tables. With none, the shipped contract of
configs/rig.dbc is the mapping (`Mapping.contract`), byte for byte what the service sent before
mappings existed. Every problem of a mapping is one line naming the file, the role, the field
and the reason, and all of them are reported at once (MappingError.problems), as check-config
reports a configuration.

A message is named by its DBC name, by its frame ID, or, for J1939, by its PGN: a PGN matches
whatever source address sends it (cantools looks messages up by the whole 29-bit ID, so an
engine at another address would not be found by ID). A field's value is `signal * scale +
offset` in the core's units (torque in % of a reference torque: scale = reference / 100), an
enumeration's raw values are listed by core value (`values`), a field the rig does not send
has a constant `value`, and a field may come from another message (EEC1's engine speed beside
a timing module's crank frame): its latest value, while fresh.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from . import protection as prot
from .dbc import default_dbc, load_dbc, receive_timeout, unrepresentable
from .roles import CONTROLLER, ROLES, RIG, RoleDef

CONTRACT_NODE = "Controller"  # the controller's node in the shipped DBC
COMMON_KEYS = ("message", "frame_id", "pgn", "protection", "data_id", "counter", "cycle_time", "timeout",
               "constants", "enabled", "source_address", "extended")
FIXED = "fixed"  # [roles.driver_demand] fixed = N: no demand frame, this demand
FIELD_KEYS = ("signal", "scale", "offset", "values", "value", "message", "pgn")
STANDARD_MASK, EXTENDED_MASK = 0x7FF, 0x1FFFFFFF


class MappingError(ValueError):
    """A mapping that cannot be used; `problems` has one line each."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


def data_id(frame_id: int) -> int:
    """The E2E data ID of a message of the shipped contract, and of ptdamp's own frames wherever
    they are moved: the low 8 bits of its CAN ID (docs/bus.md, "E2E protection"). The one place."""
    return frame_id & 0xFF


def pgn_of(frame_id: int) -> int:
    """The PGN of a 29-bit J1939 identifier: PDU1 (PF < 240) carries a destination in PS, which is
    no part of the PGN; PDU2 carries a group extension, which is."""
    pf, ps = (frame_id >> 16) & 0xFF, (frame_id >> 8) & 0xFF
    return ((frame_id >> 8) & 0x3FF00) | (ps if pf >= 240 else 0)


def pgn_mask(pgn: int) -> int:
    """The bits of an identifier that a PGN fixes (priority and source address are free; so is a
    PDU1 message's destination)."""
    return 0x3FFFF00 if (pgn >> 8) & 0xFF >= 240 else 0x3FF0000


@dataclass(frozen=True)
class FieldMap:
    """How one core field is carried: `signal * scale + offset`, an enumeration, a constant, or
    the latest value of a signal of another message (`source`)."""
    name: str
    signal: str | None = None
    scale: float = 1.0
    offset: float = 0.0
    values: tuple[int, ...] | None = None  # raw value by core value
    value: float | None = None  # a constant the rig does not send
    source: str | None = None  # the name of the Binding of another message
    integer: bool = False

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0 and self.values is None

    def to_core(self, raw: float):
        if self.values is not None:
            return self.values.index(int(raw))  # ValueError: a raw value no core value maps to
        v = raw * self.scale + self.offset if not self.identity else raw
        return int(round(v)) if self.integer else v

    def to_signal(self, v: float):
        if self.values is not None:
            return self.values[int(v)]
        return (v - self.offset) / self.scale if not self.identity else v


@dataclass
class Binding:
    """A role (or a source of one of its fields) bound to a message of the DBC."""
    name: str  # the role, or "role.field" for a source
    role: RoleDef | None
    message: Any  # cantools Message: its layout; the ID sent is `frame_id`
    frame_id: int
    extended: bool
    pgn: int | None  # received by PGN, whatever the source address
    protection: Any
    fields: dict[str, FieldMap] = field(default_factory=dict)
    constants: dict[str, float] = field(default_factory=dict)
    cycle_time: float | None = None  # s
    timeout: float | None = None  # s

    @property
    def match(self) -> tuple[int, int]:
        """(can_id, can_mask) of a receive filter for this binding."""
        if self.pgn is not None:
            mask = pgn_mask(self.pgn)
            return self.frame_id & mask, mask
        return self.frame_id, EXTENDED_MASK if self.extended else STANDARD_MASK


@dataclass
class Mapping:
    bindings: dict[str, Binding]  # by role, and the sources by "role.field"
    warnings: list[str] = field(default_factory=list)
    absent: tuple[str, ...] = ()  # optional roles the rig does not carry
    mapped: bool = False  # from the configuration, not the shipped contract
    db: Any = None  # the DBC
    fixed_demand: float | None = None  # N, for a rig with no demand frame

    def dbc_messages(self) -> list:
        return list(self.db.messages) if self.db is not None else []

    def role(self, name: str) -> Binding | None:
        return self.bindings.get(name)

    def unprotected(self) -> list[str]:
        return [n for n, b in self.bindings.items() if b.protection.name == "none"]

    @classmethod
    def contract(cls, dbc=None, roles=tuple(ROLES)) -> "Mapping":
        """The shipped contract on `dbc` (configs/rig.dbc by default) for `roles`: each on its
        message by name, E2E profile 2 with the low byte of the ID as data ID, classic 8-byte
        11-bit frames."""
        db = load_dbc(dbc)
        problems: list[str] = []
        bindings = {}
        for name, role in ROLES.items():  # those not needed are bound where the DBC has them
            try:
                m = db.get_message_by_name(role.contract)
            except KeyError:
                problems += [f"no message {role.contract}"] if name in roles else []
                continue
            lacking = contract_problems(m, role)
            if lacking:
                problems += lacking if name in roles else []
                continue
            bindings[name] = Binding(name, role, m, m.frame_id, False, None,
                                     prot.AutosarP2("CRC", "Counter", (data_id(m.frame_id),) * 16),
                                     {f.name: FieldMap(f.name, s, integer=f.integer)
                                      for f, s in zip(role.fields, role.contract_signals)},
                                     cycle_time=m.cycle_time / 1000.0 if m.cycle_time else None)
            b = bindings[name]
            b.timeout = receive_timeout(b.cycle_time) if b.cycle_time else None
        if problems:
            raise MappingError(problems)
        return cls(bindings, db=db)

    @classmethod
    def load(cls, roles: dict | None, dbc=None, where: str = "<config>") -> "Mapping":
        """The configuration's `[roles]` on `dbc`; with none, the shipped contract."""
        if not roles:
            return cls.contract(dbc)
        return _Reader(roles, dbc, where).read()


# What the codec relies on in the shipped contract's messages: for a multiplexed message, the
# signals of each page. Every message is classic CAN with 8 bytes and an 11-bit ID, E2E profile 2.
OWN_LAYOUT: dict[str, dict[int | None, tuple[str, ...]]] = {
    "ControllerStatus": {None: ("Mode", "Faults", "RejectedCrc", "RejectedCounter", "RejectedOther",
                                "MissedDeadlines")},
    "SupervisorStatus": {None: ("Mode", "Rules", "MissedUpdates", "LateUpdates", "LostFrames")},
    "ControllerTrace": {0: ("UK", "UK1", "UTStar"), 1: ("TStar", "R"), 2: tuple(f"W{i}" for i in range(1, 7)),
                        3: ("TickTime", "Hold"), 4: ("TakenIn", "AnswerDelay", "Sent")},
}
FRAME_LENGTH = 8
E2E_LAYOUT = {"CRC": (0, 8), "Counter": (8, 4)}  # signal -> (start bit, length), little endian


def _layout(role: RoleDef) -> dict[int | None, tuple[str, ...]]:
    return OWN_LAYOUT[role.contract] if role.own else {None: role.contract_signals}


def contract_problems(m, role: RoleDef, check_frame: bool = True) -> list[str]:
    """What a message lacks of the shipped contract's layout for `role`, one line each."""
    name, problems = m.name, []
    if check_frame and (m.length != FRAME_LENGTH or m.is_extended_frame or m.is_fd):
        problems.append(f"{name}: must be a classic CAN frame of {FRAME_LENGTH} bytes with an 11-bit ID")
    by_name = {s.name: s for s in m.signals}
    for e2e, (start, length) in E2E_LAYOUT.items():
        sig = by_name.get(e2e)
        if sig is None or sig.start != start or sig.length != length or sig.byte_order != "little_endian":
            problems.append(f"{name}: E2E profile 2 needs signal {e2e} at bit {start}, {length} bits, little endian")
    for page, signals in _layout(role).items():
        problems += [f"{name}.{x}: {why}" for x in signals if x in by_name and (why := unrepresentable(by_name[x]))]
        missing_sig = [x for x in signals if x not in by_name]
        if page is not None:
            missing_sig += [x for x in signals if x in by_name and page not in (by_name[x].multiplexer_ids or ())]
        if missing_sig:
            problems.append(f"{name}{f' page {page}' if page is not None else ''}: no signal {', '.join(missing_sig)}")
    return problems


class _Reader:
    """One mapping read from the configuration, every problem collected."""

    def __init__(self, roles: dict, dbc, where: str):
        self.roles, self.where = roles, where
        self.dbc_name = str(dbc or default_dbc())
        self.db = load_dbc(dbc)
        self.problems: list[str] = []
        self.warnings: list[str] = []
        self.node = CONTRACT_NODE

    def _bad(self, role: str, key: str, why: str) -> None:
        self.problems.append(f"{self.where}: [roles.{role}] {key}: {why}")

    def read(self) -> Mapping:
        roles = dict(self.roles)
        node = roles.pop("node", CONTRACT_NODE)
        if not isinstance(node, str):
            self.problems.append(f"{self.where}: [roles] node = {node!r}: must be the DBC's name of ptdamp's node")
        else:
            self.node = node
        bindings: dict[str, Binding] = {}
        for name in roles:
            if name not in ROLES:
                self.problems.append(f"{self.where}: [roles.{name}]: unknown role; known: {', '.join(ROLES)}")
            elif not isinstance(roles[name], dict):
                self.problems.append(f"{self.where}: [roles.{name}]: must be a table")
        absent = []
        fixed = None
        demand = roles.get("driver_demand")
        if isinstance(demand, dict) and FIXED in demand:
            fixed = demand[FIXED]
            if isinstance(fixed, bool) or not isinstance(fixed, (int, float)) or not math.isfinite(fixed):
                self._bad("driver_demand", FIXED, f"{fixed!r}: must be a demand in N")
            elif set(demand) - {FIXED, "enabled"}:
                self._bad("driver_demand", FIXED, "a fixed demand has no message: give fixed alone, or a message")
            fixed = float(fixed) if isinstance(fixed, (int, float)) else None
        for name, role in ROLES.items():
            table = roles.get(name)
            if name == "driver_demand" and fixed is not None:
                absent.append(name)
                continue
            if not isinstance(table, dict) or table.get("enabled", True) is False:
                if not role.optional:
                    self._bad(name, "message", "required role, not mapped")
                else:
                    absent.append(name)
                continue
            b = self._binding(name, role, table, bindings)
            if b is not None:
                bindings[name] = b
        self._clashes(bindings)
        if self.problems:
            raise MappingError(self.problems)
        for name, b in bindings.items():
            if b.protection.name == "none":
                self.warnings.append(f"[roles.{name}] protection = \"none\": a repeated or stale {b.message.name} "
                                     f"frame cannot be told from a good one")
        return Mapping(bindings, self.warnings, tuple(absent), mapped=True, db=self.db, fixed_demand=fixed)

    # --- messages --------------------------------------------------------------------------
    def _message(self, role: str, key: str, table: dict, own_layout: str | None = None):
        """(message, frame_id, extended, pgn) named by `table`, or None after a problem."""
        given = [k for k in ("message", "frame_id", "pgn") if k in table]
        if len(given) > 1:
            self._bad(role, key, f"give one of message, frame_id, pgn, not {', '.join(given)}")
            return None
        extended = table.get("extended")
        if own_layout is not None:  # ptdamp's own frame: its layout, from this DBC or the shipped one
            try:
                m = self.db.get_message_by_name(own_layout)
            except KeyError:
                m = load_dbc(default_dbc()).get_message_by_name(own_layout)
            fid = table.get("frame_id", m.frame_id)
            if not isinstance(fid, int) or not 0 <= fid <= EXTENDED_MASK:
                self._bad(role, "frame_id", f"{fid!r}: must be a CAN ID")
                return None
            ext = bool(extended) if extended is not None else fid > STANDARD_MASK
            return m, fid, ext, None
        if not given:
            self._bad(role, key, "name the message: message = \"NAME\", frame_id = ID or pgn = PGN")
            return None
        try:
            if "message" in table:
                m = self.db.get_message_by_name(table["message"])
                return m, m.frame_id, m.is_extended_frame, None
            if "frame_id" in table:
                fid = table["frame_id"]
                m = next(x for x in self.db.messages if x.frame_id == fid)
                return m, m.frame_id, m.is_extended_frame, None
            pgn = table["pgn"]
            hits = [x for x in self.db.messages if x.is_extended_frame and pgn_of(x.frame_id) == pgn]
            if not hits:
                raise StopIteration
            return hits[0], hits[0].frame_id, True, pgn
        except (KeyError, StopIteration, TypeError):
            what = next(f"{k} = {table[k]!r}" if k == "message" else f"{k} = {table[k]:#x}"
                        if isinstance(table[k], int) else f"{k} = {table[k]!r}" for k in given)
            self._bad(role, key, f"{what}: not in the DBC {self.dbc_name}")
            return None

    def _binding(self, name: str, role: RoleDef, table: dict, done: dict) -> Binding | None:
        known = COMMON_KEYS + tuple(f.name for f in role.fields)
        for k in table:
            if k not in known:
                self._bad(name, k, f"unknown key; known: {', '.join(known)}")
        found = self._message(name, "message", table, role.contract if role.own else None)
        if found is None:
            return None
        m, fid, ext, pgn = found
        n_before = len(self.problems)
        if role.own:  # ptdamp's layout, from a DBC that may have been edited
            self.problems += [f"{self.where}: [roles.{name}] message: {p}"
                              for p in contract_problems(m, role, check_frame=False)]
        if m in self.db.messages:  # not ptdamp's own layout, taken from the shipped DBC
            self._direction(name, role.sender, m)
        if m.is_fd or m.length > 8:
            self._bad(name, "message", f"{m.name} is a CAN FD frame of {m.length} bytes; ptdamp speaks classic CAN")
        if role.sender == CONTROLLER and "source_address" in table and ext:  # ptdamp's own J1939 address
            sa = table["source_address"]
            if not isinstance(sa, int) or not 0 <= sa <= 0xFD:
                self._bad(name, "source_address", f"{sa!r}: must be a J1939 address 0-253")
            else:
                fid = (fid & ~0xFF) | sa
        protection = self._protection(name, table, m, fid, default="autosar_p2" if role.own else None)
        b = Binding(name, role, m, fid, ext, pgn if role.sender == RIG else None, protection)
        b.cycle_time, b.timeout = self._timing(name, table, m)
        if not role.own:
            by_name = {s.name: s for s in m.signals}
            for f in role.fields:
                spec = table.get(f.name)
                if spec is None:
                    if f.required:
                        self._bad(name, f.name, f"not mapped: name its signal ({f.name} = {{ signal = \"...\" }}) or "
                                                f"give it a constant value")
                    continue
                fm = self._field(name, f, spec, m, by_name, protection, done)
                if fm is not None:
                    b.fields[f.name] = fm
            b.constants = self._constants(name, table.get("constants", {}), by_name, b)
        return b if len(self.problems) == n_before else None

    def _direction(self, role: str, sender: str, m) -> None:
        senders = [s for s in (m.senders or []) if s != "Vector__XXX"]
        if not senders:
            return
        ours = self.node in senders
        if sender == RIG and ours:
            self._bad(role, "message", f"{m.name} is sent by {self.node} (ptdamp) in the DBC; an input must come "
                                       f"from another node")
        elif sender == CONTROLLER and not ours:
            self._bad(role, "message", f"{m.name} is sent by {', '.join(senders)} in the DBC, not by {self.node} "
                                       f"(ptdamp's node, [roles] node)")

    def _protection(self, role: str, table: dict, m, fid: int, default: str | None):
        name = table.get("protection", default)
        if name is None:
            self._bad(role, "protection", f"not given; one of {', '.join(prot.NAMES)}")
            return prot.NoProtection()
        if name not in prot.NAMES:
            self._bad(role, "protection", f"{name!r}: unknown protection; known: {', '.join(prot.NAMES)}")
            return prot.NoProtection()
        given = table.get("data_id")
        if name == "autosar_p2" and given is None and default == "autosar_p2":
            given = data_id(fid)  # ptdamp's own frames: as the shipped contract
        try:
            return prot.build(name, m, data_id=given, counter=table.get("counter"))
        except prot.ProtectionError as exc:
            self._bad(role, "protection", f"{name} on {m.name}: {exc}")
            return prot.NoProtection()

    def _timing(self, role: str, table: dict, m) -> tuple[float | None, float | None]:
        cycle = table.get("cycle_time", m.cycle_time / 1000.0 if m.cycle_time else None)
        if cycle is not None and (not isinstance(cycle, (int, float)) or not 1e-4 <= cycle <= 60):
            self._bad(role, "cycle_time", f"{cycle!r}: allowed range [0.0001, 60] s")
            return None, None
        timeout = table.get("timeout", receive_timeout(cycle) if cycle else None)
        if timeout is not None:
            if not isinstance(timeout, (int, float)) or not 0 < timeout <= 60:
                self._bad(role, "timeout", f"{timeout!r}: allowed range (0, 60] s")
            elif cycle and timeout < 2 * cycle:
                self._bad(role, "timeout", f"{timeout!r} s: must be at least two cycle times (2 x {cycle:g} s), or "
                                           f"one late frame reads as a dead sender")
        return cycle, timeout

    # --- fields --------------------------------------------------------------------------
    def _field(self, role: str, f, spec, m, by_name, protection, done) -> FieldMap | None:
        if isinstance(spec, str):
            spec = {"signal": spec}
        if not isinstance(spec, dict):
            self._bad(role, f.name, f"{spec!r}: must be a signal's name or a table {{ signal = ..., scale = ... }}")
            return None
        for k in spec:
            if k not in FIELD_KEYS:
                self._bad(role, f"{f.name}.{k}", f"unknown key; known: {', '.join(FIELD_KEYS)}")
                return None
        if "value" in spec:
            v = spec["value"]
            if ROLES[role].sender == CONTROLLER:
                self._bad(role, f.name, "an output's field is computed by ptdamp; a constant signal goes in constants")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                self._bad(role, f"{f.name}.value", f"{v!r}: must be a number")
            else:
                return FieldMap(f.name, value=float(v), integer=f.integer)
            return None
        if "signal" not in spec:
            self._bad(role, f.name, "needs signal = \"...\" (or value = ... for a field the rig does not send)")
            return None
        source = None
        if "message" in spec or "pgn" in spec:  # another message's latest value
            if ROLES[role].sender == CONTROLLER:
                self._bad(role, f.name, "an output's field goes in the role's own message")
                return None
            found = self._message(role, f"{f.name}.message", spec)
            if found is None:
                return None
            sm, sfid, sext, spgn = found
            if sm.name != m.name:
                self._direction(role, RIG, sm)
                source = f"{role}.{f.name}"
                cycle = sm.cycle_time / 1000.0 if sm.cycle_time else None
                done[source] = Binding(source, None, sm, sfid, sext, spgn, prot.NoProtection(), cycle_time=cycle,
                                       timeout=receive_timeout(cycle) if cycle else None)
                by_name = {s.name: s for s in sm.signals}
                m = sm
        sig = by_name.get(spec["signal"])
        if sig is None:
            self._bad(role, f.name, f"no signal {spec['signal']!r} in {m.name}")
            return None
        if sig.name in protection.signals:
            self._bad(role, f.name, f"{sig.name} is the {protection.name} protection's own signal")
            return None
        if why := unrepresentable(sig):
            self._bad(role, f.name, f"{m.name}.{sig.name}: {why}")
            return None
        scale, offset, values = spec.get("scale", 1.0), spec.get("offset", 0.0), spec.get("values")
        for k, v in (("scale", scale), ("offset", offset)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                self._bad(role, f"{f.name}.{k}", f"{v!r}: must be a finite number")
                return None
        if scale == 0:
            self._bad(role, f"{f.name}.scale", "0: no value could be carried")
            return None
        if values is not None:
            if not f.integer:
                self._bad(role, f"{f.name}.values", f"{f.name} is no enumeration ({f.unit or 'a number'})")
                return None
            if not isinstance(values, list) or not values or not all(isinstance(x, int) for x in values):
                self._bad(role, f"{f.name}.values", f"{values!r}: must list the raw value of each core value, from 0")
                return None
            bad = [x for x in values if not _fits(sig, x)]
            if bad:
                self._bad(role, f"{f.name}.values", f"{bad[0]} does not fit {m.name}.{sig.name} "
                                                    f"({sig.length} bits, [{sig.minimum}, {sig.maximum}])")
                return None
            values = tuple(values)
        fm = FieldMap(f.name, sig.name, float(scale), float(offset), values, source=source, integer=f.integer)
        if values is None and not _round_trips(sig, fm):
            self._bad(role, f.name, f"{m.name}.{sig.name} at scale {scale:g} does not carry a value back within "
                                    f"one bit")
            return None
        return fm

    def _constants(self, role: str, table, by_name, b: Binding) -> dict:
        if not isinstance(table, dict):
            self._bad(role, "constants", "must be a table of signal = value")
            return {}
        out = {}
        used = {fm.signal for fm in b.fields.values() if fm.source is None}
        for k, v in table.items():
            sig = by_name.get(k)
            if sig is None:
                self._bad(role, f"constants.{k}", f"no signal {k} in {b.message.name}")
            elif k in used or k in b.protection.signals:
                self._bad(role, f"constants.{k}", f"{k} already carries a field or the protection")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not _fits(sig, v):
                self._bad(role, f"constants.{k}", f"{v!r}: outside {b.message.name}.{k}'s range "
                                                  f"[{sig.minimum}, {sig.maximum}]")
            else:
                out[k] = v
        return out

    def _clashes(self, bindings: dict[str, Binding]) -> None:
        """Two roles may share a frame when each has its own signals; the same signal for two
        fields, or for a field and a constant, is a clash."""
        by_frame: dict[tuple[int, bool], list[Binding]] = {}
        for b in bindings.values():
            if b.role is not None:
                by_frame.setdefault((b.frame_id, b.extended), []).append(b)
        for group in by_frame.values():
            if len(group) < 2:
                continue
            if len({b.role.sender for b in group}) > 1:
                self._bad(group[1].name, "message", f"{group[1].message.name} is also {group[0].name}'s, in the "
                                                    f"other direction")
                continue
            if any(b.role.own for b in group):
                self._bad(group[1].name, "frame_id", f"{group[1].frame_id:#x} is also {group[0].name}'s")
                continue
            seen: dict[str, str] = {}
            for b in group:
                for sig, what in [*((fm.signal, f"{b.name}.{fm.name}") for fm in b.fields.values()
                                    if fm.signal and fm.source is None),
                                  *((s, f"{b.name}.constants.{s}") for s in b.constants)]:
                    if sig in seen:
                        self._bad(b.name, what.split(".", 1)[1], f"signal {sig} of {b.message.name} also carries "
                                                                 f"{seen[sig]}")
                    seen[sig] = what
            if len({type(b.protection) for b in group}) > 1:
                self._bad(group[1].name, "protection", f"{group[1].message.name} is also {group[0].name}'s, "
                                                       f"with another protection")


def _fits(sig, v: float) -> bool:
    lo = sig.minimum if sig.minimum is not None else -math.inf
    hi = sig.maximum if sig.maximum is not None else math.inf
    return lo <= v <= hi


def _round_trips(sig, fm: FieldMap) -> bool:
    """A value at each end of the signal's range and in its middle comes back within one bit
    through the field's conversion and the signal's own."""
    if sig.minimum is None or sig.maximum is None:
        return True
    step = abs(sig.scale * fm.scale) * (1 + 1e-9)
    for raw in (sig.minimum, (sig.minimum + sig.maximum) / 2, sig.maximum):
        core = fm.to_core(raw)
        try:
            carried = sig.raw_to_scaled(sig.scaled_to_raw(fm.to_signal(core)), decode_choices=False)
        except (OverflowError, ValueError):  # a scale so large the value is no longer a number
            return False
        if not abs(fm.to_core(carried) - core) <= step + 1e-12:
            return False
    return True

"""TOML configuration -> validated, typed settings.

One file describes a whole set-up: the nominal plant the controller is designed on, the
controller and its limits, the rig models the simulator plays, the scenario, the bus and the
service. Every section is a dataclass; every number has an allowed range; a bad value is
reported as `file: [section] field = value: reason` so a rig engineer can act on it.
Sections left out take their defaults, which are the values of docs/parameters.md.
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ptdamp.drivers import dbc
from ptdamp.drivers.interfaces import INTERFACES
from ptdamp.drivers.mapping import Mapping, MappingError

from .control import strategies
from .control.design import ControllerSettings
from .control.model import PlantParams


class ConfigError(ValueError):
    """A configuration problem, phrased for the person editing the file."""


@dataclass(frozen=True)
class EncoderSpec:
    rate: float = 1000.0  # Hz
    resolution: float = 1e-5  # m per count
    noise: float = 2e-6  # m rms


@dataclass(frozen=True)
class ActuatorSpec:
    latch_delay: float = 0.002  # s from the crank trigger to the latch instant
    latch_window: float = 0.005  # s after the trigger in which a command is still taken
    command_timeout: float = 0.2  # s without a latched command -> zero force
    # timing faults the simulator plays between the service and the engine (sim/actuator.py)
    faults: str = "none"


# the timing faults of [actuator] faults; the model that plays them is sim/actuator.py
ACTUATOR_FAULTS = ("none", "miss10", "miss30", "burst", "late30")


@dataclass(frozen=True)
class ScenarioSpec:
    force_before: float = -3.0  # N
    force_after: float = 3.0  # N
    t_step: float = 2.0  # s
    ramp: float = 0.1  # s, raised-cosine change
    duration: float = 6.0  # s
    case: int = 3  # fluctuation case (docs/parameters.md)
    seed: int = 0
    demand_rate: float = 100.0  # Hz of DriverDemand frames


@dataclass(frozen=True)
class BusSpec:
    interface: str = "udp_multicast"  # socketcan | udp_multicast | virtual
    channel: str = "239.74.163.2"
    port: int = 43113  # udp_multicast only: every bus on one port hears every group on it
    record: str = ""  # candump log (.log) of both directions, kept through a crash; empty: none
    dbc: str = ""  # empty: the DBC shipped in configs/; a relative path is the config file's folder's
    bitrate: int = 500000  # bit/s of can0, set by the kernel (docs/operation.md); check-config weighs ptdamp's load on it


@dataclass(frozen=True)
class ServiceSpec:
    log_level: str = "INFO"
    status_every: int = 1  # periods between ControllerStatus frames
    # A rig PC gives its controller real time (docs/operation.md, "Real-time settings"): in issue
    # 10's load test on a 2-core VM the service at its default priority missed 78 of 151 updates,
    # at SCHED_FIFO 40 it missed 3. Each habit is reported at start as granted or not; where it is
    # refused the service runs anyway.
    realtime_priority: int = 40  # SCHED_FIFO priority; 0: do not ask
    cpu: int = -2  # CPU to pin the loop to; -2: the last one it may run on; -1: do not pin
    lock_memory: bool = True
    freeze_gc: bool = True
    # the answer path run dry before each wait (Daemon.rehearse), so that a trigger finds it in
    # the CPU's caches (docs/operation.md, "A warm answer path")
    warm_answer: bool = True


@dataclass(frozen=True)
class Config:
    path: str = "<defaults>"
    plant: PlantParams = field(default_factory=PlantParams)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    encoder: EncoderSpec = field(default_factory=EncoderSpec)
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)
    scenario: ScenarioSpec = field(default_factory=ScenarioSpec)
    bus: BusSpec = field(default_factory=BusSpec)
    service: ServiceSpec = field(default_factory=ServiceSpec)
    # [roles.*]: the rig's DBC mapped onto the service's roles (drivers/mapping.py); empty: the
    # shipped contract. Kept as the file has it; the mapping is built from it with the DBC
    roles: dict = field(default_factory=dict, compare=True, hash=False)

    def mapping(self) -> Mapping:
        """The bus mapping of this configuration (ConfigError naming each problem)."""
        return mapping_of(self.path, self.roles, self.bus)


_NOISE = {"body_force": (0.0, 1e6, "N^2 s"), "engine_force": (1e-9, 1e6, "N^2 s"), "encoder": (1e-16, 1e-2, "m^2")}
# (section, field) -> (low, high, unit) or a tuple of allowed strings. Ranges are closed.
RULES: dict[str, dict[str, tuple]] = {
    "plant": {
        "M_B": (1e-3, 1e4, "kg"), "m_G": (1e-4, 1e3, "kg"), "M_E": (1e-3, 1e4, "kg"),
        "K_B": (1e-3, 1e8, "N/m"), "K_D": (1e-3, 1e8, "N/m"), "K_G": (1e-3, 1e9, "N/m"),
        "C_B": (0.0, 1e6, "N s/m"), "C_D": (0.0, 1e6, "N s/m"), "C_G": (0.0, 1e6, "N s/m"),
        "C_E": (0.0, 1e6, "N s/m"), "delta": (0.0, 0.1, "m"),
    },
    "controller": {
        "period": (0.002, 0.2, "s"), "predict_step": (1e-4, 0.01, "s"),
        "strategy": strategies.NAMES, "v_max": (1e-4, 10.0, "m/s"),
        "reference_frequency": (0.05, 20.0, "Hz"),
    },
    "weights": {"q_xb": (0.0, 1e14, ""), "q_vb": (0.0, 1e14, ""), "r_u": (1e-9, 1e9, "")},
    "timing_aware": {"hold_min": (0.002, 0.5, "s"), "hold_max": (0.002, 0.5, "s"), "grid": (2, 1000, "hold lengths"),
                     "event_angle": (1.0, 720.0, "deg"), "trust": (0.0, 1.0, "")},
    "excite": {"duration": (1.0, 3600.0, "s"), "settle": (0.0, 60.0, "s"), "level_min": (0.0, 1e4, "N"),
               "level_max": (1e-3, 1e4, "N"), "plateau_min": (0.05, 60.0, "s"), "plateau_max": (0.05, 60.0, "s"),
               "ramp_min": (0.005, 10.0, "s"), "ramp_max": (0.005, 10.0, "s"), "share": (0.0, 0.9, ""),
               "f_low": (0.1, 500.0, "Hz"), "f_high": (0.1, 500.0, "Hz"), "fade": (0.01, 60.0, "s"),
               "envelope": (1e-4, 10.0, "m"), "seed": (0, 2**32 - 1, "")},
    "noise": _NOISE,  # the H2 design's
    "estimator": _NOISE,  # the predictor's Kalman filter's
    "limits": {
        "u_min": (-1e4, 0.0, "N"), "u_max": (0.0, 1e4, "N"), "slew": (1e-3, 1e4, "N per update"),
        "encoder_timeout": (0.002, 5.0, "s"), "demand_timeout": (0.01, 10.0, "s"),
        "demand_ramp": (1e-3, 1e5, "N/s"),
    },
    "encoder": {"rate": (10.0, 10000.0, "Hz"), "resolution": (0.0, 1e-2, "m"), "noise": (0.0, 1e-2, "m")},
    "actuator": {"latch_delay": (0.0, 0.02, "s"), "latch_window": (1e-4, 0.05, "s"),
                 "command_timeout": (0.01, 10.0, "s"), "faults": ACTUATOR_FAULTS},
    "supervisor": {"enabled": None, "window": (2, 1000, "updates"), "miss_trip": (0.0, 1.0, ""),
                   "miss_clear": (0.0, 1.0, ""), "latency_trip": (0.01, 1.0, "of the latch window"),
                   "loss_trip": (1, 100000, "frames"), "loss_span": (0.01, 60.0, "s"),
                   "envelope": (1e-5, 1.0, "m"), "limited_for": (0.0, 60.0, "s"),
                   "recover_after": (0.0, 60.0, "s"), "gentle_gain": (0.0, 1.0, ""),
                   "held_trip": (0.001, 60.0, "s"), "held_clear": (1, 1000, "updates"),
                   "authority": (0.01, 1e4, "N")},
    "scenario": {
        "force_before": (-1e3, 1e3, "N"), "force_after": (-1e3, 1e3, "N"), "t_step": (0.0, 3600.0, "s"),
        "ramp": (0.0, 10.0, "s"), "duration": (0.1, 3600.0, "s"), "case": (1, 7, ""),
        "seed": (0, 2**32 - 1, ""), "demand_rate": (1.0, 1000.0, "Hz"),
    },
    "bus": {"interface": INTERFACES, "channel": None, "port": (1024, 65535, ""),
            "record": None, "dbc": None, "bitrate": (10000, 1000000, "bit/s")},
    "service": {"log_level": ("DEBUG", "INFO", "WARNING", "ERROR"), "status_every": (1, 1000, "periods"),
                "realtime_priority": (0, 99, ""), "cpu": (-2, 1023, ""), "lock_memory": None,
                "freeze_gc": None, "warm_answer": None},
}


def _field_value(where: str, name: str, value: Any, default: Any, rule) -> Any:
    kind = type(default)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} {name} = {value!r}: must be true or false")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} {name} = {value!r}: must be a string")
        if rule is not None and value not in rule:
            raise ConfigError(f"{where} {name} = {value!r}: must be one of {', '.join(rule)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not isinstance(value, int)):
        raise ConfigError(f"{where} {name} = {value!r}: must be {'an integer' if kind is int else 'a number'}")
    if not math.isfinite(value):
        raise ConfigError(f"{where} {name} = {value!r}: must be finite")
    lo, hi, unit = rule
    if not lo <= value <= hi:
        raise ConfigError(f"{where} {name} = {value!r}: allowed range [{lo:g}, {hi:g}]{' ' + unit if unit else ''}")
    return kind(value)


def _section(path: str, name: str, table: Any, default):
    where = f"{path}: [{name}]"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: must be a table")
    known = {f.name for f in fields(default)} & set(RULES[name])
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"{where} {unknown[0]}: unknown field; known: {', '.join(sorted(known))}")
    values = {k: _field_value(where, k, v, getattr(default, k), RULES[name][k]) for k, v in table.items()}
    return replace(default, **values)


def _cross_checks(cfg: Config) -> None:
    c, lim, act = cfg.controller, cfg.controller.limits, cfg.actuator
    p = cfg.path
    if c.predict_step > c.period:
        raise ConfigError(f"{p}: [controller] predict_step = {c.predict_step!r}: must not exceed period = {c.period!r}")
    if c.timing.hold_min >= c.timing.hold_max:
        raise ConfigError(f"{p}: [timing_aware] hold_min = {c.timing.hold_min!r}: must be below hold_max = "
                          f"{c.timing.hold_max!r}")
    if lim.u_min >= lim.u_max:
        raise ConfigError(f"{p}: [limits] u_min = {lim.u_min!r}: must be below u_max = {lim.u_max!r}")
    if act.latch_delay >= act.latch_window:
        raise ConfigError(f"{p}: [actuator] latch_delay = {act.latch_delay!r}: must be below latch_window = "
                          f"{act.latch_window!r}, or no command could ever be latched")
    if c.strategy == "excite":  # its defaults need room a tighter [limits] may not give
        _excite_checks(p, c.excite, lim)
    sup = c.supervisor
    if sup.miss_clear > sup.miss_trip:
        raise ConfigError(f"{p}: [supervisor] miss_clear = {sup.miss_clear!r}: must not exceed miss_trip = "
                          f"{sup.miss_trip!r}, or the timing rule could never clear")
    if lim.encoder_timeout * cfg.encoder.rate < 2:
        raise ConfigError(f"{p}: [limits] encoder_timeout = {lim.encoder_timeout!r}: must span at least two "
                          f"encoder samples at [encoder] rate = {cfg.encoder.rate!r}")


def _excite_checks(p: str, x, lim) -> None:
    """The excitation is safe by construction: its peak fits inside [limits] around a zero demand,
    each range is a range, and a plateau outlasts its ramps."""
    for lo, hi in (("level_min", "level_max"), ("plateau_min", "plateau_max"), ("ramp_min", "ramp_max"),
                   ("f_low", "f_high")):
        if getattr(x, lo) > getattr(x, hi):
            raise ConfigError(f"{p}: [excite] {lo} = {getattr(x, lo)!r}: must not exceed {hi} = {getattr(x, hi)!r}")
    room = min(-lim.u_min, lim.u_max)
    if x.peak() > room:
        raise ConfigError(f"{p}: [excite] level_max = {x.level_max!r}: with share = {x.share!r} its peak "
                          f"{x.peak():g} N exceeds the [limits] ({lim.u_min:g} .. {lim.u_max:g} N); at most "
                          f"{room / (1 + x.share):g} N")
    if x.ramp_max >= x.plateau_min:
        raise ConfigError(f"{p}: [excite] ramp_max = {x.ramp_max!r}: must be below plateau_min = {x.plateau_min!r}")
    if 2 * x.fade + x.plateau_min > x.duration:
        raise ConfigError(f"{p}: [excite] duration = {x.duration!r}: must hold the fades in and out "
                          f"(2 x {x.fade!r} s) and one plateau ({x.plateau_min!r} s)")


# section -> where its settings sit in a Config: an attribute, or one inside `controller`. The
# file's sections, their order in a written file, and how a file is read are all this table.
SECTIONS: dict[str, tuple[str, ...]] = {
    "plant": ("plant",), "controller": ("controller",), "weights": ("controller", "weights"),
    "noise": ("controller", "noise"), "estimator": ("controller", "estimator"), "limits": ("controller", "limits"),
    "supervisor": ("controller", "supervisor"),
    # a strategy's own section (strategies.py) holds its settings in the controller's
    **{spec.section: ("controller", spec.settings_field) for spec in strategies.STRATEGIES.values() if spec.section},
    "encoder": ("encoder",), "actuator": ("actuator",), "scenario": ("scenario",), "bus": ("bus",),
    "service": ("service",),
}
assert SECTIONS.keys() == RULES.keys(), "every section has its rules, and every rule its section"


def _get(cfg: Config, where: tuple[str, ...]):
    obj = cfg
    for name in where:
        obj = getattr(obj, name)
    return obj


# [limits] field -> the role whose silence it times: unless the file sets it, each is the role's
# receive timeout, from its message's cycle time in the DBC (dbc.receive_timeout; docs/bus.md)
RECEIVE_TIMEOUTS = {"encoder_timeout": "body_position", "demand_timeout": "driver_demand"}


def mapping_of(path: str, roles: dict, bus: BusSpec) -> Mapping:
    where = f"{path}: [bus] dbc = {bus.dbc or str(dbc.default_dbc())!r}"
    try:
        return Mapping.load(roles, bus.dbc or None, path)
    except dbc.DbcError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except MappingError as exc:  # the roles' lines name the file; the contract's name the DBC
        raise ConfigError(str(exc) if roles else f"{where}: {'; '.join(exc.problems)}") from None


def _derived_timeouts(path: str, data: dict, bus: BusSpec, roles: dict) -> dict[str, float]:
    given = data.get("limits", {})
    missing = [f for f in RECEIVE_TIMEOUTS if f not in given]
    if roles:  # built here, so a bad mapping is refused with the file
        mapping = mapping_of(path, roles, bus)
        return {f: b.timeout for f in missing if (b := mapping.role(RECEIVE_TIMEOUTS[f])) and b.timeout}
    if not missing:
        return {}
    contract = {"body_position": "BodyEncoder", "driver_demand": "DriverDemand"}
    try:
        cycles = dbc.cycle_times(bus.dbc or None)
    except dbc.DbcError as exc:
        raise ConfigError(f"{path}: [bus] dbc = {bus.dbc or str(dbc.default_dbc())!r}: {exc}") from None
    return {f: dbc.receive_timeout(cycles[m]) for f in missing if (m := contract[RECEIVE_TIMEOUTS[f]]) in cycles}


def _roles(path: str, data: dict) -> dict:
    roles = data.get("roles", {})
    if not isinstance(roles, dict):
        raise ConfigError(f"{path}: [roles]: must be a table of roles ([roles.body_position], ...)")
    return roles


def _resolved_dbc(path: str, bus: BusSpec) -> BusSpec:
    """A relative `[bus] dbc` is the config file's folder's, as a rig engineer keeps a rig's DBC
    beside its configuration; the Config holds it absolute, so a copy written elsewhere (a
    service process's) names the same file."""
    if not bus.dbc or Path(bus.dbc).is_absolute() or path.startswith("<"):
        return bus
    return replace(bus, dbc=str((Path(path).resolve().parent / bus.dbc)))


def from_dict(data: dict, path: str = "<dict>") -> Config:
    unknown = sorted(set(data) - set(SECTIONS) - {"roles"})
    if unknown:
        raise ConfigError(f"{path}: [{unknown[0]}]: unknown section; known: {', '.join(sorted(SECTIONS))}")
    base = Config(path=path)
    read = {name: _section(path, name, data[name], _get(base, where)) if name in data else _get(base, where)
            for name, where in SECTIONS.items()}
    inner = {where[1]: read[name] for name, where in SECTIONS.items() if len(where) == 2}
    top = {where[0]: read[name] for name, where in SECTIONS.items() if len(where) == 1}
    top["bus"] = _resolved_dbc(path, top["bus"])
    roles = _roles(path, data)
    inner["limits"] = replace(inner["limits"], **_derived_timeouts(path, data, top["bus"], roles))
    # the supervisor judges answers against the actuator's latch window, [actuator] latch_window
    inner["supervisor"] = replace(inner["supervisor"], latch_window=top["actuator"].latch_window)
    top["controller"] = replace(top["controller"], **inner)
    cfg = Config(path=path, **top, roles=roles)
    _cross_checks(cfg)
    return cfg


def sections(cfg: Config) -> dict[str, object]:
    """The file's sections and the settings each one holds."""
    return {name: _get(cfg, where) for name, where in SECTIONS.items()}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def as_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """Every field of every section; from_dict(as_dict(cfg)) gives `cfg` back."""
    out = {name: {k: getattr(section, k) for k in RULES[name]} for name, section in sections(cfg).items()}
    return {**out, "roles": cfg.roles} if cfg.roles else out


def to_toml(cfg: Config, header: str = "", known: dict[str, list[str]] | None = None) -> str:
    """A complete configuration file for `cfg`; load(to_toml(cfg)) gives `cfg` back. `known`:
    only these fields of each section (RULES of an older ptdamp, which refuses a field it does
    not know: bench/_baseline.py)."""
    out = [f"# written by ptdamp from {cfg.path}"] + [f"# {line}" for line in header.splitlines()]
    for name, table in as_dict(cfg).items():
        if known is not None and name != "roles":
            table = {k: v for k, v in table.items() if k in known.get(name, ())}
        if name == "roles":  # a table of role tables, and the node's name
            out.append("\n[roles]")
            out += [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
            for role, spec in ((k, v) for k, v in table.items() if isinstance(v, dict)):
                out.append(f"\n[roles.{role}]")
                out += [f"{k} = {_toml_value(v)}" for k, v in spec.items()]
            continue
        out.append(f"\n[{name}]")
        out += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(out) + "\n"


def load(path: str | Path) -> Config:
    path = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return from_dict(data, path)

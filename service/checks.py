"""Everything `ptdamp run` depends on, checked before the bus is opened.

One code path: `ptdamp check-config` (the unit's ExecStartPre), `ptdamp run` at start-up and the
SIGHUP reload all call `check`, so a file one of them passes the others pass too, and a file
that `check-config` passes is a service that starts. Each failing check is one line naming the
file, the field and the reason; every failing check is reported, not just the first.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

from ptdamp.drivers import open_bus, record
from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, Codec
from ptdamp.drivers.dbc import DbcError, default_dbc

from .config import Config, ConfigError, load
from .control.design import ControllerDesign, DesignError


class CheckFailed(ConfigError):
    """One or more checks failed; `problems` has one line each (str() joins them)."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


@dataclass(frozen=True)
class Checked:
    """A configuration with everything built from it that can fail: what `run` starts with."""

    cfg: Config
    codec: Codec
    design: ControllerDesign
    warnings: tuple[str, ...] = ()


def check(path: str) -> Checked:
    cfg = load(path)  # the file's own rules: one line, and nothing else can be checked without it
    problems: list[str] = []
    where = f"{cfg.path}: [bus]"
    codec = None
    try:
        codec = Codec(CONTROLLER_RX, CONTROLLER_TX, dbc=cfg.bus.dbc or None)
    except DbcError as exc:
        problems.append(f"{where} dbc = {cfg.bus.dbc or str(default_dbc())!r}: {exc}")
    if codec is not None:
        problems += limits_against_dbc(cfg, codec)
    errors, notes = open_bus.interface_problems(cfg.bus.interface, cfg.bus.channel)
    problems += [f"{where} {e}" for e in errors]
    if cfg.bus.record and (why := record.record_problem(cfg.bus.record)):
        problems.append(f"{where} record = {cfg.bus.record!r}: {why}")
    design = None
    try:
        with warnings.catch_warnings():  # a design that does not solve warns on its way to the error
            warnings.simplefilter("ignore", RuntimeWarning)
            design = ControllerDesign.solve(cfg.plant, cfg.controller)
    except DesignError as exc:
        problems.append(f"{cfg.path}: {exc}")
    if problems:
        raise CheckFailed(problems)
    return Checked(cfg, codec, design, tuple(f"{where} {w}" for w in notes))


def limits_against_dbc(cfg: Config, codec: Codec) -> list[str]:
    """The command limits must fit the TorqueCommand signal, or a command could not be sent."""
    lo, hi = codec.signal_range("TorqueCommand", "Torque")
    lim = cfg.controller.limits
    return [f"{cfg.path}: [limits] {name} = {value!r}: outside the DBC's TorqueCommand.Torque range "
            f"[{lo:g}, {hi:g}] N" for name, value in (("u_min", lim.u_min), ("u_max", lim.u_max))
            if not lo <= value <= hi]

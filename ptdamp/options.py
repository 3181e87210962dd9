"""Options that several `ptdamp` commands share, defined once (as python-can's can/cli.py
defines its bus options), so `--config` means the same file and default everywhere and
`--workers`/`--scheduler` pick an executor the same way for the study and the tuner."""
from __future__ import annotations

import argparse

from . import configs

DEFAULT_CONFIG = str(configs.path("rig.toml"))


def add_config(parser: argparse.ArgumentParser, required: bool = False, help: str | None = None) -> None:
    parser.add_argument("--config", required=required, default=None if required else DEFAULT_CONFIG,
                        help=help or f"configuration file (default: the shipped {DEFAULT_CONFIG})")


def add_executor(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, help="local processes (default: all cores)")
    parser.add_argument("--scheduler", help="run on a Dask cluster at this address (pip install 'ptdamp[dask]')")


def csv(kind):
    """A comma-separated list option of `kind` values."""
    return lambda text: [kind(x) for x in text.split(",") if x]


def check_choices(command: str, *checks) -> None:
    """(option, allowed, given) triples: the first unknown value ends the command, naming it."""
    for option, allowed, given in checks:
        bad = [g for g in given if g not in allowed]
        if bad:
            raise SystemExit(f"ptdamp {command}: {option}: unknown {bad}; allowed: {', '.join(map(str, allowed))}")

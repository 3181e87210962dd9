"""`ptdamp`: one command composed of two groups. The rig-PC commands (`run`, `check-config`,
`design`) live with the service, the lab commands (`sim`, `demo`, `study`, `tune`, `report`)
with the simulator. Each group only declares its arguments here; a command imports what it
needs when it runs, so `ptdamp run` carries no simulator, study or plotting code.
"""
from __future__ import annotations

import argparse
import shlex
import sys

from .service import cli as service_cli
from .service.config import ConfigError
from .sim import cli as sim_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ptdamp", description="active powertrain-vibration damping: the "
                                     "controller service and its virtual rig")
    sub = parser.add_subparsers(dest="command", required=True)
    service_cli.register(sub)
    sim_cli.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    args.command_line = "ptdamp " + shlex.join(argv)  # what made a result, as a document records it
    try:
        return args.func(args)
    except ConfigError as exc:  # a problem of the input: a line each, never a traceback
        for line in str(exc).splitlines():
            print(f"ptdamp: {line}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

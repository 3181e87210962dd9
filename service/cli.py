"""The rig-PC commands of `ptdamp`: `run`, `check-config`, `design`, `export` and `monitor`.

They need the service alone; the lab commands live in sim/cli.py and both are composed into
one `ptdamp` in ptdamp/cli.py. Each command imports what it needs when it runs.
"""
from __future__ import annotations

import sys

from ptdamp.options import add_config

from .config import ConfigError, load


def cmd_check_config(args) -> int:
    """Everything `run` checks before it opens the bus (checks.py); exit 1 with a line per problem."""
    from . import checks, realtime

    realtime.leave_inherited()  # the check solves the design too (realtime.leave_inherited)
    checked = checks.check(args.file)
    for warning in checked.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    cfg = checked.cfg
    print(f"{cfg.path}: ok (strategy {cfg.controller.strategy}, period {cfg.controller.period * 1e3:g} ms, "
          f"bus {cfg.bus.interface}:{cfg.bus.channel})")
    return 0


def cmd_run(args) -> int:
    """Exit 1 with one line per problem for a bad file, DBC or design; a bus that is not there
    yet is no reason to stop (the port waits for it, READY comes with the first valid frames)."""
    import logging

    from ptdamp.drivers.bus import BusPort

    from . import checks, realtime
    from .daemon import Daemon

    logging.basicConfig(stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s", level=logging.INFO)
    log = logging.getLogger("ptdamp.daemon")
    inherited = realtime.leave_inherited()
    if inherited:
        log.info("real-time: started under %s: start-up runs at SCHED_OTHER until the loop's own priority",
                 inherited.name())
    try:
        checked = checks.check(args.config)
    except ConfigError as exc:
        for line in str(exc).splitlines():
            log.error("%s", line)
        return 1
    for warning in checked.warnings:
        log.warning("%s", warning)
    b, codec = checked.cfg.bus, checked.codec
    port = BusPort(b.interface, b.channel, codec.filters(), b.port, b.record, tx_ids=codec.tx_ids())
    return Daemon(checked, port, inherited=inherited).run()


def cmd_design(args) -> int:
    from . import design_report

    rep = design_report.report(load(args.config))
    print(design_report.dumps(rep) if args.json else design_report.text(rep))
    return 0


def cmd_export(args) -> int:
    """A finished record in another format: the live record is a candump log (drivers/record.py)."""
    from pathlib import Path

    from ptdamp.drivers import record

    if why := record.export_problem(args.to):
        raise SystemExit(f"ptdamp export: --to {args.to}: {why}")
    if Path(args.to).resolve() == Path(args.log).resolve():
        raise SystemExit(f"ptdamp export: --to {args.to}: is the log itself; name another file")
    n = record.export(args.log, args.to)
    print(f"{args.log}: {n} frames written to {args.to}")
    return 0


def cmd_monitor(args) -> int:
    from .monitor import server

    return server.run(args.config, args.listen, args.rig_network, args.seconds, args.record_dir)


def register(sub) -> None:
    p = sub.add_parser("check-config", help="validate a configuration file")
    p.add_argument("file")
    p.set_defaults(func=cmd_check_config)

    p = sub.add_parser("run", help="the controller service (the daemon systemd runs)")
    add_config(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("design", help="print the SDC gains and poles at the configured period")
    add_config(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("export", help="a bus log in another format: .blf, .asc, .mf4 (ptdamp[mf4]), ...")
    p.add_argument("log", help="any log python-can reads, e.g. the live record ([bus] record)")
    p.add_argument("--to", required=True, help="the file to write; its suffix is the format")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("monitor", help="watch a run live in a browser (its own process, read-only on the bus)")
    add_config(p)
    p.add_argument("--listen", default="127.0.0.1:8080", help="HOST:PORT of the page (default: 127.0.0.1:8080)")
    p.add_argument("--rig-network", action="store_true",
                   help="allow a --listen address other than loopback: the page has no login")
    p.add_argument("--seconds", type=float, default=20.0, help="the span the page scrolls (default: 20 s)")
    p.add_argument("--record-dir", default=".", help="where the record button writes its logs (default: here)")
    p.set_defaults(func=cmd_monitor)

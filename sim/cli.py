"""The lab commands of `ptdamp`: `sim`, `demo`, `study`, `tune`, `report`, `replay` and `identify`.

They play the rig, run the offline studies and draw the figures; none of them is needed on a
rig PC. The rig-PC commands live in service/cli.py; ptdamp/cli.py composes both into one
`ptdamp`. Each command imports what it needs when it runs.
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from ptdamp.options import add_config, add_executor, check_choices, csv
from ptdamp.service.config import load


def cmd_study(args) -> int:
    from . import executors, figures, results_doc, study
    from .actuator import FAULTS
    from .closed_loop import METHODS
    from .oracle import ORACLE
    from .timing import CASES

    cfg = load(args.config)
    if args.quick:
        cases, seeds, periods, plants = args.cases or list(CASES), args.seeds or 2, args.periods or [30.0], \
            args.plants or ["nominal"]
    else:
        cases, seeds, periods, plants = args.cases or list(CASES), args.seeds or 8, args.periods or [30.0, 40.0], \
            args.plants or list(study.PLANTS)
    methods = args.strategies or [m for m in METHODS if m != ORACLE]  # the oracle answers one question, asked by name
    faults = args.faults or ["none"]
    check_choices("study", ("--plants", study.PLANTS, plants), ("--strategies", METHODS, methods),
                   ("--cases", CASES, cases), ("--faults", FAULTS, faults))
    doc = Path(args.results_doc) if args.results_doc else results_doc.DOC
    if args.results_block:
        try:
            results_doc.check(args.results_block, doc)
        except results_doc.NoBlock as e:
            raise SystemExit(f"ptdamp study: --results-block: {e}") from None
    variants = {}
    for path in args.tuned or []:  # each tuned file runs its own strategy beside the hand-tuned one
        tuned = load(path)
        label = f"{tuned.controller.strategy}@tuned"
        if label in variants:
            raise SystemExit(f"ptdamp study: --tuned: two files tune {tuned.controller.strategy}")
        variants[label] = tuned
    run_specs = study.specs(cases, seeds, [p / 1e3 for p in periods], plants, methods + list(variants),
                            first_seed=args.first_seed, faults=faults, unsupervised=args.unsupervised)
    seed_range = f"seeds {args.first_seed}-{args.first_seed + seeds - 1}"
    print(f"study: {len(run_specs)} runs ({len(methods) + len(variants)} methods, cases {cases}, {seed_range}, "
          f"periods {periods} ms, plants {plants}, timing faults {faults}"
          f"{', with and without the supervisor' if args.unsupervised else ''})", flush=True)
    with executors.executor(args.scheduler, args.workers) as pool:
        rows = study.run_study(cfg, run_specs, pool, variants=variants)
    out = Path(args.out)
    js, md = study.write(rows, out)
    print(f"wrote {js} and {md}")
    if args.results_block:
        results_doc.refresh(args.results_block, study.headline(rows), args.command_line, doc)
        print(f"wrote the block {args.results_block!r} of {doc}")
    if not args.no_figures:
        spec_case, spec_seed, period = cfg.scenario.case, cfg.scenario.seed, periods[0] / 1e3
        runs = {m: study.run_one(cfg, study.RunSpec(m, spec_case, spec_seed, period, "nominal"), record=True)
                for m in methods}
        series = [figures.Series.from_run(m, r) for m, r in runs.items()]
        tag = f"case {spec_case}, seed {spec_seed}, h = {period * 1e3:g} ms"
        paths = [figures.response(series, out / "response.png", f"tip-in, {tag}"),
                 figures.compensation_map(out / "compensation_map.png")]
        if "six_rule" in runs:
            s6 = figures.Series.from_run("six_rule", runs["six_rule"])
            paths.append(figures.rule_weights(s6, out / "rule_weights.png", f"six_rule degrees of match, {tag}"))
        for m in ("six_rule", "timing_aware"):
            if m in runs:
                paths.append(figures.commands(figures.Series.from_run(m, runs[m]), out / f"commands_{m}.png",
                                              f"{m} commands, {tag}"))
        if "timing_aware" in runs:
            paths.append(figures.hold_prediction("timing_aware", runs["timing_aware"].commands,
                                                 out / "hold_prediction.png", f"hold prediction, {tag}"))
        print("figures: " + ", ".join(str(p) for p in paths))
    sections = md.read_text().split("\n## ")
    print("\n## " + "\n## ".join(sections[1:3]))  # the overview and the first group
    return 0


def cmd_tune(args) -> int:
    from . import executors, study, tune
    from .actuator import FAULTS
    from .timing import CASES

    from ptdamp.service.config import to_toml

    cfg = load(args.config)
    strategy = args.strategy or cfg.controller.strategy
    check_choices("tune", ("--strategy", tune.TUNABLE, [strategy]))
    knobs = tuple(args.knobs or tune.knobs_for(strategy))
    plants = tuple(args.plants or study.PLANTS)
    cases = tuple(args.cases or CASES)
    faults = tuple(args.faults or ("none",))
    check_choices("tune", ("--knobs", tune.KNOBS, knobs), ("--plants", study.PLANTS, plants),
                  ("--cases", CASES, cases), ("--faults", FAULTS, faults))
    period = (args.period or cfg.controller.period * 1e3) / 1e3
    job = tune.TuneJob(strategy, knobs, cases, args.seeds, plants, period, args.maxfev, args.validate_seeds, faults)
    cells = len(cases) * len(plants) * len(faults)
    checked = 3 if job.faulted else 2  # hand-tuned, tuned, and open loop as the fault cells' bar
    print(f"tune {strategy} ({', '.join(knobs)}) from {cfg.path}: {cells * args.seeds} runs per "
          f"evaluation, at most {args.maxfev} evaluations, then {checked * cells * args.validate_seeds} "
          f"validation runs{' on ' + args.scheduler if args.scheduler else ''}", flush=True)
    with executors.executor(args.scheduler, args.workers) as pool:
        res = tune.tune(cfg, job, pool, log=lambda line: print(line, flush=True))  # progress of a long job, as it goes
    src = Path(args.config)
    tuned_path = src.with_name(f"{src.stem}.{strategy}.tuned.toml")
    table_path = src.with_name(f"{src.stem}.{strategy}.tune.md")
    text = tune.table(res)
    best = min(res.history, key=lambda e: e.objective)
    with_faults = f" --faults {','.join(faults)}" if job.faulted else ""
    header = (f"tuned by `ptdamp tune --config {src.name} --strategy {strategy}{with_faults}` ({res.wall:.0f} s, "
              f"{res.runs} runs): "
              + ", ".join(f"{k} = {v:.6g}" for k, v in best.values.items()) + f"\nsee {table_path.name}")
    tuned_path.write_text(to_toml(res.after, header))
    table_path.write_text(text)
    sim_s = res.runs * cfg.scenario.duration
    print(text)
    print(f"wrote {tuned_path} and {table_path}; {res.runs} runs in {res.wall:.0f} s wall: "
          f"{sim_s / res.wall:.1f} simulated s per s")
    return 0


def cmd_sim(args) -> int:
    from dataclasses import replace

    from . import study

    cfg = load(args.config)
    sc = replace(cfg.scenario, case=args.case or cfg.scenario.case,
                 seed=cfg.scenario.seed if args.seed is None else args.seed)
    cfg = replace(cfg, scenario=sc)
    if args.plant not in study.PLANTS:
        raise SystemExit(f"ptdamp sim: --plant: unknown {args.plant!r}; allowed: {', '.join(study.PLANTS)}")

    def stop(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)  # systemd stops the simulator unit this way
    try:
        return _sim_runs(args, cfg)
    except KeyboardInterrupt:
        return 0


def _sim_runs(args, cfg) -> int:
    from ptdamp.drivers.bus import BusPort
    from ptdamp.drivers.record import record_problem
    from .rig import VirtualRig

    record = args.record or cfg.bus.record
    if record and (why := record_problem(record)):
        print(f"ptdamp sim: record {record!r}: {why}", file=sys.stderr)
        return 1
    runs = 0
    while True:
        bus = BusPort(cfg.bus.interface, cfg.bus.channel, None, cfg.bus.port, record=record)
        if not bus.open():
            print(f"ptdamp sim: cannot open {cfg.bus.interface}:{cfg.bus.channel}: {bus.stats.last_error}",
                  file=sys.stderr)
            return 1
        try:
            report = VirtualRig.for_scenario(cfg, bus, args.plant).run()
        finally:
            bus.close()
        print(report.line(), flush=True)
        if args.json:
            Path(args.json).write_text(report.json())
        runs += 1
        if not args.repeat or (args.repeat > 0 and runs >= args.repeat):
            return 0
        time.sleep(args.pause)  # a break between test runs, as on the rig


def cmd_demo(args) -> int:
    import json

    from . import demo, report

    cfg = load(args.config)
    out = Path(args.out)
    print(f"demo: the controller service and the virtual rig as two processes on udp_multicast; "
          f"case {cfg.scenario.case}, seed {cfg.scenario.seed}, strategies {', '.join(args.strategies)}", flush=True)
    rows = demo.demo(cfg, args.strategies, args.plant, out)
    text = demo.table(rows, cfg, args.plant)
    (out / "demo.md").write_text(text + "\n")
    (out / "demo.json").write_text(json.dumps(rows, indent=1))
    paths = report.draw(rows[0]["log"], out, rows[0]["strategy"], cfg.actuator.latch_window, cfg.mapping())
    print()
    print(text)
    print(f"\nbus logs: {', '.join(r['log'] for r in rows)}")
    print("figures from the bus log: " + ", ".join(map(str, paths)))
    return 0


def cmd_report(args) -> int:
    from . import report

    cfg = load(args.config)
    window = cfg.actuator.latch_window  # the rig's; a log does not carry it
    paths = report.draw(args.log, Path(args.out), latch_window=window, mapping=cfg.mapping())
    log = report.read(args.log, window, cfg.mapping())
    print(f"{args.log}: {len(log.encoder)} encoder frames, {len(log.triggers)} triggers, "
          f"{len([c for c in log.commands if c[2] != 0])} commands, {len(log.missed)} missed updates")
    print("figures: " + ", ".join(map(str, paths)))
    return 0


def cmd_replay(args) -> int:
    from . import replay

    got = replay.replay(args.log, load(args.config))
    print(f"{args.log}: {got.line()}")
    for m in got.mismatches[:args.show]:
        print(f"  {m.line()}")
    if len(got.mismatches) > args.show:
        print(f"  ... and {len(got.mismatches) - args.show} more")
    return 0 if got.equal else 1


def cmd_identify(args) -> int:
    from dataclasses import fields

    from ptdamp.service.control.model import PlantParams

    from .identify import from_log, report
    from .identify.fit import FitSettings, IdentifyError

    check_choices("identify", ("--fit", [f.name for f in fields(PlantParams)], args.fit))
    cfg = load(args.config)
    out = Path(args.out)
    figure = Path(args.figure) if args.figure else out.with_suffix(".png")
    try:
        logs = [from_log.experiment(p, cfg) for p in args.logs]
        held_out = [from_log.experiment(p, cfg) for p in args.validate]
        result = report.run(logs, cfg, FitSettings(names=tuple(args.fit), starts=args.starts), held_out)
    except IdentifyError as exc:
        print(f"ptdamp identify: {exc}", file=sys.stderr)
        return 1
    report.write(result, cfg, out, figure)
    print("\n".join(result.lines()))
    print(f"configuration with the identified [plant]: {out}\nfigure: {figure}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("sim", help="the virtual rig (plant, encoder, engine, actuator, sequencer) on the bus")
    add_config(p)
    p.add_argument("--case", type=int, choices=range(1, 8), help="fluctuation case 1-7 (sim/timing.py)")
    p.add_argument("--seed", type=int)
    p.add_argument("--plant", default="nominal", help="the true plant: nominal or a robustness plant of the study")
    p.add_argument("--record", default="", help="candump log (.log) of the whole bus, kept through a crash; "
                                                   "ptdamp export makes .blf, .asc or .mf4 of it")
    p.add_argument("--json", default="", help="write the run's report as JSON here")
    p.add_argument("--repeat", type=int, default=None, nargs="?", const=-1,
                   help="run the scenario N times (no N: forever)")
    p.add_argument("--pause", type=float, default=1.0,
                   help="s between repeated runs; longer than the controller's RESUME_WITHIN (0.5 s), so each "
                        "run starts as a new test would, not as a body that jumped 40 mm")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("demo", help="service + virtual rig over udp_multicast, several strategies, vs offline")
    add_config(p)
    p.add_argument("--strategies", type=csv(str), default=["timing_aware", "six_rule", "none", "open_loop"])
    p.add_argument("--plant", default="nominal")
    p.add_argument("--out", default="out/demo")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("report", help="figures of a run from its bus log")
    p.add_argument("log")
    add_config(p, help="the rig's configuration: its [actuator] latch_window decides what counts as missed")
    p.add_argument("--out", default="out/report")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("replay", help="compute every command of a run again from the service's own bus log, "
                                      "and compare")
    p.add_argument("log", help="the service's log of the run ([bus] record)")
    add_config(p, help="the service's configuration for that run")
    p.add_argument("--show", type=int, default=10, help="differences to print")
    p.set_defaults(func=cmd_replay)

    from .identify import DEFAULT_FIT

    p = sub.add_parser("identify", help="fit the [plant] to bus logs of an excitation run (strategy = \"excite\")")
    p.add_argument("logs", nargs="+", help="bus logs of the rig (the service's [bus] record or the rig's)")
    add_config(p, help="the model the fit starts from: the service's configuration of the run")
    p.add_argument("--validate", action="append", default=[], metavar="LOG",
                   help="a held-out log, judged by the identified model and not fitted (repeatable)")
    p.add_argument("--fit", type=csv(str), default=list(DEFAULT_FIT),
                   help=f"the [plant] parameters to fit, the rest held (default: {','.join(DEFAULT_FIT)})")
    p.add_argument("--starts", type=int, default=3, help="starts of the first stage: the model and random points")
    p.add_argument("--out", required=True, help="the configuration to write, with the identified [plant]")
    p.add_argument("--figure", default="", help="the figure (default: --out with .png)")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("study", help="offline closed-loop study of the compensation methods")
    add_config(p)
    p.add_argument("--cases", type=csv(int), help="default all, 1-7: 1-4 are the paper's, 5-7 harsher")
    p.add_argument("--seeds", type=int,
                   help="seeds per case (noise, tick phase, and the random timing of cases 3-6); default 8, quick 2")
    p.add_argument("--first-seed", type=int, default=0,
                   help="the first seed (default 0); ptdamp tune trains on 0-2 and validates from 100")
    p.add_argument("--periods", type=csv(float), help="SDC periods in ms, e.g. 30,40")
    p.add_argument("--plants", type=csv(str), help="nominal,M_B+20%%,K_D-20%%,delta_x2,all_three")
    p.add_argument("--strategies", type=csv(str), help="methods to compare (default all but oracle_hold, sim/oracle.py)")
    p.add_argument("--out", default="out/study")
    p.add_argument("--quick", action="store_true", help="2 seeds, 30 ms, nominal plant")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--tuned", type=csv(str), help="tuned config files (ptdamp tune): each runs its strategy "
                                                    "as STRATEGY@tuned beside the hand-tuned one")
    p.add_argument("--faults", type=csv(str), help="actuator timing faults (sim/actuator.py): none,miss10,miss30,"
                                                     "burst,late30; default none")
    p.add_argument("--unsupervised", action="store_true",
                   help="run every method also without the supervisor, labelled METHOD unsupervised")
    p.add_argument("--results-block", metavar="NAME",
                   help="also write the overview and the timing faults' table into the block NAME of --results-doc")
    p.add_argument("--results-doc", help="default: docs/results.md of this checkout")
    add_executor(p)
    p.set_defaults(func=cmd_study)

    p = sub.add_parser("tune", help="fit v_max, the H2 weights and the strategy's parameters to the study")
    add_config(p, required=True, help="the tuned file is written beside it")
    p.add_argument("--strategy", help="default: the file's")
    p.add_argument("--knobs", type=csv(str), help="default: six_rule v_max,q_xb,q_vb; "
                                                   "timing_aware q_xb,q_vb,trust; others q_xb,q_vb")
    p.add_argument("--cases", type=csv(int), help="default all (1-7)")
    p.add_argument("--plants", type=csv(str), help="default all five")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per (case, plant)")
    p.add_argument("--validate-seeds", type=int, default=6, help="fresh seeds for the before/after table")
    p.add_argument("--period", type=float, help="SDC period in ms (default: the file's)")
    p.add_argument("--maxfev", type=int, default=30, help="objective evaluations at most")
    p.add_argument("--faults", type=csv(str), help="actuator timing faults to tune on as well (none,miss10,miss30,"
                                                     "burst,late30); default none. With faults, a cell above open "
                                                     "loop is penalised")
    add_executor(p)
    p.set_defaults(func=cmd_tune)

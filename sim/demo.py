"""`ptdamp demo`: the controller service and the virtual rig as two processes on a bus that
needs no hardware and no root (udp_multicast), run for the tip-in with several strategies on
the same case and seed, compared with the offline study's numbers for the same runs.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from dataclasses import replace
from pathlib import Path

from ptdamp.drivers.bus import BusPort
from ptdamp.service import realtime
from ptdamp.service.config import Config, to_toml
from ptdamp.service.control.model import PlantParams

from . import canary, study
from .rig import VirtualRig
from .rig_report import RigReport
from .service_process import ServiceProcess


# The rig stands in for hardware, which keeps real time: where the platform allows it, it runs
# under SCHED_FIFO, above any service priority a rig PC would give (configs/rig.toml [service]).
# Without it, a busy 2-core VM flagged most rig runs SPOILED, and a result from a run the rig
# could not time is not a result about the controller.
RIG_PRIORITY = 50
# the watch on the service's CPU (sim/canary.py): above the service, so its work cannot delay it
WATCH_PRIORITY = 45


def cpu_plan(service_cpu: int) -> tuple[int, set[int]] | None:
    """(the service's CPU, the rig's CPUs) where there are two or more, so each can be watched
    on its own; None on one CPU, where the rig's own stalls are the service's too."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return None
    mine = service_cpu if service_cpu in cpus else cpus[-1]
    return mine, set(cpus) - {mine}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def run_over_bus(cfg: Config, strategy: str, plant_name: str, record: Path | None, workdir: Path,
                 interface: str = "udp_multicast", channel: str | None = None,
                 service_record: Path | None = None, peer: str = "service",
                 kill_service_at: float | None = None, true_plant: PlantParams | None = None,
                 port: int | None = None, interpreter: list[str] | None = None,
                 written: Callable[[Config], str] = to_toml) -> RigReport:
    """One run: the service with `strategy`, the rig with the scenario's case and seed, on
    udp_multicast (a fresh port, so nothing else is heard, or `port`, where a monitor listens)
    or on a SocketCAN channel. `record`
    is the rig's log of the bus, `service_record` the service's own. With `peer="echo"` the
    bare echo (drivers/echo.py) answers in the service's place, at its priority and on its CPU:
    the floor under the service's round trip. `kill_service_at` (s into the rig's run): the
    service is killed then with SIGKILL, as a crash ends it, and the rig runs on unanswered;
    what the service's record kept is what a crash leaves (docs/operation.md). `true_plant` is
    the rig's plant where it is none of the study's; `interpreter` runs the service
    (ServiceProcess's, e.g. a bench's wrapper), from the file `written` makes of the run's
    configuration (an older tree's service: the fields it knows, bench/_baseline.py)."""
    bus_cfg = replace(cfg.bus, interface=interface, record=str(service_record or ""),
                      channel=channel or cfg.bus.channel, port=port or free_udp_port())
    plan = cpu_plan(cfg.service.cpu)
    service_cfg = replace(cfg.service, cpu=plan[0]) if plan else cfg.service
    cfg = replace(cfg, controller=replace(cfg.controller, strategy=strategy), bus=bus_cfg, service=service_cfg)
    answering = echo(cfg) if peer == "echo" else service_running(workdir, cfg, strategy, interpreter, written)
    with answering as answerer:
        bus = BusPort(bus_cfg.interface, bus_cfg.channel, None, bus_cfg.port, record=str(record) if record else "")
        if not bus.open():
            raise RuntimeError(f"cannot open the rig's bus: {bus.stats.last_error}")
        rig = VirtualRig.for_scenario(cfg, bus, plant_name, true_plant)
        killed = []
        crash = threading.Timer(kill_service_at, lambda: (killed.append(time.time()),
                                                          os.kill(answerer.pid, signal.SIGKILL))) \
            if kill_service_at is not None else None
        with (canary.watching(plan[0], WATCH_PRIORITY) if plan else nullcontext()) as watch, \
                (canary.pinned(plan[1]) if plan else nullcontext()), realtime.fifo(RIG_PRIORITY) as priority:
            if crash:
                crash.start()
            rig.run()
        if crash:
            crash.join()
        report = rig.report(watch)
        report.service_killed_at = killed[0] if killed else None
        report.priority = priority
        bus.close()
    if isinstance(answerer, ServiceProcess):  # stopped: its journal has the account of its answers
        report.service_late, report.service_misses = service_account(answerer.log_path.read_text())
    return report


def service_account(journal: str) -> tuple[str, list[str]]:
    """The service's count of its late answers, and its answers past the latch window, from its
    journal (service/daemon.py)."""
    late = next((line.split("late answers: ")[1].split("; frames received")[0]
                 for line in journal.splitlines() if "late answers: " in line), "")
    return late, [line[line.index("answer to event"):] for line in journal.splitlines()
                  if "past the latch window (" in line]


@contextmanager
def service_running(workdir: Path, cfg: Config, name: str, interpreter: list[str] | None = None,
                    written: Callable[[Config], str] = to_toml):
    service = ServiceProcess(workdir, written(cfg), name=name, interpreter=interpreter)
    try:
        service.wait_running()
        yield service
    finally:
        service.stop()


@contextmanager
def echo(cfg: Config):
    """The echo floor on the service's bus, under the scheduling the service would ask for."""
    bus = cfg.bus
    proc = subprocess.Popen([sys.executable, "-m", "ptdamp.drivers.echo", "--interface", bus.interface,
                             "--channel", bus.channel, "--port", str(bus.port), *(["--dbc", bus.dbc] if bus.dbc else [])],
                            stdout=subprocess.PIPE, text=True)
    try:
        svc = cfg.service
        if svc.cpu >= 0:
            os.sched_setaffinity(proc.pid, {svc.cpu})
        if svc.realtime_priority > 0:
            try:
                os.sched_setscheduler(proc.pid, os.SCHED_FIFO, os.sched_param(svc.realtime_priority))
            except OSError:
                pass  # where the service would not get it either
        if proc.stdout.readline().strip() != "echoing":
            raise RuntimeError("the echo did not start")
        yield proc
    finally:
        proc.terminate()
        proc.wait(10)


def offline(cfg: Config, strategy: str, plant_name: str, tick_phase: float = 0.0) -> float:
    """The same run offline: same case, seed, noise, plant, timing faults and the service's own
    tick phase."""
    sc = cfg.scenario
    spec = study.RunSpec(strategy, sc.case, sc.seed, cfg.controller.period, plant_name, fault=cfg.actuator.faults)
    return study.run_one(cfg, spec, phase=tick_phase).e2


def demo(cfg: Config, strategies: list[str], plant_name: str, out: Path) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for strategy in strategies:
            log = out / f"{strategy}.log"
            rep = run_over_bus(cfg, strategy, plant_name, log, Path(tmp))
            off = offline(cfg, strategy, plant_name, rep.controller_tick_phase)
            rows.append({"strategy": strategy, "bus_e2": rep.e2, "bus_e2_late": rep.e2_late, "offline_e2": off,
                         "tick_phase_ms": 1e3 * rep.controller_tick_phase,
                         "difference_percent": 100 * (rep.e2 - off) / off, "updates": rep.updates,
                         "missed": rep.missed, "rig_lateness_p99_us": rep.lateness_us["p99"],
                         "spoiled": rep.spoiled, "log": str(log)})
            print(f"{strategy:>10}: {rep.line()}", flush=True)
    return rows


def table(rows: list[dict], cfg: Config, plant_name: str) -> str:
    sc = cfg.scenario
    head = [f"tip-in, case {sc.case}, seed {sc.seed}, plant {plant_name}, h = {cfg.controller.period * 1e3:g} ms; "
            "||e||_2 over the bus (service + rig, two processes, udp_multicast) and offline (the same run: "
            "same code, crank timing, noise and the service's tick phase as the rig measured it)",
            *([] if cfg.mapping().role("trace") else [
                "", "This bus carries no trace ([roles.trace] is off): the rig cannot measure the service's tick "
                    "phase, the offline run ticks at phase 0, and the difference is no bus-against-offline result."]),
            "", "| strategy | bus ||e||_2 | offline ||e||_2 | difference | updates | missed | rig lateness p99 |",
            "|---|---|---|---|---|---|---|"]
    body = [f"| {r['strategy']} | {r['bus_e2']:.4f} | {r['offline_e2']:.4f} | {r['difference_percent']:+.1f} % | "
            f"{r['updates']} | {r['missed']} | {r['rig_lateness_p99_us']:.0f} us"
            f"{' (SPOILED)' if r['spoiled'] else ''} |" for r in rows]
    return "\n".join(head + body)

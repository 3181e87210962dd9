"""The monitor under load and faults, beside the service and the rig on udp_multicast (the
tip-in repeated, `ptdamp sim --repeat`, the rig under `chrt -f 50` where allowed): first
--baseline seconds with no page, then 10 pages at once (eight that read everything, one behind
a slow link that takes an update each half second through a 64 kB socket queue, so the
monitor's queue for it fills and drops its oldest, and one that drops its connection
mid-stream every few seconds and comes back) and a sender of garbage frames (IDs the
DBC does not have, bad checksums on the service's own IDs, short encoder frames). Every --sample
seconds: the monitor's resident memory and CPU, the frames it counted. At the end: its CPU as a
share of one core in both phases, the slope of its memory after --warmup, what each kind of
page received, and whether the monitor's frame count kept rising to the end.

    python bench/monitor_load.py [--minutes 10] [--sample 10] [--baseline 30] [--warmup 120] [--tracemalloc]

With --tracemalloc the monitor runs under it (bench/_traced.py, as the soak runs the service), and
its heap at the end of the warm-up is compared with its heap at the end: where its resident
memory's growth comes from, if it is the interpreter's objects at all. Its CPU is then not the
monitor's alone.

Only loopback is used: the pages connect to 127.0.0.1, the bus is udp_multicast on this host.
"""
import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from daemon_load import proc_stat  # noqa: E402
from soak import TRACED, growth, slope_kb_per_hour  # noqa: E402
from ptdamp.drivers.bus import BusPort  # noqa: E402
from ptdamp.drivers.frame import Frame  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim.demo import RIG_PRIORITY, free_udp_port  # noqa: E402
from ptdamp.sim.monitor_process import MonitorProcess, pages_on  # noqa: E402
from ptdamp.sim.service_process import ServiceProcess  # noqa: E402

GARBAGE_PER_S = 200


def garbage(cfg: Config, stop: threading.Event, sent: list[int]) -> None:
    """Frames no one should take: unknown IDs, random bytes on ControllerStatus and
    SupervisorStatus (which the service sends and does not read: its loop is not disturbed),
    5-byte BodyEncoder frames (refused for their length)."""
    port = BusPort(cfg.bus.interface, cfg.bus.channel, None, cfg.bus.port)
    assert port.open(), port.stats.last_error
    rnd = random.Random(26)
    while not stop.is_set():
        kind = rnd.random()
        if kind < 0.4:
            frame = Frame(rnd.choice([0x7A1, 0x033, 0x5FF, 0x1ABCDEF]), rnd.randbytes(rnd.randint(0, 8)),
                          is_extended_id=False)
            if frame.arbitration_id > 0x7FF:
                frame = Frame(frame.arbitration_id, frame.data, is_extended_id=True)
        elif kind < 0.8:
            frame = Frame(rnd.choice([0x150, 0x180]), rnd.randbytes(8))
        else:
            frame = Frame(0x110, rnd.randbytes(5))
        port.send(frame)
        sent[0] += 1
        time.sleep(1.0 / GARBAGE_PER_S)
    port.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--sample", type=float, default=10.0, help="seconds between samples")
    ap.add_argument("--baseline", type=float, default=30.0, help="seconds with no page and no garbage first")
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds before the memory fit")
    ap.add_argument("--tracemalloc", action="store_true", help="the monitor under tracemalloc: its heap's growth")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit("stopped"))  # its children are stopped on the way out
    tmp = Path(tempfile.mkdtemp())
    cfg = replace(Config(), bus=replace(Config().bus, port=free_udp_port()))
    daemon = ServiceProcess(tmp, cfg, name="service")
    daemon.wait_running()
    chrt = ["chrt", "-f", str(RIG_PRIORITY)] if shutil.which("chrt") and subprocess.run(
        ["chrt", "-f", str(RIG_PRIORITY), "true"], capture_output=True).returncode == 0 else []
    slog = open(tmp / "sim.log", "w+")
    sim = subprocess.Popen([*chrt, sys.executable, "-m", "ptdamp.cli", "sim", "--config", str(daemon.config),
                            "--repeat"], stdout=slog, stderr=subprocess.STDOUT, cwd=ROOT)
    traced = [sys.executable, "-X", "tracemalloc=1", TRACED, str(tmp / "monitor")] if args.tracemalloc else None
    mon = MonitorProcess(tmp, cfg, seconds=20.0, interpreter=traced)
    t0 = time.monotonic()
    samples, snapped = [], []

    def sample_until(end: float) -> None:
        while (now := time.monotonic()) < end:
            if traced and not snapped and now - t0 >= args.warmup:
                os.kill(mon.pid, signal.SIGUSR1)  # the heap at the end of the warm-up
                snapped.append(now - t0)
            cpu, rss = proc_stat(mon.pid)
            st = mon.state()
            samples.append((now - t0, cpu, rss, st["counts"]["frames"], st["monitor"]["pages"],
                            st["monitor"]["dropped_for_pages"]))
            print(f"{now - t0:6.0f} s: monitor RSS {rss} kB, CPU {cpu:.1f} s, frames {st['counts']['frames']}, "
                  f"pages {st['monitor']['pages']}, updates dropped for pages {st['monitor']['dropped_for_pages']}",
                  flush=True)
            time.sleep(max(0.0, min(args.sample, end - time.monotonic())))

    stop_garbage, garbage_sent = threading.Event(), [0]
    sender = threading.Thread(target=garbage, args=(cfg, stop_garbage, garbage_sent))
    try:
        sample_until(t0 + args.baseline)
        with pages_on(mon.url) as seen:
            sender.start()
            sample_until(t0 + 60 * args.minutes)
        final = mon.state()
        if traced:
            os.kill(mon.pid, signal.SIGUSR1)  # and at the end
            time.sleep(3.0)  # written between the monitor's bytecodes
    finally:
        stop_garbage.set()
        if sender.is_alive():
            sender.join()
        code = mon.stop()
        sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(20)
        except subprocess.TimeoutExpired:
            sim.kill()
        daemon.stop(10.0)

    def cpu_share(a: float, b: float) -> float:
        """CPU seconds per wall second between two instants of the run, as % of one core."""
        at = [s for s in samples if a <= s[0] <= b]
        return 100 * (at[-1][1] - at[0][1]) / (at[-1][0] - at[0][0]) if len(at) > 1 else float("nan")

    fit = [(t, rss) for t, _, rss, *_ in samples if t >= args.warmup]
    frames = [s[3] for s in samples]
    write("monitor_load", {
        "minutes": args.minutes, "baseline_s": args.baseline, "rig_scheduling": " ".join(chrt) or "default",
        "cpu_percent_of_a_core_alone": cpu_share(0, args.baseline),
        "cpu_percent_of_a_core_with_10_pages_and_garbage": cpu_share(args.baseline + args.sample, 1e9),
        "rss_kB_first_last": [samples[0][2], samples[-1][2]],
        "rss_kB_per_hour_after_warmup": slope_kb_per_hour([t for t, _ in fit], [kb for _, kb in fit])
        if len(fit) > 2 else None,
        "frames_counted_rising_at_every_sample": all(b > a for a, b in zip(frames, frames[1:])),
        "garbage_sent": garbage_sent[0],
        "monitor_rejected": final["counts"]["rejected"], "monitor_unknown_ids": final["counts"]["unknown"],
        "kernel_dropped": final["monitor"]["kernel_dropped"],
        "updates_dropped_for_pages": final["monitor"]["dropped_for_pages"],
        "pages": seen, "monitor_exit_code": code,
        **({"tracemalloc_growth_after_warmup": growth(tmp / "monitor")} if traced else {}),
        "samples_t_cpu_rss_frames_pages_dropped": [(round(t), round(c, 2), r, f, p, d)
                                                   for t, c, r, f, p, d in samples],
        "logs": str(tmp),
    })


if __name__ == "__main__":
    main()

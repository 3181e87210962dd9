"""A soak: the service and the virtual rig together for --minutes on udp_multicast, the
scenario repeated. Counts missed updates, late latches and rejected frames; samples both
processes' resident memory every --sample seconds and fits its slope (kB per hour, with its
95 % interval) after a warm-up (and after the first snapshot, which costs memory once); with tracemalloc (the default) both processes run under it and
their heaps are compared between a snapshot at the end of the warm-up and one at the end: the
largest growth sites are listed. Memory is flat when the slope's interval holds 0 or is a
few kB per hour, and no site grows with the run.

    python bench/soak.py [--minutes 30] [--sample 10] [--warmup 120] [--no-tracemalloc]

The rig runs under `chrt -f 50` where the machine allows it, as hardware would keep time.
"""
import argparse
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from daemon_load import proc_stat  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim.demo import RIG_PRIORITY, free_udp_port  # noqa: E402
from ptdamp.sim.service_process import ServiceProcess  # noqa: E402

TRACED = str(Path(__file__).with_name("_traced.py"))
# the interpreter's own bookkeeping, and tracemalloc's, are not the processes' memory
IGNORED = [tracemalloc.Filter(False, "<frozen importlib._bootstrap>"), tracemalloc.Filter(False, tracemalloc.__file__),
           tracemalloc.Filter(False, "<unknown>")]


def slope_kb_per_hour(t_s: list[float], kb: list[int]) -> dict:
    if len(set(kb)) == 1:  # not one page moved: linregress would divide 0 by 0
        return {"slope": 0.0, "ci95": [0.0, 0.0], "samples": len(t_s), "first_kB": kb[0], "last_kB": kb[-1]}
    fit = stats.linregress(t_s, kb)
    half = stats.t.ppf(0.975, len(t_s) - 2) * fit.stderr
    return {"slope": 3600 * fit.slope, "ci95": [3600 * (fit.slope - half), 3600 * (fit.slope + half)],
            "samples": len(t_s), "first_kB": kb[0], "last_kB": kb[-1]}


def growth(prefix: Path, top: int = 8) -> list[dict]:
    """The sites whose live memory grew most from the first snapshot to the last."""
    first, last = (tracemalloc.Snapshot.load(f"{prefix}.{n}.snap").filter_traces(IGNORED) for n in (1, 2))
    return [{"site": str(d.traceback), "growth_kB": round(d.size_diff / 1024, 1), "blocks": d.count_diff,
             "now_kB": round(d.size / 1024, 1)} for d in last.compare_to(first, "lineno")[:top]]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--sample", type=float, default=10.0, help="seconds between memory samples")
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds before the fit and the first snapshot")
    ap.add_argument("--no-tracemalloc", dest="traced", action="store_false")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    cfg = Config()
    cfg = replace(cfg, bus=replace(cfg.bus, port=free_udp_port()))
    python = [sys.executable, "-X", "tracemalloc=1", TRACED] if args.traced else [sys.executable]
    daemon = ServiceProcess(tmp, cfg, name="service", interpreter=python + ([str(tmp / "service")] if args.traced else []))
    daemon.wait_running()
    chrt = ["chrt", "-f", str(RIG_PRIORITY)] if shutil.which("chrt") and subprocess.run(
        ["chrt", "-f", str(RIG_PRIORITY), "true"], capture_output=True).returncode == 0 else []
    slog = open(tmp / "sim.log", "w+")
    sim = subprocess.Popen([*chrt, *python, *([str(tmp / "rig")] if args.traced else []), "-m", "ptdamp.cli", "sim",
                            "--config", str(daemon.config), "--repeat"], stdout=slog, stderr=subprocess.STDOUT, cwd=ROOT)
    pids = {"service": daemon.pid, "rig": sim.pid}
    # taking a snapshot costs each process ~40 MB of resident memory once (measured: +42 MB
    # service, +39 MB rig at the first snapshot, then flat), so the fit starts after it
    t0, samples, snapped = time.monotonic(), [], None
    end = t0 + 60 * args.minutes
    while (now := time.monotonic()) < end:
        samples.append((now - t0, {k: proc_stat(p)[1] for k, p in pids.items()}))
        if args.traced and snapped is None and now - t0 >= args.warmup:
            for p in pids.values():
                subprocess.run(["kill", "-USR1", str(p)])
            snapped = now - t0
        time.sleep(max(0.0, min(args.sample, end - time.monotonic())))
    if args.traced:
        for p in pids.values():
            subprocess.run(["kill", "-USR1", str(p)])
        time.sleep(3.0)  # the dumps are written between the processes' bytecodes
    sim.send_signal(signal.SIGTERM)  # as systemd stops it; SIGINT is ignored in a background job
    try:
        sim.wait(20)
    except subprocess.TimeoutExpired:
        sim.kill()  # the record of the run is still written below
        sim.wait()
    daemon.stop(10.0)
    dtext = daemon.log_path.read_text()
    runs = [line for line in (tmp / "sim.log").read_text().splitlines() if line.startswith("||e||_2")]
    num = lambda pattern, text: [int(x) for x in re.findall(pattern, text)]
    last = dtext.strip().splitlines()
    fit_from = (snapped + 2 * args.sample) if snapped is not None else args.warmup  # the dump written
    fit_at = [(t, kb) for t, kb in samples if t >= fit_from]
    write("soak", {
        "minutes": args.minutes, "tracemalloc": args.traced, "rig_scheduling": " ".join(chrt) or "default",
        "scenario_runs": len(runs),
        "missed_updates": sum(num(r"missed (\d+)", "\n".join(runs))),
        "late_latches": sum(num(r"late latches (\d+)", "\n".join(runs))),
        "rig_rejected_frames": sum(num(r"rejected frames (\d+)", "\n".join(runs))),
        "spoiled_runs": sum("SPOILED" in r for r in runs),
        "service_final_status": next((line for line in reversed(last) if "stopping:" in line), ""),
        "service_answer_latency": next((line for line in reversed(last) if "answer latency" in line), ""),
        "fit_from_s": fit_from,
        "rss_kB_per_hour_after_warmup": {k: slope_kb_per_hour([t for t, _ in fit_at], [kb[k] for _, kb in fit_at])
                                         for k in pids},
        "rss_kB_samples": [(round(t), kb["service"], kb["rig"]) for t, kb in samples],
        "tracemalloc_growth_first_to_last_snapshot": {k: growth(tmp / k) for k in pids} if args.traced else {},
        "e2_first_last": [runs[0][:20], runs[-1][:20]] if runs else [],
        "logs": str(tmp),
    })


if __name__ == "__main__":
    main()

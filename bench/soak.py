"""A soak: the service and the virtual rig together for --minutes, the scenario repeated.
Counts missed updates, the service's deadline overruns and rejected frames, and both
processes' resident memory at start and end. Nothing may be lost or grow.

    python bench/soak.py [--minutes 10]
"""
import argparse
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from dataclasses import replace  # noqa: E402

from _report import write  # noqa: E402
from daemon_load import proc_stat  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim.demo import free_udp_port  # noqa: E402
from ptdamp.sim.service_process import ServiceProcess  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    cfg = Config()
    cfg = replace(cfg, bus=replace(cfg.bus, port=free_udp_port()))
    daemon = ServiceProcess(tmp, cfg, name="rig")
    daemon.wait_running()
    slog = open(tmp / "sim.log", "w+")
    sim = subprocess.Popen([sys.executable, "-m", "ptdamp.cli", "sim", "--config", str(daemon.config),
                            "--repeat"], stdout=slog, stderr=subprocess.STDOUT, cwd=ROOT)
    time.sleep(8.0)  # both past start-up and one scenario
    start = {"daemon": proc_stat(daemon.pid)[1], "sim": proc_stat(sim.pid)[1]}
    time.sleep(args.minutes * 60 - 8.0)
    end = {"daemon": proc_stat(daemon.pid)[1], "sim": proc_stat(sim.pid)[1]}
    sim.send_signal(signal.SIGINT)
    sim.wait(20)
    daemon.stop(10.0)
    dtext = daemon.log_path.read_text()
    runs = [line for line in (tmp / "sim.log").read_text().splitlines() if line.startswith("||e||_2")]
    num = lambda pattern, text: [int(x) for x in re.findall(pattern, text)]
    last = dtext.strip().splitlines()
    stop_line = next((line for line in reversed(last) if "stopping:" in line), "")
    write("soak", {
        "minutes": args.minutes, "scenario_runs": len(runs),
        "missed_updates": sum(num(r"missed (\d+)", "\n".join(runs))),
        "late_latches": sum(num(r"late latches (\d+)", "\n".join(runs))),
        "rig_rejected_frames": sum(num(r"rejected frames (\d+)", "\n".join(runs))),
        "spoiled_runs": sum("SPOILED" in r for r in runs),
        "service_final_status": stop_line,
        "service_answer_latency": next((line for line in reversed(last) if "answer latency" in line), ""),
        "rss_kB_start": start, "rss_kB_end": end,
        "rss_growth_kB": {k: end[k] - start[k] for k in start},
        "e2_first_last": [runs[0][:20], runs[-1][:20]] if runs else [],
    })


if __name__ == "__main__":
    main()

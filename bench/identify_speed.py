"""How long `ptdamp identify` takes on a 30 s log, on this machine.

    python bench/identify_speed.py [--runs 3]

The log is the one an excitation run of configs/excite.toml leaves on a plant off the model
(sim/identify/trial.py, offline_log: the encoder's frames and the actuator's reports with the
recorder's lateness on their stamps); the command is the CLI's, in a fresh process each time,
wall and CPU time of the whole process. Prints the figures and writes bench/results/identify_speed.json.
"""
import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import write  # noqa: E402

from ptdamp.service.config import load  # noqa: E402
from ptdamp.sim.identify.trial import offline_log  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    cfg = load(ROOT / "configs" / "excite.toml")
    truth = cfg.plant.scaled(M_B=1.2, K_D=0.8, delta=2.0)
    work = Path(tempfile.mkdtemp(prefix="ptdamp-identify-speed-"))
    log = offline_log(work / "run.log", cfg, truth, seed=1)
    walls, cpus = [], []
    for i in range(args.runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.monotonic()
        subprocess.run([sys.executable, "-m", "ptdamp.cli", "identify", str(log), "--config", str(ROOT / "configs" / "rig.toml"),
                        "--out", str(work / f"id{i}.toml")], check=True, capture_output=True)
        walls.append(time.monotonic() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
        print(f"run {i}: {walls[-1]:.1f} s wall, {cpus[-1]:.1f} s CPU")
    write("identify_speed", {"log_s": cfg.scenario.duration, "wall_s": walls, "cpu_s": cpus,
                             "wall_max_s": max(walls), "budget_s": 60.0})


if __name__ == "__main__":
    main()

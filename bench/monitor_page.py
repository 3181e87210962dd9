"""How smoothly the monitor's page draws in headless Chromium during demo runs: frames drawn per
second, and the page script's own milliseconds per frame (the rest is the browser's
rasterising, on the CPU here: --disable-gpu), sampled every second over --runs runs.

    python bench/monitor_page.py [--runs 2] [--width 1400] [--height 980]

Needs Debian's chromium and playwright (the test extra).
"""
import argparse
import shutil
import sys
import tempfile
import threading
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import write  # noqa: E402
from ptdamp.service.config import Config  # noqa: E402
from ptdamp.sim import demo  # noqa: E402
from ptdamp.sim.monitor_process import CHROMIUM_FLAGS, MonitorProcess  # noqa: E402


def main() -> None:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--width", type=int, default=1400)
    ap.add_argument("--height", type=int, default=980)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    port = demo.free_udp_port()
    mon = MonitorProcess(tmp, replace(Config(), bus=replace(Config().bus, port=port)))
    fps, ms = [], []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            page.goto(mon.url)
            page.wait_for_function("window.monitor && window.monitor.hello !== null")
            for _ in range(args.runs):
                run = threading.Thread(target=demo.run_over_bus,
                                       args=(Config(), "six_rule", "nominal", None, tmp), kwargs={"port": port})
                run.start()
                page.wait_for_function("+document.getElementById('c-triggers').textContent > 10", timeout=60000)
                while run.is_alive():
                    before = page.evaluate("monitor.drawn.frames")
                    page.wait_for_timeout(1000)
                    drawn = page.evaluate("monitor.drawn")
                    fps.append(drawn["frames"] - before)
                    ms.append(drawn["ms"])
                    print(f"{fps[-1]} frames/s, script {ms[-1]:.1f} ms per frame", flush=True)
                run.join()
            browser.close()
    finally:
        mon.stop()
    write("monitor_page", {"viewport": [args.width, args.height], "runs": args.runs,
                           "frames_per_s": {"p10": float(np.percentile(fps, 10)), "median": float(np.median(fps)),
                                            "max": int(max(fps)), "n_seconds": len(fps)},
                           "script_ms_per_frame_median": float(np.median(ms)), "samples": fps})


if __name__ == "__main__":
    main()

"""`ptdamp monitor` on a real vcan0 under cangen's garbage, with pages coming and going: it keeps
reading, counts what it refuses by reason, serves its pages, and holds its memory.

cangen is the garbage the tests did not write (tests/vcan/test_canutils.py's observer and source):
any 11-bit ID with any length and bytes, and the contract's own BodyEncoder ID with random
bytes, which no E2E check lets through. The 10-minute run of the same with ten pages, and the
monitor's CPU, are bench/monitor_load.py's (docs/operation.md, "The live view").
"""
from __future__ import annotations

import shutil
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import pytest

from ptdamp.drivers.codec import Codec
from ptdamp.service.config import Config
from ptdamp.service.monitor.server import KEEP_FRAMES_PER_S
from ptdamp.sim.monitor_process import MonitorProcess, pages_on

VCAN = "vcan0"
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not (Path("/sys/class/net") / VCAN).exists(),
                       reason="no vcan0 here: run tests/vcan/run.sh (User-Mode Linux) or create one"),
    pytest.mark.skipif(shutil.which("cangen") is None, reason="can-utils (cangen) is not installed: apt-get install can-utils"),
]
# What it keeps by design: every frame of the last 60 s, for a stretch to record (Monitor.keep),
# up to this many. A burst at cangen's full speed fills that first.
KEPT_FRAMES = int(60.0 * KEEP_FRAMES_PER_S)
WATCH_S = 20.0  # then its memory is watched for this long, under about 1.5 k garbage frames a second
# A leak of 70 bytes a garbage frame would grow it by 2 MB over WATCH_S; what it keeps is full,
# so growth past that is the allocator's alone.
GROWTH_KB = 2048


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def test_the_monitor_keeps_going_under_cangen_garbage_and_its_memory_stays_flat(tmp_path):
    cfg = Config()
    cfg = replace(cfg, bus=replace(cfg.bus, interface="socketcan", channel=VCAN))
    mon = MonitorProcess(tmp_path, cfg, seconds=4.0)
    encoder = f"{Codec().frame_id('body_position'):03X}"
    garbage = []
    try:
        with pages_on(mon.url, ["reader"] * 3 + ["slow", "churn"]) as seen:
            for _ in range(6):  # -i: go on past a full queue (ENOBUFS), which drops that frame
                subprocess.run(["cangen", VCAN, "-g", "0", "-i", "-I", "r", "-L", "r", "-D", "r",
                                "-n", str(KEPT_FRAMES // 2)], check=True)
                if mon.state()["counts"]["frames"] > KEPT_FRAMES:
                    break
            assert mon.state()["counts"]["frames"] > KEPT_FRAMES, "the burst did not fill what the monitor keeps"
            garbage = [subprocess.Popen(["cangen", VCAN, "-g", "1", "-I", "r", "-L", "r", "-D", "r"]),
                       subprocess.Popen(["cangen", VCAN, "-g", "2", "-I", encoder, "-L", "r", "-D", "r"])]
            time.sleep(4.0)
            first, before = rss_kb(mon.pid), mon.state()
            rss = []
            for _ in range(int(WATCH_S)):
                time.sleep(1.0)
                rss.append(rss_kb(mon.pid))
            after = mon.state()
    finally:
        for g in garbage:
            g.terminate()
            g.wait(5)
    assert mon.proc.poll() is None, (tmp_path / "monitor.err").read_text()
    c0, c1 = before["counts"], after["counts"]
    print(f"monitor RSS {first} kB, then {min(rss)}-{max(rss)} kB over {WATCH_S:.0f} s; "
          f"frames {c0['frames']} -> {c1['frames']}; unknown {c1['unknown']}; rejected {c1['rejected']}; "
          f"kernel drops {after['monitor']['kernel_dropped']}; pages {seen}")
    # it kept reading: at least half of the ~1.5 k/s cangen sent while watched (the guest's one CPU
    # runs both cangens, the pages and the monitor)
    assert c1["frames"] - c0["frames"] >= 0.5 * 1500 * WATCH_S
    assert c1["unknown"] > c0["unknown"]
    # the encoder's random bytes: refused, each for a reason
    assert c1["rejected"].get("crc", 0) > 0 and c1["rejected"].get("length", 0) > 0
    assert max(rss) - first <= GROWTH_KB, (first, rss)
    readers = [s for name, s in seen.items() if name.startswith("reader")]
    assert all(s["messages"] > 0 for s in readers), seen
    churn = next(s for name, s in seen.items() if name.startswith("churn"))
    assert churn["reconnects"] >= 3, seen  # it came back each time it dropped its connection
    assert mon.stop() == 0

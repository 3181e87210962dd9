"""The watch on the service's CPU sees that CPU taken away from it: here by a busy loop pinned
to it above the watch's priority, as the host takes a vCPU."""
import os
import time

import pytest

from ptdamp.service import realtime
from ptdamp.sim import canary

pytestmark = pytest.mark.realtime


def test_a_stall_of_the_watched_cpu_is_seen_with_its_wall_clock_stretch():
    cpu = max(os.sched_getaffinity(0))
    with canary.pinned({cpu}), realtime.fifo(60) as granted:
        if "not granted" in granted:
            pytest.skip(f"cannot take the CPU from the watch without real-time priority: {granted}")
        with canary.watching(cpu, 45) as watch:
            time.sleep(0.05)  # the watch runs on time
            t0 = time.time()
            while time.time() - t0 < 0.03:  # 30 ms with the CPU all to itself
                pass
            t1 = time.time()
            time.sleep(0.05)
    assert "ok" in watch.priority
    covering = [(a, b) for a, b in watch.stalls if a < t1 and t0 < b]
    assert covering, (t0, t1, watch.stalls)
    # the stall spans the busy stretch: from at most a period before it to its end
    assert min(a for a, _ in covering) <= t0 + canary.PERIOD_S and max(b for _, b in covering) >= t1
    assert watch.max_late_s >= 0.02

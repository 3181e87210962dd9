"""Real-time habits, each optional and each reported: what was asked and what the platform allowed."""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from contextlib import contextmanager

MCL_CURRENT, MCL_FUTURE = 1, 2
LAST_CPU = -2  # [service] cpu: the last CPU this process may run on


def apply(priority: int, cpu: int, lock_memory: bool) -> list[str]:
    """Ask for SCHED_FIFO, CPU pinning and locked memory; one line per habit saying how it went."""
    out = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            out.append(f"SCHED_FIFO priority {priority}: ok")
        except (OSError, AttributeError) as exc:
            out.append(f"SCHED_FIFO priority {priority}: not granted ({exc})")
    else:
        out.append("SCHED_FIFO: not asked")
    if cpu == LAST_CPU:
        cpu = max(os.sched_getaffinity(0))
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            out.append(f"CPU affinity {cpu}: ok")
        except (OSError, AttributeError) as exc:
            out.append(f"CPU affinity {cpu}: not granted ({exc})")
    else:
        out.append("CPU affinity: not asked")
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            out.append("mlockall: ok")
        else:
            out.append(f"mlockall: not granted ({os.strerror(ctypes.get_errno())})")
    else:
        out.append("mlockall: not asked")
    return out


def freeze_gc() -> str:
    """After start-up: move everything allocated so far out of the collector's sight, so a
    collection in the loop only walks what the loop itself allocates."""
    gc.collect()
    gc.freeze()
    return f"gc frozen ({gc.get_freeze_count()} objects)"


@contextmanager
def fifo(priority: int):
    """SCHED_FIFO at `priority` for the calling thread while the block runs, then the policy it
    had; yields a line saying whether it was granted (where it is not, the block runs anyway)."""
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        yield f"SCHED_FIFO priority {priority}: not granted ({exc})"
        return
    try:
        yield f"SCHED_FIFO priority {priority}: ok"
    finally:
        os.sched_setscheduler(0, before[0], before[1])

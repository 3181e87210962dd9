"""Real-time habits, each optional and each reported: what was asked and what the platform allowed."""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from contextlib import contextmanager
from dataclasses import dataclass

MCL_CURRENT, MCL_FUTURE = 1, 2
LAST_CPU = -2  # [service] cpu: the last CPU this process may run on


@dataclass(frozen=True)
class Inherited:
    """The real-time policy the process was started under, left for the start-up (leave_inherited)."""
    policy: int
    priority: int

    def name(self) -> str:
        return f"{'SCHED_FIFO' if self.policy == os.SCHED_FIFO else 'SCHED_RR'} priority {self.priority}"


def apply(priority: int, cpu: int, lock_memory: bool, inherited: Inherited | None = None) -> list[str]:
    """Ask for SCHED_FIFO, CPU pinning and locked memory; one line per habit saying how it went.
    With no priority asked for (0), a policy the process was started under is taken back: an
    operator's `chrt` stands where the config is silent."""
    out = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            out.append(f"SCHED_FIFO priority {priority}: ok")
        except (OSError, AttributeError) as exc:
            out.append(f"SCHED_FIFO priority {priority}: not granted ({exc})")
    elif inherited is not None:
        try:
            os.sched_setscheduler(0, inherited.policy, os.sched_param(inherited.priority))
            out.append(f"SCHED_FIFO: not asked; {inherited.name()}, as started: ok")
        except OSError as exc:
            out.append(f"SCHED_FIFO: not asked; {inherited.name()}, as started: not granted ({exc})")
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


def leave_inherited() -> Inherited | None:
    """A service started under a real-time policy (a harness run under `chrt -f 50`, as
    tests/vcan/run.sh runs its guest) would solve its design at that priority: on one CPU, a
    solve of a few seconds then starves the rig beside it, which runs at the same priority. So
    start-up runs at SCHED_OTHER, and the loop takes its own priority, or this one back where
    the config asks for none (`apply`). Returns the policy it left, if any."""
    try:
        policy = os.sched_getscheduler(0)
        if policy not in (os.SCHED_FIFO, os.SCHED_RR):
            return None
        left = Inherited(policy, os.sched_getparam(0).sched_priority)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        return None
    return left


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

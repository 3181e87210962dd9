"""A reload checked and solved beside the loop, not in it.

Checking a file means solving its design: two Riccati equations for the SDC, and for the
held-input law a table of gains over holds and over the spread of the hold prediction, 75 ms
on the 2-core development VM (bench/control_cost.py). Done in the loop, that would stall it for
two or three crank events, and each trigger that came meanwhile would miss its update. So a
thread does it at the normal scheduling policy, below the loop's SCHED_FIFO, and the loop
switches to the new design at the first period boundary after it is done. The loop still
needs the interpreter's lock to run: while the thread lives, the interpreter is asked to hand
it over every SWITCH_INTERVAL (by default 5 ms, the whole latch window).
"""
from __future__ import annotations

import os
import sys
import threading

from . import checks
from .checks import Checked

SWITCH_INTERVAL = 0.0002  # s


class BackgroundCheck:
    """checks.check(path) in its own thread; `result` returns its Checked or raises what it raised."""

    def __init__(self, path: str):
        self.path = path
        self._outcome: Checked | BaseException | None = None
        self._done = threading.Event()
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        threading.Thread(target=self._work, name="ptdamp-reload", daemon=True).start()

    def _work(self) -> None:
        try:  # the thread inherits the loop's SCHED_FIFO; it must not compete with it
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            pass  # not real-time to begin with, or not Linux
        try:
            self._outcome = checks.check(self.path)
        except BaseException as exc:  # handed to the loop, which reports it
            self._outcome = exc
        finally:
            self._done.set()

    def done(self) -> bool:
        return self._done.is_set()

    def result(self, timeout: float | None = None) -> Checked:
        self._done.wait(timeout)
        sys.setswitchinterval(self._switch)
        if isinstance(self._outcome, BaseException):
            raise self._outcome
        return self._outcome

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

import logging
import os
import sys
import threading
import time

from . import checks
from .checks import Checked
from .config import Config, ConfigError

log = logging.getLogger("ptdamp.daemon")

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


def same_bus(new: Config, running: Config) -> None:
    """A reload redesigns the controller; the bus and its mapping stay as the port was opened
    (the daemon never builds a port), so a file that changes them is refused."""
    if new.bus != running.bus or new.roles != running.roles:
        which = "[bus]" if new.bus != running.bus else "[roles]"
        raise ConfigError(f"{new.path}: {which} differs from the running configuration; a bus change "
                          f"needs a restart (systemctl restart ptdamp), not a reload")


class Reloads:
    """SIGHUP's course: asked for by the signal, checked beside the loop, applied at a period
    boundary (`step`). A file that fails keeps everything as it runs, with its lines in the
    journal; any other error is a bug, shown in full, and the service goes on."""

    def __init__(self, counts, notifier):
        self.counts, self.notifier = counts, notifier
        self.requested = False
        self.pending: BackgroundCheck | None = None  # a reload being checked beside the loop

    def request(self, *_) -> None:
        self.requested = True

    def step(self, path: str, apply, ready: bool, status_line) -> None:
        """At a period boundary: apply a check that is done, or start the one asked for."""
        if self.pending is not None and self.pending.done():
            self.finish(apply, ready, status_line)
        elif self.requested and self.pending is None:
            self.start(path)

    def start(self, path: str) -> None:
        self.requested = False
        self.notifier.send("RELOADING=1", f"MONOTONIC_USEC={int(time.clock_gettime(time.CLOCK_MONOTONIC) * 1e6)}")
        self.pending = BackgroundCheck(path)

    def finish(self, apply, ready: bool, status_line) -> None:
        """`apply(checked)` switches to the checked file and returns the line that says so; it
        raises ConfigError for a file the running service cannot take."""
        pending, self.pending = self.pending, None
        try:
            said = apply(pending.result())
        except ConfigError as exc:
            self.counts.reloads_refused += 1
            for line in str(exc).splitlines():
                log.error("reload refused, running configuration kept: %s", line)
        except Exception:
            self.counts.reloads_refused += 1
            self.counts.internal_errors += 1
            log.exception("reload refused, running configuration kept: internal error")
        else:
            self.counts.reloads += 1
            log.info("%s", said)
        # the manager waits for READY=1 after RELOADING=1, but a service that was not ready before
        # the reload (no encoder yet) must not claim it now
        self.notifier.send(*(("READY=1",) if ready else ()), status_line())

"""The systemd notify protocol: datagrams to $NOTIFY_SOCKET (no libsystemd needed), and what
the loop tells the manager through it (Manager).

Without $NOTIFY_SOCKET (run by hand, in tests that do not ask) every call is a no-op.
"""
from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger("ptdamp.daemon")


class Notifier:
    """Never blocks: a unix datagram queue holds only net.unix.max_dgram_qlen (10) messages,
    and a blocking sendto to a reader that is slow (or a test that reads late) would stall the
    control loop. What does not fit is dropped and counted."""

    def __init__(self, address: str | None = None):
        address = address if address is not None else os.environ.get("NOTIFY_SOCKET", "")
        self._sock = None
        self._addr = None
        self.dropped = 0
        if address:
            self._addr = "\0" + address[1:] if address.startswith("@") else address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, *fields: str) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendto("\n".join(fields).encode(), self._addr)
        except OSError:  # queue full, systemd gone or restarting: the service keeps controlling
            self.dropped += 1

    def watchdog_interval(self) -> float | None:
        """Half of $WATCHDOG_USEC (for this process), in seconds; None if no watchdog."""
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if not usec or (pid and pid != str(os.getpid())):
            return None
        return int(usec) / 2e6


STATUS_EVERY = 1.0  # s between STATUS= lines when nothing changes


class Manager:
    """What the service manager hears from the loop, and when: READY=1 once the bus is open and
    the encoder valid, WATCHDOG=1 at half its interval, a STATUS= line (the telemetry's) when
    the mode changes and at least once a second. A period boundary is where the loop is alive
    and punctual, so that is where the watchdog is fed."""

    def __init__(self, notifier: Notifier, mono):
        self.notifier, self.mono = notifier, mono
        self.ready = False
        self._watchdog: float | None = None
        self._watchdog_fed = self._status_sent = 0.0
        self._mode = None

    def start(self) -> None:
        """When the loop starts: the watchdog's interval, and the clocks of both from now."""
        self._watchdog = self.notifier.watchdog_interval()
        self._watchdog_fed = self._status_sent = self.mono()

    def period(self, now: float, mode, status_line) -> None:
        if self._watchdog and now - self._watchdog_fed >= self._watchdog:
            self.notifier.send("WATCHDOG=1")
            self._watchdog_fed = now
        if mode != self._mode or now - self._status_sent >= STATUS_EVERY:
            if mode != self._mode:
                log.info("mode %s", mode.name.lower())
            self.notifier.send(status_line())
            self._mode, self._status_sent = mode, now

    def ready_if(self, active, status_line) -> None:
        """`active()`: whether the controller is active now, asked only until it first is."""
        if not self.ready and active():
            self.ready = True
            log.info("ready: bus open and encoder frames valid")
            self.notifier.send("READY=1", status_line())

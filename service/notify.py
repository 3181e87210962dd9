"""The systemd notify protocol: datagrams to $NOTIFY_SOCKET (no libsystemd needed).

Without $NOTIFY_SOCKET (run by hand, in tests that do not ask) every call is a no-op.
"""
from __future__ import annotations

import os
import socket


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

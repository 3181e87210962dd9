"""python-can buses from the configuration, behind a port that survives a lost interface.

The daemon and the simulator talk to a `BusPort`: it receives and sends `Frame`s (frame.py),
records both directions when asked, counts send errors and the frames the kernel dropped on
its receive queue, and when the interface vanishes it closes it and reopens it with
exponential back-off, so the control loop keeps its cadence and its fallback while the bus is
away.
"""
from __future__ import annotations

import errno
import logging
import os
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass, field

import can

from .frame import Frame, on_grid
from .open_bus import open_bus, passes
from .record import Recorder

log = logging.getLogger("ptdamp.bus")

# The kernel's count of frames dropped on a socket's receive queue (sk_drops: a full queue, the
# frame never reached recv). SO_RXQ_OVFL would hand it over with every frame, as ancillary data,
# but python-can's SocketCAN recv asks for room for its one timestamp only, so the kernel
# truncates the count away (docs/bus.md, "Frames the kernel dropped"). SO_MEMINFO (Linux 4.12)
# reads the same counter with one getsockopt, beside python-can's recv; Python's socket module
# names neither option.
SO_MEMINFO = 55  # <asm-generic/socket.h>
SK_MEMINFO_DROPS = 8  # <linux/sock_diag.h>: sk_drops' place in SO_MEMINFO's array of u32
# errnos of a send that mean the interface is gone or down, not that this frame was lost
GONE = (errno.ENXIO, errno.ENODEV, errno.ENETDOWN)
# how long a send waits for a socket that is not writable at once (a full transmit queue, a loaded
# machine's udp_multicast) before the frame is counted as lost
SEND_WAIT = 0.005  # s


def _lost_only(exc: Exception) -> bool:
    """A failed send that loses this frame only: python-can's operation error with any errno but
    a gone interface's (ENOBUFS: a full transmit queue), or its timeout (a socket not writable in
    time). Anything else, or a gone interface, closes the port."""
    if isinstance(exc, can.CanTimeoutError):
        return True
    return isinstance(exc, can.CanOperationError) and getattr(exc.__cause__, "errno", None) not in GONE


def socket_drops(sock: socket.socket) -> int | None:
    """Frames the kernel has dropped on `sock`'s receive queue since it was made (a u32 that
    wraps), or None where the kernel cannot tell (no SO_MEMINFO: Linux before 4.12, not Linux)."""
    want = 4 * (SK_MEMINFO_DROPS + 1)
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, want)
    except OSError:
        return None
    if len(raw) < want:
        return None
    return struct.unpack_from("=I", raw, 4 * SK_MEMINFO_DROPS)[0]


def _descriptor(bus) -> int:
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return -1
    return fd if isinstance(fd, int) else -1


def _receive_socket(bus) -> tuple[socket.socket | None, bool]:
    """The socket a python-can bus receives on, and whether it is a duplicate of its descriptor
    that the caller owns (and must close with the bus). SocketCAN names its socket (`bus.socket`,
    as _raise_receive_buffer uses it); udp_multicast gives its descriptor only (`fileno()`), and a
    duplicate descriptor is the same kernel socket, the same counter. `virtual` has no socket."""
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        return sock, False
    fd = _descriptor(bus)
    if fd < 0:
        return None, False
    try:
        return socket.socket(fileno=os.dup(fd)), True
    except OSError:
        return None, False


@dataclass
class PortStats:
    sent: int = 0
    received: int = 0
    send_errors: int = 0
    receive_errors: int = 0
    reopens: int = 0
    down_since: float | None = None
    last_error: str = ""
    # send_errors by cause: the errno's name (ENOBUFS: a full transmit queue), "down" for a send
    # while the port had no interface, or the exception's type where python-can gave no errno
    send_failures: Counter = field(default_factory=Counter)
    # frames the kernel dropped on the receive queue (a full queue, e.g. while this process was
    # stalled), over every socket the port has opened; read when polled (BusPort.take_dropped)
    # and when a socket is closed. kernel_drops_available: the interface and the kernel can tell
    # (SocketCAN and udp_multicast on Linux >= 4.12; never `virtual`)
    kernel_dropped: int = 0
    kernel_drops_available: bool = False

    def send_failed(self, cause: str) -> None:
        self.send_errors += 1
        self.send_failures[cause] += 1


class BusPort:
    BACKOFF_MIN, BACKOFF_MAX = 0.05, 2.0

    def __init__(self, interface: str, channel: str, filters: list[dict] | None = None, port: int = 43113,
                 record: str = "", clock=time.monotonic, tx_ids: tuple[int, ...] = (),
                 receive_buffer: int | None = None):
        """`tx_ids`: the IDs this port sends. `receive_buffer`: open_bus's. Recording on SocketCAN, their frames are logged from
        the kernel's echo, with the kernel's timestamp of the frame going out (docs/bus.md,
        "Timestamps"); elsewhere with the instant before send()."""
        self.interface, self.channel, self.port = interface, channel, port
        self.receive_buffer = receive_buffer
        self.echo = bool(record) and interface == "socketcan"
        if self.echo and filters is not None:
            filters = [*filters, *({"can_id": i, "can_mask": 0x1FFFFFFF if i > 0x7FF else 0x7FF, "extended": i > 0x7FF}
                                   for i in tx_ids)]
        self.filters = filters
        self._passes = passes(filters)
        self.clock = clock
        self.recv_began = 0.0  # on `clock`: when the last recv() call began
        self.stats = PortStats()
        self.recorder = Recorder(record, clock) if record else None
        self._bus: can.BusABC | None = None
        # On a CAN bus every ID has one sender, so a frame with an ID this port sends is its own:
        # udp_multicast loops every datagram back to its sender's socket too.
        self._own_ids: set[int] = set()
        self._echoes_due = 0  # frames sent on this socket whose echo has not been recorded yet
        self._backoff = self.BACKOFF_MIN
        self._next_try = 0.0
        self._drops_sock: socket.socket | None = None  # the socket whose drop count is read
        self._drops_sock_owned = False  # a duplicate descriptor of python-can's, closed with the bus
        self._drops_read = 0  # that socket's count when last read
        self._drops_taken = 0  # stats.kernel_dropped at the last poll
        # time.time() just before the last send attempt, on the microsecond grid: the stamp of a sent frame in the record,
        # and the instant the daemon's latency and the rig's latch windows are measured from
        self.last_send_at = 0.0

    @property
    def up(self) -> bool:
        return self._bus is not None

    def open(self) -> bool:
        """Try to (re)open now; False if the interface is not there (counted, backed off)."""
        try:
            self._bus = open_bus(self.interface, self.channel, self.filters, self.port, self.echo, self.receive_buffer)
        except (OSError, can.CanError) as exc:
            self._down(f"open: {exc}")
            return False
        self._echoes_due = 0  # a closed socket's echoes are gone with it
        self._watch_drops()
        if self.stats.down_since is not None:
            self.stats.reopens += 1
            log.warning("bus %s:%s back after %.2f s", self.interface, self.channel,
                        self.clock() - self.stats.down_since)
        self.stats.down_since = None
        self._backoff = self.BACKOFF_MIN
        return True

    def _watch_drops(self) -> None:
        if self._drops_sock is not None:  # opened again without closing: the old socket's count stays
            self._unwatch_drops()
        sock, owned = _receive_socket(self._bus)
        count = socket_drops(sock) if sock is not None else None
        if count is None:
            if owned:
                sock.close()
            sock, owned = None, False
        else:
            self.stats.kernel_drops_available = True
        self._drops_sock, self._drops_sock_owned, self._drops_read = sock, owned, count or 0

    def _read_drops(self) -> None:
        if self._drops_sock is None:
            return
        count = socket_drops(self._drops_sock)
        if count is not None:
            self.stats.kernel_dropped += (count - self._drops_read) % 2**32
            self._drops_read = count

    def _unwatch_drops(self) -> None:
        self._read_drops()  # what this socket dropped to its end stays counted
        if self._drops_sock_owned:
            self._drops_sock.close()
        self._drops_sock, self._drops_sock_owned = None, False

    @property
    def drops_are_consumed(self) -> bool:
        """Whether every frame the kernel drops on this port is one its owner consumes: only where
        the kernel filters (SocketCAN), and not while it also hands our own frames back for the
        record. Elsewhere the count takes in every other ID on the channel."""
        return self.interface == "socketcan" and not self.echo

    def take_dropped(self) -> int:
        """Frames the kernel dropped on this port's receive queue since the last call (0 where
        it cannot tell: see stats.kernel_drops_available); stats.kernel_dropped keeps the total.
        One getsockopt: cheap enough for every tick. A drop of a consumed message also shows as
        a gap in its alive counter (Codec.take_lost): the two overlap (docs/bus.md)."""
        self._read_drops()
        new, self._drops_taken = self.stats.kernel_dropped - self._drops_taken, self.stats.kernel_dropped
        return new

    def _down(self, why: str) -> None:
        if self._bus is not None:
            self._unwatch_drops()
            try:
                self._bus.shutdown()
            except Exception:  # it is already broken; closing is best effort
                pass
            self._bus = None
        now = self.clock()
        if self.stats.down_since is None:
            self.stats.down_since = now
            log.error("bus %s:%s down: %s", self.interface, self.channel, why)
        self.stats.last_error = why
        self._next_try = now + self._backoff
        self._backoff = min(self._backoff * 2, self.BACKOFF_MAX)

    def _ensure(self) -> bool:
        if self._bus is None and self.clock() >= self._next_try:
            self.open()
        return self._bus is not None

    def recv(self, timeout: float) -> Frame | None:
        """The next data frame from another sender within `timeout`, or None; never raises for a
        bus fault. Our own frames looped back (udp_multicast), echoes (SocketCAN) and error or
        remote frames are passed over without ending the wait: recv(0.0) returns None only when
        nothing more is queued, so a caller draining the socket drains all of it.

        A wait (`timeout` > 0) is where the caller has nothing else to do, so the record is handed
        to the kernel here when it is due (record.py), not in a drain, where a trigger may wait
        behind it."""
        if self.recorder and timeout > 0:
            self.recorder.flush_due()
        if not self._ensure():
            time.sleep(max(0.0, min(timeout, self._next_try - self.clock())))
            return None
        # when this call turned to the bus: a frame stamped before it waited behind the caller's
        # other work, one stamped after it was the kernel's to deliver (the daemon's answer split)
        self.recv_began = self.clock()
        end = self.recv_began + max(0.0, timeout)
        while True:
            try:
                msg = self._bus.recv(timeout=max(0.0, end - self.clock()))
            except (OSError, can.CanError) as exc:
                self.stats.receive_errors += 1
                self._down(f"recv: {exc}")
                return None
            if msg is None:
                return None
            own = msg.arbitration_id in self._own_ids
            if not (own or self.interface == "socketcan" or self._passes(msg)):
                continue  # filtered here, not in python-can: see open_bus
            if own and self.echo:  # the kernel's echo of a frame we sent: its record
                # (python-can's is_rx cannot tell: every frame made on this host, a peer's too,
                # comes with MSG_DONTROUTE; on a CAN bus each ID has one sender, so the ID does)
                self.recorder.write(Frame.of(msg, on_grid(msg.timestamp)), rx=False)
                self._echoes_due -= 1
            elif not (own or msg.is_error_frame or msg.is_remote_frame):
                break
        self.stats.received += 1
        frame = Frame.of(msg, on_grid(msg.timestamp))
        if self.recorder:
            self.recorder.write(frame, rx=True)
        return frame

    def send(self, frame: Frame) -> bool:
        """Send one frame; a failure is counted and, if the interface is gone, it is reopened later.

        A recorded frame is stamped with the last instant known to be before it went out
        (docs/bus.md, "Timestamps"): a stamp taken after send() returns can fall after the
        peer's answer to it, and a log would then show the answer before the question."""
        if not self._ensure():
            self.last_send_at = on_grid(time.time())
            self.stats.send_failed("down")
            return False
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=frame.is_extended_id,
                          is_fd=frame.is_fd)
        self._own_ids.add(frame.arbitration_id)
        before = self.last_send_at = on_grid(time.time())
        try:
            try:  # at once, as a bare python-can echo sends: a wait for the socket costs a system call first
                self._bus.send(msg, timeout=0.0)
            except (OSError, can.CanError) as exc:
                if not _lost_only(exc):
                    raise
                self._bus.send(msg, timeout=SEND_WAIT)  # not writable just now: wait for it, a little
        except (OSError, can.CanError) as exc:
            cause = exc.__cause__ if isinstance(exc, can.CanOperationError) else exc
            code = getattr(cause, "errno", None)
            self.stats.send_failed(errno.errorcode.get(code, type(exc).__name__) if code else type(exc).__name__)
            self.stats.last_error = f"send: {exc}"
            if not _lost_only(exc):
                self._down(f"send: {exc}")
            return False
        self.stats.sent += 1
        self._echoes_due += self.echo
        if self.recorder and not self.echo:
            self.recorder.write(Frame(frame.arbitration_id, frame.data, before, frame.is_extended_id, frame.is_fd),
                                rx=False)
        return True

    def close(self, echo_wait: float = 0.1) -> None:
        """Recording from the echo, the frames sent last (the service's off command at stop) are
        recorded once their echoes come back, within `echo_wait`: a CAN frame is on the wire for
        well under a millisecond, and closing at once left the off command out of the log."""
        end = self.clock() + echo_wait
        while self._echoes_due > 0 and self._bus is not None and (left := end - self.clock()) > 0:
            self.recv(min(left, 0.002))  # an echo ends no recv(): look again every 2 ms
        if self._bus is not None:
            self._unwatch_drops()
            self._bus.shutdown()
            self._bus = None
        if self.recorder:
            self.recorder.close()

"""python-can buses from the configuration: opening one (a SocketCAN channel that is down is
refused, its receive buffer raised, CAN FD frames taken), the filter rule the port applies
itself where python-can's software filters would end a drain early, and what is wrong with a
bus before it is opened. The port that survives a lost interface is bus.py's `BusPort`.
"""
from __future__ import annotations

import errno
import os
from typing import Callable

import can

from .interfaces import INTERFACES

RCVBUF_BYTES = 1 << 20  # a one-CPU guest (UML) lets a 1 kHz stream pile up: give it room
# Linux's option to pass the rmem_max cap (root or CAP_NET_ADMIN); Python's socket module does not
# name it, so a getattr() for it found nothing and the buffer was never raised past the cap
SO_RCVBUFFORCE = 33
IFF_UP = 0x1  # <linux/if.h>
SYS_NET = "/sys/class/net"  # where Linux lists the network interfaces and their flags


def open_bus(interface: str, channel: str, filters: list[dict] | None = None, port: int = 43113,
             echo: bool = False, receive_buffer: int | None = None) -> can.BusABC:
    """`echo` (SocketCAN): the kernel hands our own sent frames back, stamped when they went out.
    `receive_buffer`: bytes of the socket's receive queue on any interface with a socket, for a
    reader that may be descheduled for a while yet must not lose a frame (the monitor); without
    it SocketCAN's is raised to RCVBUF_BYTES and udp_multicast keeps the kernel's default.

    A SocketCAN channel that is down is refused (OSError ENETDOWN): the kernel lets a raw
    socket bind to it, but the socket's first receive fails with ENETDOWN, so the port would
    count a reopen and a receive error every back-off step of an outage. The socket takes CAN
    FD frames too: a raw socket without CAN_RAW_FD_FRAMES never sees them, and an FD frame on
    the bus would go uncounted instead of being rejected by name (docs/bus.md)."""
    if interface not in INTERFACES:
        raise ValueError(f"unknown bus interface {interface!r}; one of {INTERFACES}")
    # Only the kernel filters (SocketCAN) are passed down. python-can filters the other
    # interfaces in software, and its recv(timeout=0) then returns None at the first queued frame
    # that does not match (our own looped-back frames on udp_multicast), with matching frames
    # still queued behind it: a caller draining the socket stopped early. The port filters
    # those itself (BusPort.recv), passing over what does not match without ending the wait.
    kwargs: dict = {"interface": interface, "channel": channel,
                    "can_filters": filters if interface == "socketcan" else None}
    if interface == "virtual":
        kwargs["receive_own_messages"] = False
    if interface == "socketcan":
        if link_down(channel):
            raise OSError(errno.ENETDOWN, f"{channel} is down")
        kwargs["receive_own_messages"] = echo
        kwargs["fd"] = True
    if interface == "udp_multicast":
        kwargs["port"] = port
    bus = can.Bus(**kwargs)
    if receive_buffer or interface == "socketcan":
        _raise_receive_buffer(bus, receive_buffer or RCVBUF_BYTES)
    return bus


def matches(msg: can.Message, filters: list[dict] | None) -> bool:
    """python-can's filter rule: an ID passes a filter when it agrees with can_id under
    can_mask (and in its extended flag, where the filter gives one); no filters pass all."""
    if not filters:
        return True
    return any((msg.arbitration_id & f["can_mask"]) == (f["can_id"] & f["can_mask"])
               and f.get("extended", msg.is_extended_id) == msg.is_extended_id for f in filters)


def passes(filters: list[dict] | None) -> Callable[[can.Message], bool]:
    """matches() with `filters` bound: for filters that each name one ID (a full mask and its
    extended flag, as the codec's do), a set look-up; the port asks it of every frame."""
    full = {False: 0x7FF, True: 0x1FFFFFFF}
    if filters and all(isinstance(f.get("extended"), bool) and f["can_mask"] == full[f["extended"]] for f in filters):
        ids = frozenset((f["can_id"] & f["can_mask"], f["extended"]) for f in filters)
        return lambda msg: (msg.arbitration_id, msg.is_extended_id) in ids
    return lambda msg: matches(msg, filters)


def link_down(channel: str) -> bool:
    """True if the network interface exists and is administratively down (`ip link set ... down`).
    No such interface, or no sysfs to ask: False, and opening it says what is wrong."""
    try:
        with open(f"{SYS_NET}/{channel}/flags") as f:
            flags = int(f.read(), 16)
    except (OSError, ValueError):
        return False
    return not flags & IFF_UP


def interface_problems(interface: str, channel: str) -> tuple[list[str], list[str]]:
    """(errors, warnings) about a bus before it is opened. A SocketCAN channel that does not
    exist yet is a warning: the service waits for it (a USB adapter plugged in later, vcan0
    made by networkd after the service started)."""
    errors, warnings = [], []
    if interface not in INTERFACES or interface not in can.interfaces.VALID_INTERFACES:
        errors.append(f"interface {interface!r}: not one the service runs on; one of {', '.join(INTERFACES)}")
        return errors, warnings
    if interface == "socketcan":
        import socket

        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        except OSError as exc:
            warnings.append(f"channel {channel!r}: this kernel has no SocketCAN ({exc.strerror}); the service will "
                            f"wait for it, bus down")
        else:
            if not os.path.exists(f"{SYS_NET}/{channel}"):
                warnings.append(f"channel {channel!r}: no such interface on this machine yet; the service will "
                                f"wait for it, bus down")
    return errors, warnings


def _raise_receive_buffer(bus, size: int) -> None:
    """SocketCAN names its socket; udp_multicast gives its descriptor only, and a duplicate of
    it is the same kernel socket (as bus.py reads its drop count)."""
    import socket

    sock = getattr(bus, "socket", None)
    dup = None
    if sock is None:
        try:
            sock = dup = socket.socket(fileno=os.dup(bus.fileno()))
        except (AttributeError, NotImplementedError, OSError, TypeError):
            return
    try:
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, size)
                return
            except OSError:
                continue
    finally:
        if dup is not None:
            dup.close()

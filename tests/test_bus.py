"""The bus port survives a lost interface; the recorder writes logs python-can reads back."""
import time

import can
import pytest

import ptdamp.drivers.bus as busmod
import ptdamp.drivers.open_bus as openmod
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.record import read_log


class FlakyBus(can.BusABC):
    """A python-can bus whose sends fail with a vanished interface while `gone` is set."""

    gone = False
    opened = 0

    def __init__(self, channel=None, **kw):
        super().__init__(channel=channel, **kw)
        FlakyBus.opened += 1

    full = ""  # why sends fail with the interface still there: "ENOBUFS" (a full queue) or "timeout"
    waited: list = []  # the timeout of each send that went out
    broken_shutdown = False

    def send(self, msg, timeout=None):
        if FlakyBus.gone:
            raise can.CanOperationError("interface vanished") from OSError(19, "No such device")
        if FlakyBus.full == "ENOBUFS":
            raise can.CanOperationError("Transmit buffer full") from OSError(105, "No buffer space available")
        if FlakyBus.full == "timeout":  # python-can's udp_multicast: the socket not writable in time
            raise can.CanTimeoutError()
        if FlakyBus.full == "busy" and not timeout:  # writable only after a wait
            raise can.CanOperationError("failed to send via socket") from BlockingIOError(11, "Resource unavailable")
        FlakyBus.waited.append(timeout)

    def shutdown(self):
        super().shutdown()
        if FlakyBus.broken_shutdown:
            raise OSError(9, "Bad file descriptor")

    def _recv_internal(self, timeout):
        if FlakyBus.gone:
            raise can.CanOperationError("recv failed") from OSError(100, "Network is down")
        return None, False


@pytest.fixture
def flaky(monkeypatch):
    FlakyBus.gone, FlakyBus.opened, FlakyBus.full, FlakyBus.broken_shutdown = False, 0, "", False
    FlakyBus.waited = []

    def fake_open(interface, channel, filters=None, port=0, echo=False, receive_buffer=None):
        if FlakyBus.gone:
            raise OSError(19, "No such device")
        return FlakyBus(channel)

    monkeypatch.setattr(busmod, "open_bus", fake_open)
    clock = {"t": 0.0}
    port = BusPort("socketcan", "can0", clock=lambda: clock["t"])
    return port, clock


def test_send_errors_are_counted_and_the_interface_reopened_with_backoff(flaky):
    port, clock = flaky
    assert port.open() and port.send(Frame(0x140, bytes(8)))
    FlakyBus.gone = True
    assert not port.send(Frame(0x140, bytes(8)))
    assert not port.up and port.stats.send_errors == 1
    tries = FlakyBus.opened
    for step in range(40):  # 2 s of a loop that keeps sending while the interface is away
        clock["t"] += 0.05
        port.send(Frame(0x140, bytes(8)))
        port.recv(0.0)
    assert FlakyBus.opened == tries  # it never opened while the device was gone
    assert port.stats.send_errors == 1 + 40
    assert port.stats.send_failures == {"ENODEV": 1, "down": 40}  # what failed, and why
    FlakyBus.gone = False
    clock["t"] += 2.0  # past the largest back-off
    assert port.send(Frame(0x140, bytes(8)))
    assert port.up and port.stats.reopens == 1 and port.stats.down_since is None


@pytest.mark.parametrize("cause", ["ENOBUFS", "timeout"])
def test_a_full_transmit_queue_is_counted_but_does_not_take_the_port_down(flaky, cause):
    """ENOBUFS, or a send that timed out, means frames are lost now, not that the interface is
    gone: reopening would only add an outage, so the port stays up and the loop goes on."""
    port, clock = flaky
    port.open()
    FlakyBus.full = cause
    assert not any(port.send(Frame(0x140, bytes(8))) for _ in range(5))
    assert port.stats.send_errors == 5 and port.up and FlakyBus.opened == 1
    assert port.stats.send_failures == {"ENOBUFS": 5} if cause == "ENOBUFS" else {"CanTimeoutError": 5}
    assert "Transmit buffer full" in port.stats.last_error or cause == "timeout"
    FlakyBus.full = ""
    assert port.send(Frame(0x140, bytes(8))) and port.stats.reopens == 0


def test_a_send_goes_out_at_once_and_waits_for_the_socket_only_when_it_is_not_writable(flaky):
    """The answer path's send does not wait for the socket first (that costs a system call a
    bare echo does not make); a socket not writable at once still gets its SEND_WAIT."""
    port, clock = flaky
    port.open()
    assert port.send(Frame(0x140, bytes(8))) and FlakyBus.waited == [0.0]
    FlakyBus.full = "busy"
    assert port.send(Frame(0x140, bytes(8))) and FlakyBus.waited == [0.0, busmod.SEND_WAIT]
    assert port.stats.send_errors == 0 and port.stats.sent == 2


def test_a_port_whose_bus_fails_to_close_still_goes_down_and_comes_back(flaky):
    port, clock = flaky
    port.open()
    FlakyBus.gone = FlakyBus.broken_shutdown = True
    assert not port.send(Frame(0x140, bytes(8))) and not port.up
    FlakyBus.gone = FlakyBus.broken_shutdown = False
    clock["t"] += 1.0
    assert port.send(Frame(0x140, bytes(8))) and port.up and port.stats.reopens == 1


def test_an_unknown_interface_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown bus interface 'serial'"):
        openmod.open_bus("serial", "ttyS0")


class _Socket:
    def __init__(self, refuse):
        self.refuse, self.set = refuse, []

    def setsockopt(self, level, opt, value):
        if opt in self.refuse:
            raise OSError(1, "Operation not permitted")
        self.set.append((opt, value))


def test_the_receive_buffer_is_raised_with_force_where_allowed_else_as_far_as_the_limit_lets():
    import socket
    from types import SimpleNamespace

    as_root = SimpleNamespace(socket=_Socket(refuse=()))
    openmod._raise_receive_buffer(as_root, openmod.RCVBUF_BYTES)
    assert as_root.socket.set == [(openmod.SO_RCVBUFFORCE, openmod.RCVBUF_BYTES)]
    unprivileged = SimpleNamespace(socket=_Socket(refuse=(openmod.SO_RCVBUFFORCE,)))
    openmod._raise_receive_buffer(unprivileged, openmod.RCVBUF_BYTES)
    assert unprivileged.socket.set == [(socket.SO_RCVBUF, openmod.RCVBUF_BYTES)]
    openmod._raise_receive_buffer(SimpleNamespace(), 1 << 20)  # a bus with no socket of its own: nothing to do


def test_a_receive_buffer_asked_for_is_set_on_udp_multicast_through_its_descriptor():
    """The monitor's (service/monitor/server.py): udp_multicast names no socket, its descriptor is it."""
    import os
    import socket

    from ptdamp.sim.demo import free_udp_port

    def queue(bus):
        with socket.socket(fileno=os.dup(bus.fileno())) as s:
            return s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    port = free_udp_port()
    plain = openmod.open_bus("udp_multicast", "239.74.163.2", port=port)
    asked = openmod.open_bus("udp_multicast", "239.74.163.2", port=port, receive_buffer=8 << 20)
    try:
        assert queue(plain) < 8 << 20 <= queue(asked)  # Linux doubles what it is asked (socket(7))
    finally:
        plain.shutdown()
        asked.shutdown()


def test_receive_failure_takes_the_port_down_without_raising(flaky):
    port, clock = flaky
    port.open()
    FlakyBus.gone = True
    assert port.recv(0.0) is None
    assert port.stats.receive_errors == 1 and not port.up


def test_backoff_grows_and_is_capped(flaky):
    port, clock = flaky
    FlakyBus.gone = True
    gaps = []
    for _ in range(8):
        port.open()
        gaps.append(port._next_try - clock["t"])
        clock["t"] = port._next_try
    assert gaps[0] == BusPort.BACKOFF_MIN and gaps[-1] == BusPort.BACKOFF_MAX
    assert all(b >= a for a, b in zip(gaps, gaps[1:]))


def test_recorded_log_reads_back_with_python_can(tmp_path):
    path = tmp_path / "run.log"
    a = BusPort("virtual", "rec-test", record=str(path))
    b = BusPort("virtual", "rec-test")
    a.open(), b.open()
    returned = []
    for i in range(20):
        a.send(Frame(0x140, bytes([i] * 8)))
        returned.append(time.time())
        b.send(Frame(0x110, bytes([0xFF - i] * 8)))
    received = [a.recv(1.0) for _ in range(20)]
    a.close(), b.close()
    assert all(r is not None for r in received)
    back = list(can.LogReader(str(path)))
    assert len(back) == 40
    assert [bytes(m.data) for m in back if m.arbitration_id == 0x140] == [bytes([i] * 8) for i in range(20)]
    assert sum(1 for m in back if m.arbitration_id == 0x110 and m.is_rx) == 20
    # a sent frame is stamped no later than send() returned: never after a peer's answer to it
    sent_stamps = [m.timestamp for m in back if m.arbitration_id == 0x140]
    assert all(stamp <= after for stamp, after in zip(sent_stamps, returned))
    # and the project's own reader gives the same frames, in order
    frames = list(read_log(str(path)))
    assert [(f.arbitration_id, f.data) for f in frames] == [(m.arbitration_id, bytes(m.data)) for m in back]


def test_the_record_goes_to_the_kernel_at_the_first_wait_once_due_and_never_in_a_drain(tmp_path):
    """What a SIGKILL leaves of a record is what the process had handed to the kernel. The port
    hands it over when its owner waits for the bus (recv with a timeout) and FLUSH_EVERY has
    passed since the last time; a drain (recv(0.0), where a trigger may be next) never does.
    The lines it hands over read back with their absolute stamps."""
    from ptdamp.drivers.record import FLUSH_EVERY

    path, clock = tmp_path / "run.log", {"t": 0.0}
    a = BusPort("virtual", "flush-test", record=str(path), clock=lambda: clock["t"])
    b = BusPort("virtual", "flush-test")
    a.open(), b.open()

    def on_disk() -> list[float]:
        return [m.timestamp for m in can.LogReader(str(path))]

    for i in range(5):
        b.send(Frame(0x110, bytes([i] * 8)))
    got = [a.recv(0.0) for _ in range(5)]
    clock["t"] = FLUSH_EVERY * 0.99
    assert a.recv(0.001) is None and on_disk() == []  # waited, but not due
    clock["t"] = FLUSH_EVERY
    assert a.recv(0.0) is None and on_disk() == []  # due, but a drain
    assert a.recv(0.001) is None
    assert on_disk() == [f.timestamp for f in got] and all(t > 1.7e9 for t in on_disk())
    b.send(Frame(0x110, bytes(8)))
    a.recv(0.0)
    clock["t"] = 1.99 * FLUSH_EVERY
    a.recv(0.001)
    assert len(on_disk()) == 5  # the interval counts from the last flush
    a.close(), b.close()
    assert len(on_disk()) == 6


def test_a_socketcan_channel_that_is_down_is_not_opened_so_an_outage_costs_one_reopen(tmp_path, monkeypatch):
    """The kernel binds a raw socket to a downed interface and fails its first receive with
    ENETDOWN: opened anyway, the port would flap (a reopen and a receive error per back-off
    step). The port asks the interface's flags first, before python-can is touched."""
    (tmp_path / "vcan9").mkdir()
    flags = tmp_path / "vcan9" / "flags"
    flags.write_text("0x80\n")  # IFF_NOARP, not IFF_UP: `ip link set vcan9 down`
    monkeypatch.setattr(openmod, "SYS_NET", str(tmp_path))
    opened = []
    monkeypatch.setattr(openmod.can, "Bus", lambda **kw: opened.append(kw) or FlakyBus(kw["channel"]))
    clock = {"t": 0.0}
    port = BusPort("socketcan", "vcan9", clock=lambda: clock["t"])
    for _ in range(10):
        assert not port.open()
        clock["t"] = port._next_try
    assert opened == [] and "vcan9 is down" in port.stats.last_error
    flags.write_text("0x81\n")  # `ip link set vcan9 up`
    assert port.open() and port.up
    assert port.stats.reopens == 1 and opened[0]["fd"] is True  # FD frames reach the codec, to be refused


def test_candump_logs_read_back_with_their_fd_and_extended_frames_marked(tmp_path):
    """`candump -L` holds whatever was on the bus: classic, extended and FD frames."""
    log = tmp_path / "candump.log"
    log.write_text("(1797220971.000001) vcan0 110#25037B0000000000\n"
                   "(1797220971.000002) vcan0 00000120#11\n"
                   "(1797220971.000003) vcan0 123##1" + "ab" * 64 + "\n")
    frames = list(read_log(str(log)))
    assert [(f.arbitration_id, f.is_extended_id, f.is_fd, len(f.data)) for f in frames] == [
        (0x110, False, False, 8), (0x120, True, False, 1), (0x123, False, True, 64)]
    assert frames[0].timestamp == pytest.approx(1797220971.000001, abs=1e-7)


def test_an_fd_frame_is_recorded_as_fd(tmp_path):
    from ptdamp.drivers.record import Recorder

    rec = Recorder(str(tmp_path / "run.log"))
    rec.write(Frame(0x110, bytes(range(64)), 1.0, is_fd=True), rx=True)
    rec.close()
    (back,) = read_log(str(tmp_path / "run.log"))
    assert back.is_fd and back.data == bytes(range(64))


@pytest.mark.parametrize("suffix", [".mf4", ".blf", ".asc"])
def test_a_finished_record_exports_to_the_formats_a_crash_would_spoil_frame_for_frame(tmp_path, suffix, capsys):
    """`ptdamp export`: what a live record cannot be (drivers/record.py) is made from a finished
    one, and reads back as the same frames: IDs, data, FD and extended flags, direction, times
    (ASC's relative to its first frame, as python-can reads them)."""
    from ptdamp import cli
    from ptdamp.drivers.record import Recorder

    frames = [(Frame(0x110, bytes([i] * 8), 1797917624.123456 + i * 1e-3), True) for i in range(20)]
    frames += [(Frame(0x140, bytes([9] * 8), 1797917624.2, False), False),
               (Frame(0x18FEF100, bytes(range(8)), 1797917624.201001, True), True),
               (Frame(0x123, bytes(range(64)), 1797917624.202, False, is_fd=True), True)]
    live = tmp_path / "run.log"
    rec = Recorder(str(live))
    for frame, rx in frames:
        rec.write(frame, rx)
    rec.close()
    out = tmp_path / f"run{suffix}"
    assert cli.main(["export", str(live), "--to", str(out)]) == 0
    assert f"{len(frames)} frames written" in capsys.readouterr().out
    back = list(can.LogReader(str(out)))
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_fd, m.is_rx) for m in back] == [
        (f.arbitration_id, f.data, f.is_extended_id, f.is_fd, rx) for f, rx in frames]
    t0 = frames[0][0].timestamp if suffix == ".asc" else 0.0
    assert max(abs(m.timestamp - (f.timestamp - t0)) for m, (f, _) in zip(back, frames)) < 1e-6


def test_an_export_it_cannot_write_says_why_before_it_touches_the_log(tmp_path, monkeypatch):
    from ptdamp import cli
    from ptdamp.drivers import record

    live = tmp_path / "run.log"
    live.write_text("(1797917624.000001) vcan0 110#00\n")
    with pytest.raises(SystemExit, match="no log format for .pcap"):
        cli.main(["export", str(live), "--to", str(tmp_path / "run.pcap")])
    with pytest.raises(SystemExit, match="is the log itself"):
        cli.main(["export", str(live), "--to", str(live)])
    monkeypatch.setattr(record.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(SystemExit, match=r"pip install 'ptdamp\[mf4\]'"):
        cli.main(["export", str(live), "--to", str(tmp_path / "run.mf4")])
    assert live.read_text() == "(1797917624.000001) vcan0 110#00\n"


def test_a_recorder_refuses_a_format_a_crash_spoils(tmp_path):
    from ptdamp.drivers.record import Recorder

    with pytest.raises(ValueError, match="a live record is a candump log"):
        Recorder(str(tmp_path / "run.blf"))


class EchoBus(can.BusABC):
    """SocketCAN with receive_own_messages: every frame sent comes back to the sender's socket."""

    def __init__(self, channel=None, **kw):
        super().__init__(channel=channel, **kw)
        self.queue: list[can.Message] = []

    def send(self, msg, timeout=None):
        self.queue.append(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, timestamp=time.time()))

    def _recv_internal(self, timeout):
        return (self.queue.pop(0) if self.queue else None), False


def test_the_last_frames_sent_are_in_the_record_when_the_port_closes(tmp_path, monkeypatch):
    """Recording on SocketCAN, a sent frame is logged from its echo; the service's off command
    at stop is its last frame, and closing without reading its echo left it out of the log."""
    monkeypatch.setattr(busmod, "open_bus", lambda *a, **kw: EchoBus("can0"))
    port = BusPort("socketcan", "can0", filters=[], record=str(tmp_path / "run.log"), tx_ids=(0x140,))
    assert port.open() and port.echo
    port.send(Frame(0x140, bytes([1] * 8)))
    port.send(Frame(0x140, bytes([0] * 8)))
    port.close()
    assert [f.data[0] for f in read_log(str(tmp_path / "run.log"))] == [1, 0]


# --- frames the kernel dropped on the receive queue -------------------------------------------
def _overflowed_udp_socket(frames: int = 400):
    """A UDP socket on loopback with a small receive buffer and more datagrams sent to it than
    the buffer holds: the kernel drops the rest, and counts them (sk_drops)."""
    import socket

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    rx.bind(("127.0.0.1", 0))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for _ in range(frames):
            tx.sendto(bytes(16), rx.getsockname())
    return rx


def test_the_kernels_drop_count_of_a_socket_is_read_with_so_meminfo():
    rx = _overflowed_udp_socket()
    try:
        dropped = busmod.socket_drops(rx)
        if dropped is None:
            pytest.skip("this kernel has no SO_MEMINFO (Linux < 4.12)")
        assert 0 < dropped < 400
        rx.recv(64)  # reading does not change the count; it only makes room
        assert busmod.socket_drops(rx) == dropped
    finally:
        rx.close()
    assert busmod.socket_drops(rx) is None  # a closed socket: nothing to tell, no exception


def test_python_can_socketcan_has_room_for_its_timestamp_only_so_so_rxq_ovfl_would_be_cut_off():
    """Why the port does not set SO_RXQ_OVFL on python-can's socket (docs/bus.md): its recvmsg()
    asks for ancillary room for one struct timespec, the kernel puts the timestamp first and
    truncates the drop count away (MSG_CTRUNC). If python-can makes room one day, look again."""
    import socket

    from can.interfaces.socketcan import socketcan

    assert socketcan.RECEIVED_ANCILLARY_BUFFER_SIZE == socket.CMSG_SPACE(socketcan.RECEIVED_TIMESTAMP_STRUCT.size)
    assert not hasattr(socketcan.constants, "SO_RXQ_OVFL")


class SocketBus(FlakyBus):
    """A SocketCAN-like bus that names its receive socket, as python-can's does (`bus.socket`)."""

    sockets: list = []

    def __init__(self, channel=None, **kw):
        super().__init__(channel=channel, **kw)
        self.socket = SocketBus.sockets.pop(0)


def test_the_port_counts_kernel_drops_over_reopens_and_hands_out_each_once(flaky, monkeypatch):
    port, clock = flaky
    first, second = _overflowed_udp_socket(), _overflowed_udp_socket()
    try:
        if busmod.socket_drops(first) is None:
            pytest.skip("this kernel has no SO_MEMINFO (Linux < 4.12)")
        SocketBus.sockets = [first, second]
        monkeypatch.setattr(busmod, "open_bus", lambda *a, **kw: SocketBus("can0"))
        # a socket opened on an already-overflowed queue: what it dropped before the port took it
        # is not the port's, so the count starts from its reading at open
        assert port.open() and port.stats.kernel_drops_available
        assert port.take_dropped() == 0
        with socket_sender() as send:
            send(first, 50)  # the queue is still full: all 50 dropped
        assert port.take_dropped() == 50 and port.take_dropped() == 0
        FlakyBus.gone = True
        assert not port.send(Frame(0x140, bytes(8))) and not port.up  # the port closes that socket
        FlakyBus.gone = False
        clock["t"] += 1.0
        assert port.open() and port.stats.reopens == 1
        with socket_sender() as send:
            send(second, 7)
        assert port.take_dropped() == 7
        assert port.stats.kernel_dropped == 57
    finally:
        first.close(), second.close()


class socket_sender:
    def __enter__(self):
        import socket

        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def send(to, n):
            for _ in range(n):
                self.tx.sendto(bytes(16), to.getsockname())
        return send

    def __exit__(self, *exc):
        self.tx.close()


def test_a_virtual_bus_cannot_tell_kernel_drops():
    port = BusPort("virtual", "drops-test")
    assert port.open()
    assert port.take_dropped() == 0 and not port.stats.kernel_drops_available
    port.close()


def test_udp_multicast_drops_are_read_from_its_socket_and_the_duplicate_closed_with_it():
    """udp_multicast gives its socket's descriptor only: the port reads the count through a
    duplicate of it, and closes that with the bus (else the socket would live on, and fill)."""
    from ptdamp.sim.demo import free_udp_port

    n = free_udp_port()
    quiet, loud = BusPort("udp_multicast", "239.74.163.9", None, n), BusPort("udp_multicast", "239.74.163.9", None, n)
    assert quiet.open() and loud.open()
    try:
        if not quiet.stats.kernel_drops_available:
            pytest.skip("this kernel has no SO_MEMINFO (Linux < 4.12)")
        dup = quiet._drops_sock
        assert dup.fileno() != quiet._bus.fileno()
        for _ in range(3000):  # a burst, never read by `quiet`: far past its default receive buffer
            loud.send(Frame(0x110, bytes(8)))
        assert quiet.take_dropped() > 0
        assert quiet.take_dropped() == 0
    finally:
        quiet.close(), loud.close()
    assert dup.fileno() == -1 and quiet._drops_sock is None  # closed with the bus


@pytest.mark.parametrize("interface", ["udp_multicast", "virtual"])
def test_draining_with_a_zero_timeout_passes_over_frames_the_filters_refuse(interface):
    """python-can filters these interfaces in software, and its recv(timeout=0) returned None at
    the first queued frame that did not match, with matching ones queued behind it: the
    daemon's drain after a reload stopped at its own looped-back trace frames and answered
    the triggers behind them on a stale sample (fallback, tests/test_daemon.py's SIGHUP test)."""
    from ptdamp.sim.demo import free_udp_port

    channel = "239.74.163.10" if interface == "udp_multicast" else "filters"
    n = free_udp_port()
    rx = BusPort(interface, channel, [{"can_id": 0x110, "can_mask": 0x7FF, "extended": False}], n)
    tx = BusPort(interface, channel, None, n)
    assert rx.open() and tx.open()
    try:
        for fid in (0x160, 0x161, 0x110, 0x162, 0x110, 0x110):
            assert tx.send(Frame(fid, bytes(8)))
        time.sleep(0.2)
        got = []
        while (frame := rx.recv(0.0)) is not None:
            got.append(frame.arbitration_id)
        assert got == [0x110] * 3
    finally:
        rx.close()
        tx.close()


def test_the_filter_rule_is_python_cans():
    f = [{"can_id": 0x110, "can_mask": 0x7F0, "extended": False}]
    assert openmod.matches(can.Message(arbitration_id=0x11F, is_extended_id=False), f)
    assert not openmod.matches(can.Message(arbitration_id=0x120, is_extended_id=False), f)
    assert not openmod.matches(can.Message(arbitration_id=0x110, is_extended_id=True), f)
    assert openmod.matches(can.Message(arbitration_id=0x7FF, is_extended_id=True), None)


@pytest.mark.parametrize("filters", [
    [{"can_id": 0x110, "can_mask": 0x7FF, "extended": False}, {"can_id": 0x120, "can_mask": 0x7FF, "extended": False},
     {"can_id": 0x18FEF100, "can_mask": 0x1FFFFFFF, "extended": True}],  # each names one ID: a set look-up
    [{"can_id": 0x110, "can_mask": 0x7F0, "extended": False}],  # a range
    [{"can_id": 0x110, "can_mask": 0x7FF}],  # no extended flag: either kind
    [{"can_id": 0x0CF00400, "can_mask": 0x03FFFF00, "extended": True}, {"can_id": 0x110, "can_mask": 0x7FF, "extended": False}],
    None,
])
def test_the_ports_filter_test_is_the_filter_rule(filters):
    """What BusPort.recv asks of every frame (passes), against matches() over every standard ID
    and a spread of extended ones, in both kinds."""
    test = openmod.passes(filters)
    ids = [*range(0x800), *range(0x18FEF000, 0x18FEF200), *range(0x0CF00000, 0x1FFFFFFF, 0x10001)]
    for fid in ids:
        for ext in (False, True) if fid < 0x800 else (True,):
            msg = can.Message(arbitration_id=fid, is_extended_id=ext)
            assert test(msg) == openmod.matches(msg, filters), (hex(fid), ext)


def test_only_a_kernel_filtered_port_not_echoing_its_own_frames_drops_only_frames_it_consumes(tmp_path):
    assert BusPort("socketcan", "vcan0", []).drops_are_consumed
    assert not BusPort("socketcan", "vcan0", [], record=str(tmp_path / "r.log")).drops_are_consumed
    assert not BusPort("udp_multicast", "239.74.163.2", []).drops_are_consumed

"""The bus port survives a lost interface; the recorder writes logs python-can reads back."""
import time

import can
import pytest

import ptdamp.drivers.bus as busmod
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

    full = False  # the transmit queue is full (ENOBUFS), the interface still there
    broken_shutdown = False

    def send(self, msg, timeout=None):
        if FlakyBus.gone:
            raise can.CanOperationError("interface vanished") from OSError(19, "No such device")
        if FlakyBus.full:
            raise can.CanOperationError("Transmit buffer full") from OSError(105, "No buffer space available")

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
    FlakyBus.gone, FlakyBus.opened, FlakyBus.full, FlakyBus.broken_shutdown = False, 0, False, False

    def fake_open(interface, channel, filters=None, port=0, echo=False):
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


def test_a_full_transmit_queue_is_counted_but_does_not_take_the_port_down(flaky):
    """ENOBUFS means frames are lost now, not that the interface is gone: reopening would only
    add an outage, so the port stays up and the loop goes on."""
    port, clock = flaky
    port.open()
    FlakyBus.full = True
    assert not any(port.send(Frame(0x140, bytes(8))) for _ in range(5))
    assert port.stats.send_errors == 5 and port.up and FlakyBus.opened == 1
    assert port.stats.send_failures == {"ENOBUFS": 5}
    assert "Transmit buffer full" in port.stats.last_error
    FlakyBus.full = False
    assert port.send(Frame(0x140, bytes(8))) and port.stats.reopens == 0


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
        busmod.open_bus("serial", "ttyS0")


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
    busmod._raise_receive_buffer(as_root)
    assert as_root.socket.set == [(busmod.SO_RCVBUFFORCE, busmod.RCVBUF_BYTES)]
    unprivileged = SimpleNamespace(socket=_Socket(refuse=(busmod.SO_RCVBUFFORCE,)))
    busmod._raise_receive_buffer(unprivileged)
    assert unprivileged.socket.set == [(socket.SO_RCVBUF, busmod.RCVBUF_BYTES)]
    busmod._raise_receive_buffer(SimpleNamespace())  # a bus with no socket of its own: nothing to do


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


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_recorded_log_reads_back_with_python_can(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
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


def test_a_socketcan_channel_that_is_down_is_not_opened_so_an_outage_costs_one_reopen(tmp_path, monkeypatch):
    """The kernel binds a raw socket to a downed interface and fails its first receive with
    ENETDOWN: opened anyway, the port would flap (a reopen and a receive error per back-off
    step). The port asks the interface's flags first, before python-can is touched."""
    (tmp_path / "vcan9").mkdir()
    flags = tmp_path / "vcan9" / "flags"
    flags.write_text("0x80\n")  # IFF_NOARP, not IFF_UP: `ip link set vcan9 down`
    monkeypatch.setattr(busmod, "SYS_NET", str(tmp_path))
    opened = []
    monkeypatch.setattr(busmod.can, "Bus", lambda **kw: opened.append(kw) or FlakyBus(kw["channel"]))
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

    rec = Recorder(str(tmp_path / "run.blf"))
    rec.write(Frame(0x110, bytes(range(64)), 1.0, is_fd=True), rx=True)
    rec.close()
    (back,) = read_log(str(tmp_path / "run.blf"))
    assert back.is_fd and back.data == bytes(range(64))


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

"""The bus port survives a lost interface; the recorder writes logs python-can reads back."""
import time

import can
import pytest

import ptdamp.drivers.bus as busmod
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.bus import BusPort


class FlakyBus(can.BusABC):
    """A python-can bus whose sends fail with a vanished interface while `gone` is set."""

    gone = False
    opened = 0

    def __init__(self, channel=None, **kw):
        super().__init__(channel=channel, **kw)
        FlakyBus.opened += 1

    def send(self, msg, timeout=None):
        if FlakyBus.gone:
            raise can.CanOperationError("interface vanished") from OSError(19, "No such device")

    def _recv_internal(self, timeout):
        if FlakyBus.gone:
            raise can.CanOperationError("recv failed") from OSError(100, "Network is down")
        return None, False


@pytest.fixture
def flaky(monkeypatch):
    FlakyBus.gone, FlakyBus.opened = False, 0

    def fake_open(interface, channel, filters=None, port=0):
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
    FlakyBus.gone = False
    clock["t"] += 2.0  # past the largest back-off
    assert port.send(Frame(0x140, bytes(8)))
    assert port.up and port.stats.reopens == 1 and port.stats.down_since is None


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

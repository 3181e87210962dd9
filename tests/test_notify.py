"""The sd_notify client: the right datagrams, and never a blocked caller."""
import socket
import threading

from ptdamp.service.notify import Notifier


def test_datagrams_reach_the_socket(tmp_path):
    path = str(tmp_path / "n.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    n = Notifier(path)
    n.send("READY=1", "STATUS=mode active")
    assert sock.recv(1024) == b"READY=1\nSTATUS=mode active"
    assert not Notifier("").enabled


def test_a_reader_that_never_reads_does_not_block_the_sender(tmp_path):
    path = str(tmp_path / "n.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    n = Notifier(path)
    t = threading.Thread(target=lambda: [n.send("WATCHDOG=1") for _ in range(200)], daemon=True)
    t.start()
    t.join(10.0)
    assert not t.is_alive(), "sendto blocked on a full datagram queue"
    assert n.dropped >= 200 - 20  # the queue holds net.unix.max_dgram_qlen (10 here)


def test_watchdog_interval_is_half_of_watchdog_usec(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    assert Notifier("").watchdog_interval() == 1.0
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert Notifier("").watchdog_interval() is None

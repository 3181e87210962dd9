"""The drivers' edge cases as plain calls in this process: what check-config and the echo do
through a subprocess elsewhere (tests/test_checks.py, bench/echo_floor.py), here where a
failing branch names itself."""
import copy
import os
import signal
import sys
import threading
import time
import uuid

import can
import pytest

from ptdamp import configs
from ptdamp.drivers import dbc, echo, open_bus
from ptdamp.drivers.codec import Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.record import record_problem


# --- the DBC -----------------------------------------------------------------------------------
def test_a_dbc_that_is_missing_or_not_a_dbc_is_refused_by_name():
    with pytest.raises(dbc.DbcError, match="no such file"):
        dbc.load_dbc("/nonexistent.dbc")
    with pytest.raises(dbc.DbcError, match="does not load"):
        dbc.load_dbc(configs.path("rig.toml"))


def test_a_signal_without_a_range_cannot_be_judged_and_is_let_through():
    sig = dbc.load_dbc().get_message_by_name("TorqueCommand").get_signal_by_name("Torque")
    assert dbc.unrepresentable(sig) is None  # the shipped one fits
    sig = copy.deepcopy(sig)  # the parsed DBC is shared by every codec (dbc.load_dbc)
    sig.minimum = None
    assert dbc.unrepresentable(sig) is None


def test_a_dbc_edited_on_disk_is_parsed_again(tmp_path):
    """The parsed DBC is cached per file as it is: a reload after an edit must see the edit."""
    path = tmp_path / "rig.dbc"
    text = configs.path("rig.dbc").read_text()
    path.write_text(text)
    assert dbc.load_dbc(path) is dbc.load_dbc(path)  # parsed once
    before = dbc.cycle_times(path)["BodyEncoder"]
    path.write_text(text.replace('BA_ "GenMsgCycleTime" BO_ 272 1;', 'BA_ "GenMsgCycleTime" BO_ 272 2;'))
    assert (before, dbc.cycle_times(path)["BodyEncoder"]) == (0.001, 0.002)


# --- where a record may go -------------------------------------------------------------------------
def test_record_places_refused_with_their_reason(tmp_path):
    assert "does not exist" in record_problem(str(tmp_path / "no" / "run.log"))
    assert "no log format for .pcap" in record_problem(str(tmp_path / "run.pcap"))
    (tmp_path / "dir.log").mkdir()
    assert "is a folder" in record_problem(str(tmp_path / "dir.log"))
    assert record_problem(str(tmp_path / "run.log")) is None and not (tmp_path / "run.log").exists()
    (tmp_path / "kept.log").write_text("")
    assert record_problem(str(tmp_path / "kept.log")) is None and (tmp_path / "kept.log").exists()


@pytest.mark.parametrize("name, why", [("run.blf", "start time only at close"), ("run.mf4", "only at stop"),
                                       ("run.asc", "relative to a start"), ("run.log.gz", "compressed stream"),
                                       ("run.csv", "csv writer is not one")])
def test_a_live_record_in_a_format_a_crash_spoils_is_refused_with_the_way_to_get_that_format(tmp_path, name, why):
    got = record_problem(str(tmp_path / name))
    assert why in got and "Record to run.log" in got and f"ptdamp export run.log --to {name}" in got, got
    assert not (tmp_path / name).exists()


def test_a_record_the_kernel_refuses_is_refused_even_where_the_permission_bits_allow_it():
    why = record_problem("/proc/run.log")
    assert why is not None and ("cannot be written" in why or "not writable" in why)


# --- the interface -----------------------------------------------------------------------------------
def test_a_link_is_down_only_when_sysfs_says_so(tmp_path, monkeypatch):
    monkeypatch.setattr(open_bus, "SYS_NET", str(tmp_path))
    for name, flags in (("up0", "0x1003"), ("down0", "0x1002"), ("odd0", "not hex")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "flags").write_text(flags)
    assert not open_bus.link_down("up0") and open_bus.link_down("down0")
    assert not open_bus.link_down("odd0") and not open_bus.link_down("missing0")


def test_interface_problems_name_an_unknown_interface_and_warn_of_a_missing_channel(tmp_path, monkeypatch):
    errors, warnings = open_bus.interface_problems("pcan", "x")
    assert errors and "not one the service runs on" in errors[0] and not warnings

    class FakeSocket:  # a kernel with SocketCAN, and sysfs without the channel
        def __init__(self, *args):
            pass

        def close(self):
            pass

    import socket
    monkeypatch.setattr(socket, "socket", FakeSocket)
    monkeypatch.setattr(open_bus, "SYS_NET", str(tmp_path))
    errors, warnings = open_bus.interface_problems("socketcan", "can7")
    assert not errors and "no such interface on this machine yet" in warnings[0]
    (tmp_path / "can7").mkdir()
    assert open_bus.interface_problems("socketcan", "can7") == ([], [])


# --- the bare echo, in this process -------------------------------------------------------------------
def test_the_echo_answers_each_trigger_with_its_event_and_stops_on_sigterm(monkeypatch):
    channel = f"echo-{uuid.uuid4().hex[:8]}"
    monkeypatch.setattr(sys, "argv", ["echo", "--interface", "virtual", "--channel", channel])
    codec = Codec(("torque_command",), ("crank_trigger",))
    heard = []
    before = signal.getsignal(signal.SIGTERM)

    def rig():
        bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            time.sleep(0.3)  # the echo opens its bus
            for event in (7, 200):
                frame = codec.encode("CrankTrigger", {"CrankAngle": 0.0, "EngineSpeed": 800.0, "LatchDelay": 0.002,
                                                      "Event": event})
                bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))
                msg = bus.recv(2.0)
                if msg is not None:
                    heard.append(codec.decode_any(Frame.of(msg))[1]["Event"])
        finally:
            bus.shutdown()
            os.kill(os.getpid(), signal.SIGTERM)

    peer = threading.Thread(target=rig)
    peer.start()
    try:
        echo.main()  # returns once the SIGTERM has been handled
    finally:
        peer.join(5)
        signal.signal(signal.SIGTERM, before)
    assert heard == [7, 200]

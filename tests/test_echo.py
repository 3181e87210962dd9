"""The echo floor answers triggers with commands the rig takes, over a real bus between two
processes: in order, each naming its trigger's Event, with a valid CRC and counter."""
import subprocess
import sys

import pytest

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.codec import RIG_RX, RIG_TX, Codec
from ptdamp.drivers.echo import replies, whole_byte
from ptdamp.drivers.messages import CommandSample
from ptdamp.sim.demo import free_udp_port


def test_each_trigger_gets_a_command_for_its_event_that_the_rig_accepts():
    port = free_udp_port()
    echo = subprocess.Popen([sys.executable, "-m", "ptdamp.drivers.echo", "--port", str(port)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == "echoing"
        rig = BusPort("udp_multicast", "239.74.163.2", None, port)
        assert rig.open()
        codec = Codec(RIG_RX, RIG_TX)
        got = []
        for event in range(250, 256 + 6):  # across the Event's wrap, so across the counter's too
            rig.send(codec.encode("CrankTrigger", {"CrankAngle": 10.0, "EngineSpeed": 2000.0,
                                                   "LatchDelay": 0.002, "Event": event % 256}))
            while (frame := rig.recv(2.0)) is not None:
                sample = codec.decode(frame)
                if isinstance(sample, CommandSample):
                    got.append((sample.event, sample.mode, sample.torque))
                    break
        rig.close()
    finally:
        echo.terminate()
        echo.wait(10)
    assert got == [(e % 256, 1, 0.0) for e in range(250, 262)]
    assert sum(codec.rejected.values()) == 0, codec.rejected


def test_the_table_cycles_every_counter_and_the_event_byte_is_found_or_refused():
    table = replies()
    assert len(table) == 256 and len({data[1] & 0x0F for data in table.values()}) == 16

    class Sig:
        name, start, length, byte_order = "Event", 56, 8, "little_endian"

    assert whole_byte(Sig) == 7
    Sig.start = 52
    with pytest.raises(ValueError, match="does not fill one byte"):
        whole_byte(Sig)

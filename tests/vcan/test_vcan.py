"""The service and the virtual rig on a real SocketCAN vcan0 (kernel receive timestamps).

These run wherever vcan0 exists: inside User-Mode Linux via tests/vcan/run.sh (as CI does),
on a rig PC, or on a laptop with `ip link add dev vcan0 type vcan`. Elsewhere they skip.
"""
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(),
                                 reason="no vcan0 here: run tests/vcan/run.sh (User-Mode Linux) or create one")]


def test_kernel_receive_timestamps_are_on_the_wall_clock():
    from ptdamp.drivers.bus import BusPort
    from ptdamp.drivers.frame import Frame

    a, b = BusPort("socketcan", "vcan0"), BusPort("socketcan", "vcan0")
    assert a.open() and b.open()
    sent = time.time()
    a.send(Frame(0x110, bytes(8)))
    frame = b.recv(1.0)
    a.close(), b.close()
    assert frame is not None and frame.arbitration_id == 0x110
    assert 0.0 <= frame.timestamp - sent < 0.05  # the kernel stamped it, on time.time()'s clock


@pytest.mark.parametrize("plant", ["nominal", "all_three"])
def test_service_and_rig_on_vcan0(tmp_path, plant):
    from ptdamp.service.config import Config
    from ptdamp.sim import demo

    cfg = Config()
    rep = demo.run_over_bus(cfg, "six_rule", plant, tmp_path / "run.blf", tmp_path,
                            interface="socketcan", channel="vcan0")
    offline = demo.offline(cfg, "six_rule", plant, rep.controller_tick_phase)
    print(f"vcan0 {plant}: {rep.line()}; round trip {rep.answer_rtt_us}; offline {offline:.4f}")
    assert rep.updates + rep.missed >= 150
    # one guest CPU runs rig, service and kernel: a late answer may miss now and then
    assert rep.missed <= 2, rep.line()
    assert sum(rep.rejected.values()) == 0
    assert abs(rep.e2 - offline) <= 0.10 * offline, (rep.e2, offline, rep.line())

"""The systemd units: systemd-analyze verify accepts them, and they say what the service needs."""
import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNITS = Path(__file__).resolve().parents[1] / "systemd"


def _parse(name: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(UNITS / name)
    return cp


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify_accepts_the_units(tmp_path):
    # verify checks that ExecStart exists: point it at this venv's ptdamp instead of /opt
    ptdamp = Path(sys.executable).with_name("ptdamp")
    assert ptdamp.exists()
    for unit in ("ptdamp.service", "ptdamp-sim.service"):
        text = (UNITS / unit).read_text().replace("/opt/ptdamp/venv/bin/ptdamp", str(ptdamp))
        (tmp_path / unit).write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", "ptdamp.service", "ptdamp-sim.service"],
                       cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr.strip() == "" and r.stdout.strip() == "", r.stderr


def test_the_service_unit_says_what_the_daemon_needs():
    svc = _parse("ptdamp.service")["Service"]
    assert svc["Type"] == "notify"
    assert svc["ExecStart"].endswith("ptdamp run --config /etc/ptdamp/rig.toml")
    assert "-HUP $MAINPID" in svc["ExecReload"]
    assert svc["Restart"] == "on-failure" and "WatchdogSec" in svc and svc["User"] == "ptdamp"
    assert svc["NoNewPrivileges"] == "yes" and svc["ProtectSystem"] == "strict"
    families = svc["RestrictAddressFamilies"].split()
    assert {"AF_CAN", "AF_INET", "AF_UNIX"} <= set(families)  # socketcan, udp_multicast, sd_notify
    assert "LimitRTPRIO" in svc and "LimitMEMLOCK" in svc
    unit = _parse("ptdamp.service")["Unit"]
    assert "StartLimitBurst" in unit and "StartLimitIntervalSec" in unit


def test_networkd_files_create_and_raise_vcan0():
    netdev = _parse("80-vcan0.netdev")["NetDev"]
    assert netdev["Kind"] == "vcan" and netdev["Name"] == "vcan0"
    assert _parse("80-vcan0.network")["Match"]["Name"] == "vcan0"

"""`ptdamp monitor` on input a person got wrong: one line saying what, exit 1, no traceback."""
import socket
import subprocess
import sys

import pytest


def monitor(*args, cwd=None):
    out = subprocess.run([sys.executable, "-m", "ptdamp.cli", "monitor", *args], capture_output=True, text=True,
                         timeout=60, cwd=cwd)
    assert out.returncode == 1, out
    assert "Traceback" not in out.stderr + out.stdout, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ptdamp"), out.stderr
    return lines[0]


def test_a_port_in_use():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        line = monitor("--listen", f"127.0.0.1:{port}")
    assert f"cannot listen on 127.0.0.1:{port}: Address already in use" in line and "--listen" in line


def test_a_bus_that_is_not_there(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[bus]\ninterface = "socketcan"\nchannel = "nosuch7"\n')
    line = monitor("--config", str(cfg), "--listen", "127.0.0.1:0")
    assert f"cannot open the bus socketcan:nosuch7 ({cfg} [bus])" in line


def test_a_dbc_that_does_not_load(tmp_path):
    (tmp_path / "rig.dbc").write_text('VERSION "broken"\nBO_ what\n')
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[bus]\ndbc = "rig.dbc"\n')
    line = monitor("--config", str(cfg), "--listen", "127.0.0.1:0")
    assert str(cfg) in line and "dbc" in line and "does not load" in line


@pytest.mark.parametrize("listen, says", [("10.20.30.40:8080", "needs --rig-network"),
                                          ("127.0.0.1:http", "expected HOST:PORT"),
                                          ("rig-pc:8080", "not an IP address")])
def test_an_address_it_will_not_serve(listen, says):
    assert says in monitor("--listen", listen)


def test_a_record_folder_it_cannot_write(tmp_path):
    assert "--record-dir" in monitor("--record-dir", str(tmp_path / "missing"), "--listen", "127.0.0.1:0")

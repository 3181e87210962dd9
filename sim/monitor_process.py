"""`ptdamp monitor` as a child process on a free port of loopback: the one way the tests and
the benches start it beside a run, as sim/service_process.py starts the service."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

from ptdamp.service.config import Config, to_toml

# headless Debian chromium as root, for the browser test and the page bench: without the
# background-networking flags its connections to the internet are refused by a closed
# network, many at a time
CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class MonitorProcess:
    def __init__(self, workdir: Path, cfg: Config, seconds: float = 8.0):
        self.workdir = Path(workdir)
        self.config = self.workdir / "monitor.toml"
        self.config.write_text(to_toml(cfg))
        self.err_path = self.workdir / "monitor.err"
        with open(self.err_path, "w") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "ptdamp.cli", "monitor", "--config", str(self.config),
                                          "--listen", "127.0.0.1:0", "--seconds", str(seconds),
                                          "--record-dir", str(self.workdir)],
                                         stdout=subprocess.PIPE, stderr=err, text=True)
        line = self.proc.stdout.readline()  # its first line names the page, or it has ended
        if not line.startswith("ptdamp monitor: http://"):
            raise RuntimeError(f"the monitor did not start: {line!r} {self.err_path.read_text()}")
        self.url = line.split()[2]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def state(self) -> dict:
        with urllib.request.urlopen(self.url + "api/state", timeout=10) as r:
            return json.load(r)

    def stop(self) -> int:
        """SIGTERM, as Ctrl-C or systemd ends it; its exit code."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()

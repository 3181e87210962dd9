"""`ptdamp run` as a child process, with a unix datagram socket standing in for systemd's
notify socket: the one way the demo, the tests and the benches start the real service.

The socket is read all the time on a thread, as systemd reads it: its queue holds only ten
datagrams, and a service whose STATUS= lines nobody reads would find its sends dropped.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from ptdamp.service.config import Config, to_toml

ROOT = Path(__file__).resolve().parents[1]


class ServiceProcess:
    def __init__(self, workdir: Path, config: str | Config, name: str = "ptdamp", watchdog_usec: int | None = None,
                 interpreter: list[str] | None = None):
        """`config` is a file's text or a Config; with `watchdog_usec` the service is told to
        send WATCHDOG=1 at least that often, as systemd's WatchdogSec does. `interpreter` is
        what runs `-m ptdamp.cli` (default: this Python), e.g. the soak's tracemalloc wrapper."""
        self.workdir = Path(workdir)
        self.config = self.workdir / f"{name}.toml"
        self.config.write_text(config if isinstance(config, str) else to_toml(config))
        self.notify_path = str(self.workdir / f"{name}.notify")
        if os.path.exists(self.notify_path):
            os.unlink(self.notify_path)
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(self.notify_path)
        self.notify.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []  # (monotonic time received, datagram)
        self.log_path = self.workdir / f"{name}.log"
        self.log = open(self.log_path, "w+")
        env = {**os.environ, "NOTIFY_SOCKET": self.notify_path}
        env.pop("WATCHDOG_PID", None)
        env.pop("WATCHDOG_USEC", None)
        if watchdog_usec:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
        self.proc = subprocess.Popen([*(interpreter or [sys.executable]), "-m", "ptdamp.cli", "run",
                                      "--config", str(self.config)],
                                     env=env, stdout=self.log, stderr=subprocess.STDOUT, cwd=ROOT)
        self._closing = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        while not self._closing:
            try:
                data = self.notify.recv(4096)
            except (socket.timeout, OSError):
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def drain(self) -> list[str]:
        return [m for _, m in list(self.messages)]

    def wait_for(self, needle: str, timeout: float, while_doing=None) -> bool:
        """True once a notify datagram contains `needle`; False at the timeout or if it exits."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if while_doing:
                while_doing()
            else:
                time.sleep(0.02)
            if any(needle in m for m in self.drain()):
                return True
            if self.proc.poll() is not None:
                return False
        return False

    def wait_running(self, timeout: float = 30.0) -> None:
        """Its loop sends STATUS= from the first tick on (READY needs the rig's encoder)."""
        if not self.wait_for("STATUS=", timeout):
            raise RuntimeError(f"the controller service did not start; see {self.log_path}")

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def log_text(self) -> str:
        self.log.flush()
        return self.log_path.read_text()

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, as systemctl stop sends it; SIGKILL if it has not exited within `timeout`."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self.close()
        return code

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
        if not self._closing:
            self._closing = True
            self._reader.join()
            self.notify.close()
            self.log.close()

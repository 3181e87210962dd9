"""`ptdamp monitor` as a child process on a free port of loopback, and pages on it without a
browser: the one way the tests and the benches start it beside a run, as
sim/service_process.py starts the service."""
from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

from ptdamp.service.config import Config, to_toml

# headless Debian chromium as root, for the browser test and the page bench: without the
# background-networking flags its connections to the internet are refused by a closed
# network, many at a time
CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class MonitorProcess:
    def __init__(self, workdir: Path, cfg: Config, seconds: float = 8.0, interpreter: list[str] | None = None):
        """`interpreter` runs `-m ptdamp.cli` (default: this Python), e.g. a bench's tracemalloc wrapper."""
        self.workdir = Path(workdir)
        self.config = self.workdir / "monitor.toml"
        self.config.write_text(to_toml(cfg))
        self.err_path = self.workdir / "monitor.err"
        with open(self.err_path, "w") as err:
            self.proc = subprocess.Popen([*(interpreter or [sys.executable]), "-m", "ptdamp.cli", "monitor",
                                          "--config", str(self.config),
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


async def page(url: str, kind: str, stop: asyncio.Event, seen: dict) -> None:
    """A page's websocket client, without a browser: a "reader" takes every update, a "slow" one
    an update each half second through a small socket queue, a "churn" one drops its connection
    every 3 s, mid-stream, and comes back. `seen` counts what it got."""
    import aiohttp

    seen.update(messages=0, bytes=0, dropped_told=0, reconnects=-1)
    async with aiohttp.ClientSession() as session:
        while not stop.is_set():
            async with session.ws_connect(url + "ws", heartbeat=None) as ws:
                began = time.monotonic()
                if kind == "slow":  # a browser's queue, not Linux's autotuned 32 MB one on loopback
                    ws._response.connection.transport.get_extra_info("socket").setsockopt(
                        socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)
                while not stop.is_set():
                    try:
                        msg = await asyncio.wait_for(ws.receive(), 1.0)
                    except asyncio.TimeoutError:
                        continue
                    if msg.type != aiohttp.WSMsgType.TEXT:
                        break
                    seen["messages"] += 1
                    seen["bytes"] += len(msg.data)
                    if msg.data.startswith('{"kind": "dropped"'):
                        seen["dropped_told"] += 1
                    if kind == "slow":  # a page behind a slow link: an update each half second
                        await asyncio.sleep(0.5)
                    if kind == "churn" and time.monotonic() - began > 3.0:
                        ws._response.connection.transport.abort()  # gone mid-stream, no closing handshake
                        break
            seen["reconnects"] += 1  # the churning page's own doing; any other's, the monitor's


PAGES = ["reader"] * 8 + ["slow", "churn"]


@contextmanager
def pages_on(url: str, kinds=PAGES):
    """Pages on the monitor, in a thread of their own until the block ends; what each one saw."""
    seen = [{} for _ in kinds]
    stop = threading.Event()

    async def run() -> None:
        done = asyncio.Event()
        tasks = [asyncio.create_task(page(url, k, done, s)) for k, s in zip(kinds, seen)]
        while not stop.is_set():
            await asyncio.sleep(0.1)
        done.set()
        await asyncio.gather(*tasks, return_exceptions=True)

    thread = threading.Thread(target=asyncio.run, args=(run(),))
    thread.start()
    try:
        yield {f"{k} {i}": s for i, (k, s) in enumerate(zip(kinds, seen))}
    finally:
        stop.set()
        thread.join()

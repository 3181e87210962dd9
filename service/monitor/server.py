"""`ptdamp monitor`: one page that shows a run live, served beside the bus it reads.

A thread owns the bus port and feeds every frame to the aggregator (state.py) under a lock;
the asyncio loop takes what changed 30 times a second, encodes it once, and hands the same
text to every page's bounded drop-oldest queue. A page that reads slowly loses its own oldest
updates, never the monitor's time or memory, and the bus thread never waits for a page. The
port is opened read-only in effect: nothing here calls its send (tests/test_monitor_state.py
holds a bus beside it to that).

aiohttp serves the page, the files it loads (all in this package: it loads nothing from the
internet) and the websocket, in one package and one event loop.
"""
from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import os
import shutil
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

from ptdamp.drivers.bus import BusPort
from ptdamp.drivers.record import Recorder, record_problem

from ..config import Config, load
from .state import Aggregator, DropOldest

STATIC = Path(__file__).resolve().parent / "static"
FPS = 30  # updates a second to each page: the plots scroll at the page's own frame rate between them
QUEUE = 90  # updates a page may fall behind (3 s) before its oldest are dropped
# the socket's queue: ~10 s of the shipped bus (a frame takes about 1 kB of it), so a monitor that
# the machine deschedules for seconds beside the service and the rig still counts every frame
RECEIVE_BUFFER = 16 << 20
KEEP_FRAMES_PER_S = 2000  # the frames kept for "record this stretch": the shipped bus carries ~1.5 k/s


class MonitorError(Exception):
    """A problem a person can act on: printed as one line, exit 1."""


def parse_listen(text: str, rig_network: bool) -> tuple[str, int]:
    """HOST:PORT. A host other than loopback serves the page (and its record button, which
    writes files on this machine) to whoever reaches it, so it needs --rig-network too."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) < 65536:  # 0: a free port, printed at start
        raise MonitorError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    host = host.strip("[]") or "127.0.0.1"
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise MonitorError(f"--listen {text!r}: {host!r} is not an IP address (or localhost)") from None
    if not loopback and not rig_network:
        raise MonitorError(f"--listen {text!r}: {host} is not loopback; the page has no login and its record button "
                           f"writes files here, so serving the rig network needs --rig-network")
    return host, int(port)


class Monitor:
    def __init__(self, cfg: Config, port: BusPort, seconds: float, record_dir: Path):
        self.cfg, self.port, self.record_dir = cfg, port, record_dir
        self.keep = max(60.0, 2 * seconds)  # s kept for freezing, zooming and recording a stretch
        self.agg = Aggregator(cfg.mapping(), seconds=self.keep)
        self.view_seconds = seconds
        self.lock = threading.Lock()
        self.kept: deque = deque(maxlen=int(self.keep * KEEP_FRAMES_PER_S))
        self.recorder: Recorder | None = None
        self.recording: dict | None = None
        self.pages: set[Page] = set()
        self.dropped_for_pages = 0  # updates dropped, all pages together, of pages gone too
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="bus", daemon=True)

    # --- the bus thread ----------------------------------------------------------------------
    def _read(self) -> None:
        port, agg, kept = self.port, self.agg, self.kept
        while not self._stop.is_set():
            frame = port.recv(0.1)
            if frame is None:
                continue
            with self.lock:
                agg.ingest(frame)
                kept.append(frame)
                if self.recorder:
                    self.recorder.write(frame, rx=True)

    # --- what the pages get ------------------------------------------------------------------
    def health(self) -> dict:
        s = self.port.stats
        return {"bus": f"{self.cfg.bus.interface}:{self.cfg.bus.channel}", "up": self.port.up,
                "received": s.received, "sent": s.sent, "kernel_dropped": s.kernel_dropped,
                "receive_errors": s.receive_errors, "reopens": s.reopens, "pages": len(self.pages),
                "dropped_for_pages": self.dropped_for_pages + sum(p.queue.dropped for p in self.pages),
                "recording": self.recording}

    def state(self) -> dict:
        with self.lock:
            return {**self.agg.figures(), "now": self.agg.now, "monitor": self.health()}

    async def broadcast(self) -> None:
        while True:
            await asyncio.sleep(1.0 / FPS)
            with self.lock:
                update = self.agg.take_update()  # also with no page: the grid goes on
            if not self.pages:
                continue
            update["monitor"] = self.health()
            text = json.dumps(update)
            for page in self.pages:
                page.put(text)

    # --- recording ---------------------------------------------------------------------------
    def _log_path(self, what: str) -> Path:
        now = time.time()  # to the millisecond: two stretches saved within a second keep both
        stamp = f"{time.strftime('%Y%m%d-%H%M%S', time.localtime(now))}.{int(now * 1e3) % 1000:03d}"
        path = self.record_dir / f"monitor-{stamp}-{what}.log"
        config = Path(self.cfg.path)
        if config.is_file():  # the configuration beside the log: `ptdamp report LOG --config` it
            shutil.copyfile(config, path.with_suffix(".toml"))
        return path

    def record_start(self) -> dict:
        with self.lock:
            if self.recorder is None:
                path = self._log_path("live")
                self.recorder = Recorder(str(path))
                self.recording = {"path": str(path), "since": self.agg.now}
            return {"recording": self.recording}

    def record_stop(self) -> dict:
        with self.lock:
            done, self.recorder, was = self.recorder, None, self.recording
            self.recording = None
        if done:
            done.close()
        return {"written": was["path"] if was else None}

    def record_stretch(self, t0: float, t1: float) -> dict:
        """The frames kept between the page's two cursors, written to a log of their own."""
        with self.lock:
            frames = [f for f in self.kept if t0 <= f.timestamp < t1]
        if not frames:
            return {"written": None, "frames": 0, "why": "no frame kept in that stretch (the monitor keeps "
                                                         f"the last {self.keep:g} s)"}
        path = self._log_path("stretch")
        rec = Recorder(str(path))
        for f in frames:
            rec.write(f, rx=True)
        rec.close()
        return {"written": str(path), "frames": len(frames)}

    # --- lifetime ----------------------------------------------------------------------------
    def start(self) -> None:
        self._reader.start()

    def close(self) -> None:
        self._stop.set()
        self._reader.join()
        self.record_stop()
        self.port.close()


class Page:
    """One connected page: its queue of updates, and the wake-up of the task that sends them."""

    def __init__(self) -> None:
        self.queue = DropOldest(QUEUE)
        self.wake = asyncio.Event()

    def put(self, text: str) -> None:
        self.queue.put(text)
        self.wake.set()


def make_app(mon: Monitor):
    from aiohttp import WSMsgType, web

    async def index(request):
        return web.FileResponse(STATIC / "index.html")

    async def state(request):
        return web.json_response(mon.state())

    async def window(request):
        q = request.query
        try:
            t0, t1, columns = float(q["t0"]), float(q["t1"]), int(q["columns"])
        except (KeyError, ValueError):
            raise web.HTTPBadRequest(text="t0, t1 (s, bus clock) and columns wanted") from None
        with mon.lock:
            return web.json_response(mon.agg.window(t0, t1, columns))

    async def record(request):
        what = request.match_info["what"]
        if what == "start":
            return web.json_response(mon.record_start())
        if what == "stop":
            return web.json_response(mon.record_stop())
        try:
            body = await request.json()
            t0, t1 = float(body["t0"]), float(body["t1"])
        except (ValueError, KeyError, TypeError):
            raise web.HTTPBadRequest(text='{"t0": s, "t1": s} on the bus clock wanted') from None
        return web.json_response(mon.record_stretch(t0, t1))

    async def socket(request):
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        with mon.lock:
            hello = mon.agg.snapshot()
        hello["view_seconds"] = mon.view_seconds
        hello["keep_seconds"] = mon.keep
        await ws.send_str(json.dumps(hello))
        page = Page()
        mon.pages.add(page)
        sender = asyncio.create_task(_send(ws, page))
        try:
            async for msg in ws:  # the page says nothing; reading is how a close is noticed
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            mon.pages.discard(page)
            mon.dropped_for_pages += page.queue.dropped
            sender.cancel()
        return ws

    async def _send(ws, page: Page) -> None:
        told = 0
        try:
            while not ws.closed:
                await page.wake.wait()
                page.wake.clear()
                texts = page.queue.take_all()
                if page.queue.dropped != told:  # the page draws a gap instead of a wrong line
                    told = page.queue.dropped
                    await ws.send_str(json.dumps({"kind": "dropped", "total": told}))
                for text in texts:
                    await ws.send_str(text)
        except (ConnectionError, RuntimeError):  # the page went away mid-send
            pass

    def ended(task) -> None:  # only a bug ends it: say so, or the pages would just stand still
        if not task.cancelled() and task.exception():
            logging.getLogger("ptdamp.monitor").error("updates to the pages stopped", exc_info=task.exception())

    async def ticker(app):
        task = asyncio.create_task(mon.broadcast())
        task.add_done_callback(ended)
        yield
        task.cancel()

    app = web.Application()
    app.router.add_get("/", index)
    app.router.add_get("/api/state", state)
    app.router.add_get("/api/window", window)
    app.router.add_post("/api/record/{what:start|stop|stretch}", record)
    app.router.add_get("/ws", socket)
    app.router.add_static("/static", STATIC)
    app.cleanup_ctx.append(ticker)
    return app


async def _serve(mon: Monitor, host: str, port: int) -> None:
    from aiohttp import web

    runner = web.AppRunner(make_app(mon), handle_signals=False, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise MonitorError(f"cannot listen on {host}:{port}: {os.strerror(exc.errno) if exc.errno else exc}; another "
                           f"monitor or server has it? choose another with --listen HOST:PORT") from None
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    host, port = runner.addresses[0][:2]
    shown = f"[{host}]" if ":" in host else host
    print(f"ptdamp monitor: http://{shown}:{port}/ reading {mon.cfg.bus.interface}:{mon.cfg.bus.channel} "
          f"({mon.cfg.path}); Ctrl-C ends it", flush=True)
    await stop.wait()
    await runner.cleanup()


def run(config: str, listen: str, rig_network: bool, seconds: float, record_dir: str) -> int:
    """Exit 1 with one line for what a person can fix: the listening address, the bus, the
    DBC (through the configuration's ConfigError, which ptdamp/cli.py prints), the folder."""
    try:
        host, http_port = parse_listen(listen, rig_network)
        cfg = load(config)
        cfg.mapping()  # a DBC that does not load, or a mapping that does not hold, stops it here
        folder = Path(record_dir)
        if why := record_problem(str(folder / "probe.log")):
            raise MonitorError(f"--record-dir {record_dir}: {why}")
        b = cfg.bus
        # every ID: it watches, it consumes nothing
        port = BusPort(b.interface, b.channel, None, b.port, receive_buffer=RECEIVE_BUFFER)
        bus_log = logging.getLogger("ptdamp.bus")
        bus_log.disabled = True  # a bus that is not there at start is this command's one line, below
        opened = port.open()
        bus_log.disabled = False
        if not opened:
            raise MonitorError(f"cannot open the bus {b.interface}:{b.channel} ({cfg.path} [bus]): "
                               f"{port.stats.last_error.removeprefix('open: ')}")
        logging.basicConfig(stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s", level=logging.INFO)
        mon = Monitor(cfg, port, seconds, folder)
        mon.start()
        try:
            asyncio.run(_serve(mon, host, http_port))
        finally:
            mon.close()
    except MonitorError as exc:
        print(f"ptdamp monitor: {exc}", file=sys.stderr)
        return 1
    return 0

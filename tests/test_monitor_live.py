"""`ptdamp monitor` beside a real run over udp_multicast (the service and the rig as in the demo),
and its page in a real headless Chromium: the plots move, freeze holds the picture while the
counters go on, zoom and cursors and the stretch written to a log, and at the end the page's
counters are the rig's report. Stopping the encoder puts a fallback marker on the mode lane.

Screenshots go to $PTDAMP_SCREENSHOTS when set (docs/monitor/ holds the ones of the docs).
"""
import os
import shutil
import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import pytest

from ptdamp.drivers.record import read_log
from ptdamp.service.config import Config
from ptdamp.sim import demo
from ptdamp.sim.monitor_process import CHROMIUM_FLAGS, MonitorProcess

from .rig_peer import RigPeer, ServiceProcess, free_udp_port

# the rig runs in this process in real time (pyproject.toml)
pytestmark = pytest.mark.realtime

SERVICE = """
[bus]
interface = "udp_multicast"
port = {port}
[limits]
encoder_timeout = 0.05
"""


@contextmanager
def chromium_page(url: str):
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("no chromium here: the browser test drives Debian's (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright is in the test extra: pip install -e '.[test]'")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_FLAGS)
        page = browser.new_page(viewport={"width": 1400, "height": 980})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        page.wait_for_function("window.monitor && window.monitor.hello !== null")
        yield page
        browser.close()
    assert errors == [], errors


def shot(page, name: str, tmp_path: Path) -> Path:
    folder = Path(os.environ.get("PTDAMP_SCREENSHOTS") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"monitor_{name}.png"
    page.screenshot(path=str(path))
    return path


def seen(page) -> dict:
    return page.evaluate("""() => ({drawn: monitor.drawn, frozen: monitor.frozen, exact: monitor.exact !== null,
        triggers: +document.getElementById('c-triggers').textContent,
        xb: (() => { const v = view();
                     return columnsOf('x_b', v.t0, v.t1, 400).hi.filter(x => x !== null).length })()})""")


def counters(page) -> dict:
    return {k: page.inner_text(f"#c-{k}") for k in ("triggers", "commands", "off", "latched", "late", "missed",
                                                    "rejected", "lost")}


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """One run of the demo's with a monitor beside it, and where Chromium is, a page on it
    throughout: what the page showed, the monitor's own account, and the rig's report."""
    tmp = tmp_path_factory.mktemp("monitor")
    port = free_udp_port()
    cfg = replace(Config(), bus=replace(Config().bus, port=port))
    mon = MonitorProcess(tmp, cfg)
    out = {"tmp": tmp}

    def run():
        out["report"] = demo.run_over_bus(Config(), "six_rule", "nominal", tmp / "rig.log", tmp, port=port)

    runner = threading.Thread(target=run)
    try:
        try:
            with chromium_page(mon.url) as page:
                runner.start()
                out["page"] = watch(page, runner, tmp)
        except pytest.skip.Exception as exc:
            out["no_browser"] = str(exc)
            if not runner.is_alive() and "report" not in out:
                runner.start()
        runner.join()
        time.sleep(0.5)
        out["state"] = mon.state()
    finally:
        assert mon.stop() == 0
    return out


def watch(page, runner: threading.Thread, tmp: Path) -> dict:
    """What a person would do while the run goes: watch it move, freeze, zoom, set two cursors,
    save the stretch between them, go live again, and read the counters at the end."""
    got = {}
    page.wait_for_function("+document.getElementById('c-triggers').textContent > 20", timeout=60000)
    got["moving"] = [seen(page)]
    page.wait_for_timeout(700)
    got["moving"].append(seen(page))
    page.click("#freeze")
    got["frozen"] = [seen(page)]
    page.wait_for_timeout(800)
    got["frozen"].append(seen(page))
    got["shot_frozen"] = shot(page, "frozen", tmp)  # a screenshot takes a second or more on a busy machine
    box = page.locator("#p-position .u-over").bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] * 0.8, y)  # the run began a few seconds before the right edge
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.97, y, steps=8)
    page.mouse.up()
    page.wait_for_function("monitor.exact !== null")
    got["zoomed"] = seen(page)
    page.mouse.click(box["x"] + box["width"] * 0.3, y)
    page.mouse.click(box["x"] + box["width"] * 0.7, y)
    got["cursors"] = page.inner_text("#cursors")
    page.click("#stretch")
    page.wait_for_function("document.getElementById('recording').textContent.includes('frames')")
    got["stretch"] = page.inner_text("#recording")
    got["shot_zoomed"] = shot(page, "frozen_zoomed", tmp)
    page.click("#live")
    while runner.is_alive():
        page.wait_for_timeout(200)
    page.wait_for_timeout(1500)  # the last updates, the service's off command
    got["end"] = counters(page)
    got["shot_end"] = shot(page, "end_of_run", tmp)
    return got


def test_the_monitors_counters_are_the_rigs_report(live_run):
    rep, c = live_run["report"], live_run["state"]["counts"]
    assert (c["latched"], c["late"], c["missed"]) == (rep.updates, rep.late_latches, rep.missed), \
        (rep.line(), live_run["state"]["monitor"])
    # each trigger gets a fate from the rig, but the last one's latch may fall past the run's end
    assert c["triggers"] - (rep.updates + rep.missed) in (0, 1)
    assert c["commands"] - c["off_commands"] == c["triggers"] and c["off_commands"] == 1
    assert c["rejected"] == {} and c["lost"] == {} and c["unknown"] == 0 and sum(rep.rejected.values()) == 0
    assert live_run["state"]["monitor"]["sent"] == 0
    rates = live_run["state"]["rates"]
    assert rates["BodyEncoder"]["cycle"] == 0.001 and rates["BodyEncoder"]["frames"] >= 5900
    assert live_run["state"]["latency"]["n"] == c["triggers"]  # page 4 of every answer sent


def test_the_page_moves_freezes_zooms_records_and_ends_with_the_rigs_counts(live_run):
    if "no_browser" in live_run:
        pytest.skip(live_run["no_browser"])
    got, rep, c = live_run["page"], live_run["report"], live_run["state"]["counts"]
    a, b = got["moving"]
    assert b["drawn"]["t1"] > a["drawn"]["t1"] + 0.3 and b["drawn"]["frames"] > a["drawn"]["frames"]
    assert 20 < a["xb"] < b["xb"]  # the position is drawn, and more of it as the run goes (8 s shown, 6 s run)
    f0, f1 = got["frozen"]
    assert (f0["drawn"]["t0"], f0["drawn"]["t1"]) == (f1["drawn"]["t0"], f1["drawn"]["t1"])  # the picture holds
    assert f1["triggers"] > f0["triggers"]  # ... while the counters go on
    z = got["zoomed"]
    assert z["exact"] and z["drawn"]["t1"] - z["drawn"]["t0"] < 0.3 * (f1["drawn"]["t1"] - f1["drawn"]["t0"])
    assert "Δt" in got["cursors"] and "Δbody position" in got["cursors"]
    path, frames = got["stretch"].split("written: ")[1].split(" (")
    assert len(list(read_log(path))) == int(frames.split()[0]) > 50
    assert Path(path).with_suffix(".toml").exists()  # the configuration beside the log
    end = got["end"]
    assert (int(end["latched"]), int(end["late"]), int(end["missed"])) == (rep.updates, rep.late_latches, rep.missed)
    assert int(end["triggers"]) == c["triggers"] and int(end["commands"]) == c["commands"]
    assert end["rejected"] == "0" and end["lost"] == "0"


def test_stopping_the_encoder_puts_a_fallback_marker_on_the_mode_lane(tmp_path):
    port = free_udp_port()
    service = ServiceProcess(tmp_path, SERVICE.format(port=port), name="svc")
    peer = RigPeer(port)
    mon = MonitorProcess(tmp_path, replace(Config(), bus=replace(Config().bus, port=port)))
    try:
        assert service.wait_for("READY=1", 15.0, while_doing=lambda: peer.play(0.05)), service.log_text()
        with chromium_page(mon.url) as page:
            peer.play(1.5)
            t_gap = time.time()
            peer.play(0.3, encoder=False)
            t_back = time.time()
            peer.play(1.5)
            page.wait_for_timeout(300)
            marks = page.evaluate("monitor.markers")
            shot(page, "encoder_stopped", tmp_path)
        # the service starts in fallback too, before the rig's first encoder frame, and a peer
        # that this busy machine stalls past the encoder timeout makes more: the outage's is the
        # one that comes within a timeout and a status period of its start
        mode = [(m["label"], m["t"]) for m in marks if m["lane"] == "mode"]
        fell = [t for label, t in mode if label == "fallback" and t_gap < t < t_gap + 0.05 + 0.03 + 0.03]
        back = [t for label, t in mode if label == "active" and t_back < t < t_back + 0.1]
        assert len(fell) == 1 and len(back) == 1, (mode, t_gap, t_back)
        faults = [m["t"] for m in marks if m["lane"] == "faults" and "+encoder_timeout" in m["label"]]
        assert fell[0] in faults, marks  # the status frame that carries both
    finally:
        mon.stop()
        peer.close()
        service.close()

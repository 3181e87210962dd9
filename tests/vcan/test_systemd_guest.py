"""The shipped units under a real systemd, as the README deploys them on a development box.

These run only inside the systemd-booted User-Mode Linux guest of tests/vcan/run.sh
(`UML_INIT=systemd`, and the second part of a plain `tests/vcan/run.sh`): there
tests/vcan/systemd-guest/pid1.sh has installed the units, the networkd files, the `ptdamp`
user, /opt/ptdamp/venv and /etc/ptdamp/*.toml in tmpfs overlays, and the guest's target started
networkd, ptdamp-sim and ptdamp. The tests rewrite /etc/ptdamp/rig.toml, STOP the service's
process and stop the unit, so they refuse to run anywhere else, even on a rig PC with vcan0.

They run in file order: each one leaves the unit as the next expects it (running, then
restarted by the watchdog, then stopped).
"""
import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

GUEST_MARK = Path("/run/ptdamp-guest/systemd-guest")
RIG_TOML = Path("/etc/ptdamp/rig.toml")


def _pid1() -> str:
    try:
        return Path("/proc/1/comm").read_text().strip()
    except OSError:
        return "?"


pytestmark = [pytest.mark.vcan,
              pytest.mark.skipif(not (GUEST_MARK.exists() and _pid1() == "systemd"
                                      and Path("/sys/class/net/vcan0").exists()),
                                 reason="only in tests/vcan/run.sh's systemd guest (UML_INIT=systemd): "
                                        "it rewrites /etc/ptdamp/rig.toml and stops ptdamp")]


def run(*cmd: str, check: bool = True) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if check:
        assert r.returncode == 0, f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.strip()}"
    return r.stdout


def show(unit: str, *props: str) -> dict[str, str]:
    out = run("systemctl", "show", unit, "-p", ",".join(props))
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def wait_for(what: str, pred, timeout: float, every: float = 0.1):
    """Poll `pred` until it returns something true; its value, or a failure naming `what`."""
    end = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        assert time.monotonic() < end, f"{what}: not within {timeout:g} s"
        time.sleep(every)


def cursor() -> str:
    """The journal's current end: the lines a step caused are those after it."""
    out = run("journalctl", "-n", "0", "--show-cursor", "--no-pager", "-q")
    return out.strip().removeprefix("-- cursor: ")


def journal(after: str | None, *match: str) -> list[dict]:
    """The entries after the cursor `after`, or (None) all of this boot's."""
    since = [f"--after-cursor={after}"] if after else ["-b"]
    out = run("journalctl", "--no-pager", "-o", "json", *since, *match)
    return [json.loads(line) for line in out.splitlines()]


def messages(entries: list[dict]) -> list[str]:
    return [e["MESSAGE"] for e in entries if isinstance(e.get("MESSAGE"), str)]


def wait_line(after: str, pattern: str, timeout: float, *match: str) -> dict:
    """The first journal entry after `after` whose message matches `pattern`."""
    rx = re.compile(pattern)

    def found():
        return next((e for e in journal(after, *match) if rx.search(str(e.get("MESSAGE", "")))), None)
    return wait_for(f"journal line /{pattern}/", found, timeout, every=0.2)


def status_counts() -> tuple[int, int]:
    text = show("ptdamp", "StatusText")["StatusText"]
    m = re.search(r"reloads (\d+) \(refused (\d+)\)", text)
    assert m, f"no reload counts in STATUS= {text!r}"
    return int(m[1]), int(m[2])


def k_xb(config: Path) -> float:
    """K[X_B] as `ptdamp design --json` reports it for that file, computed here, apart from the
    service (in this process: a `ptdamp design` process costs the guest's one CPU ~6 s)."""
    from ptdamp.service.config import load
    from ptdamp.service.design_report import report

    return report(load(config))["K"][0]


def usec(value: str) -> float:
    return int(value) / 1e6


def _monotonic(entry: dict) -> float:
    """A journal entry's CLOCK_MONOTONIC stamp (this boot's), in seconds."""
    return int(entry["__MONOTONIC_TIMESTAMP"]) / 1e6


def seconds(span: str) -> float:
    """A time span as systemctl shows it ("2s", "500ms", "1min 30s")."""
    scale = {"min": 60.0, "s": 1.0, "ms": 1e-3, "us": 1e-6}
    parts = re.findall(r"(\d+(?:\.\d+)?)(min|ms|us|s)", span)
    assert parts, span
    return sum(float(n) * scale[u] for n, u in parts)


def test_the_boot_has_no_failed_unit():
    failed = run("systemctl", "list-units", "--failed", "--plain", "--no-legend", "--no-pager").strip()
    assert failed == "", failed


def test_networkd_made_vcan0_from_the_shipped_files_and_raised_it():
    link = json.loads(run("ip", "-j", "-d", "link", "show", "vcan0"))[0]
    assert link["linkinfo"]["info_kind"] == "vcan" and "UP" in link["flags"], link
    lines = messages(journal(None, "-u", "systemd-networkd"))
    # nobody else made it: pid1.sh only loads the module, networkd creates it from the .netdev
    assert "vcan0: netdev ready" in lines and "vcan0: Link UP" in lines, lines
    assert any("Configuring with /etc/systemd/network/80-vcan0.network" in m for m in lines), lines
    assert show("sys-subsystem-net-devices-vcan0.device", "ActiveState")["ActiveState"] == "active"


def test_the_shipped_units_run_unchanged():
    for unit in ("ptdamp", "ptdamp-sim"):
        p = show(unit, "FragmentPath", "DropInPaths")
        assert p["FragmentPath"] == f"/etc/systemd/system/{unit}.service" and p["DropInPaths"] == "", p
        shipped = Path(__file__).resolve().parents[2] / "systemd" / f"{unit}.service"
        assert Path(p["FragmentPath"]).read_text() == shipped.read_text()
    assert run("systemctl", "is-active", "ptdamp-sim", check=False).strip() == "active"


def test_ptdamp_goes_active_after_ready_with_its_status_line():
    state = wait_for("ptdamp active", lambda: show("ptdamp", "ActiveState")["ActiveState"] == "active", 90)
    assert state and run("systemctl", "is-active", "ptdamp").strip() == "active"
    p = show("ptdamp", "MainPID", "InactiveExitTimestampMonotonic", "ExecMainStartTimestampMonotonic",
             "ActiveEnterTimestampMonotonic", "NRestarts")
    first, main, active = (usec(p[k]) for k in ("InactiveExitTimestampMonotonic",
                                                "ExecMainStartTimestampMonotonic",
                                                "ActiveEnterTimestampMonotonic"))
    entries = journal(None, "-u", "ptdamp")
    last = [_monotonic(e) for e in entries if str(e.get("MESSAGE", "")).startswith("Starting ptdamp.service")][-1]
    failed = [m for m in messages(entries) if "Failed with result" in m]
    print(f"ptdamp: first start -> active {active - first:.1f} s over {int(p['NRestarts']) + 1} start(s); "
          f"the last: ExecStartPre check-config {main - last:.1f} s, run -> READY {active - main:.1f} s; {failed}")
    # A start that outlasted TimeoutStartSec is the guest's slowness (one CPU, shared with the
    # host's load): systemd restarting it is the unit doing its job. Any other failure is not.
    assert all(m == "ptdamp.service: Failed with result 'timeout'." for m in failed), failed
    assert int(p["NRestarts"]) == len(failed) and active - last < 30  # TimeoutStartSec
    ready = [e for e in journal(None, "_PID=" + p["MainPID"])
             if str(e.get("MESSAGE")).startswith("INFO ptdamp.daemon: ready")]
    assert [e["MESSAGE"] for e in ready] == ["INFO ptdamp.daemon: ready: bus open and encoder frames valid"], ready
    # active with READY=1 (sent right after that line), not at the exec as a simple service is
    print(f"  active {active - _monotonic(ready[0]):+.3f} s from the ready line")
    assert abs(active - _monotonic(ready[0])) < 0.5 and active - main > 1.0
    status = run("systemctl", "status", "ptdamp", "--no-pager", check=False)
    m = re.search(r'Status: "mode (active|fallback); strategy six_rule; commands (\d+);.*bus up', status)
    assert m, status
    # commands keep coming: a later STATUS= line counts more
    commands = int(m[2])
    assert wait_for("more commands", lambda: int(re.search(r"commands (\d+)", show("ptdamp", "StatusText")
                                                           ["StatusText"])[1]) > commands + 10, 10)


def test_the_sandbox_is_on_in_the_running_process():
    """What the unit asks for, as the kernel holds it for the main process."""
    pid = show("ptdamp", "MainPID")["MainPID"]
    fields = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    uid = run("id", "-u", "ptdamp").strip()
    assert fields["Uid"].split()[0] == uid and fields["NoNewPrivs"] == "1", fields
    assert fields["Seccomp"] == "2", fields  # SystemCallFilter, RestrictAddressFamilies, MDWE
    cap = (1 << 23) | (1 << 14)  # CAP_SYS_NICE, CAP_IPC_LOCK
    assert int(fields["CapEff"], 16) == cap and int(fields["CapBnd"], 16) == cap, fields
    journal_lines = messages(journal(None, "_PID=" + pid))
    assert "INFO ptdamp.daemon: real-time: SCHED_FIFO priority 40: ok" in journal_lines, journal_lines
    # ProtectSystem=strict: the service's view of /etc is read-only even for its own config
    mounts = Path(f"/proc/{pid}/mountinfo").read_text().splitlines()
    etc = [m for m in mounts if m.split()[4] == "/etc"]
    assert etc and all("ro" in m.split()[5].split(",") for m in etc), etc


def _reload(after: str):
    r = subprocess.run(["systemctl", "reload", "ptdamp"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    return wait_line(after, r"^(ERROR|INFO) ptdamp\.daemon: (reload refused|reloaded)", 10, "-u", "ptdamp")


def test_reload_with_a_bad_file_keeps_the_running_configuration():
    original = RIG_TOML.read_text()
    pid, before = show("ptdamp", "MainPID")["MainPID"], status_counts()
    bad = original.replace("v_max = 0.05 ", "v_max = -1.0 ", 1)
    assert bad != original
    RIG_TOML.write_text(bad)
    try:
        entry = _reload(cursor())
    finally:
        RIG_TOML.write_text(original)  # the tests after this one start from the shipped file
    assert entry["MESSAGE"].startswith("ERROR ptdamp.daemon: reload refused, running configuration kept: "
                                       "/etc/ptdamp/rig.toml: [controller] v_max"), entry["MESSAGE"]
    p = show("ptdamp", "MainPID", "ActiveState", "SubState")
    assert (p["MainPID"], p["ActiveState"], p["SubState"]) == (pid, "active", "running"), p
    assert wait_for("refused counted", lambda: status_counts() == (before[0], before[1] + 1), 5)


def test_reload_with_a_good_file_changes_the_gains(tmp_path):
    original = RIG_TOML.read_text()
    new = original.replace("q_xb = 1.0e7 ", "q_xb = 1.0e8 ", 1)
    assert new != original
    new_file = tmp_path / "new.toml"
    new_file.write_text(new)
    k_old, k_new = k_xb(RIG_TOML), k_xb(new_file)
    assert abs(k_new - k_old) > 0.1 * abs(k_old)  # a change the journal line can show
    pid, before = show("ptdamp", "MainPID")["MainPID"], status_counts()
    RIG_TOML.write_text(new)
    entry = _reload(cursor())
    m = re.fullmatch(r"INFO ptdamp\.daemon: reloaded /etc/ptdamp/rig\.toml: strategy six_rule, period 30 ms, "
                     r"K\[X_B\] (\S+) -> (\S+)", entry["MESSAGE"])
    assert m, entry["MESSAGE"]
    logged_old, logged_new = float(m[1]), float(m[2])
    print(f"reload: K[X_B] {logged_old:g} -> {logged_new:g}; ptdamp's design report says {k_old:.4g} -> {k_new:.4g}")
    # the old value is the shipped design's: the refused reload before this one changed nothing
    assert logged_old == pytest.approx(k_old, rel=1e-3) and logged_new == pytest.approx(k_new, rel=1e-3)
    assert show("ptdamp", "MainPID")["MainPID"] == pid
    assert wait_for("reload counted", lambda: status_counts() == (before[0] + 1, before[1]), 5)


def test_a_stopped_loop_is_restarted_by_the_watchdog():
    p = show("ptdamp", "MainPID", "NRestarts", "WatchdogUSec")
    pid, restarts, limit = int(p["MainPID"]), int(p["NRestarts"]), seconds(p["WatchdogUSec"])
    assert limit == 2.0, p
    after = cursor()
    stopped = time.clock_gettime(time.CLOCK_MONOTONIC)  # the journal's monotonic clock, this boot
    os.kill(pid, signal.SIGSTOP)
    timeout = wait_line(after, r"^ptdamp\.service: Watchdog timeout", 3 * limit + 5, "-u", "ptdamp")
    acted = _monotonic(timeout) - stopped
    wait_for("the stopped process gone", lambda: not Path(f"/proc/{pid}").exists(), 15)
    gone = time.clock_gettime(time.CLOCK_MONOTONIC) - stopped
    q = wait_for("restarted and active again",
                 lambda: (lambda s: s if s["ActiveState"] == "active" and int(s["MainPID"]) not in (0, pid) else None)(
                     show("ptdamp", "MainPID", "NRestarts", "ActiveState", "ActiveEnterTimestampMonotonic")), 40)
    back = usec(q["ActiveEnterTimestampMonotonic"]) - stopped
    print(f"watchdog: SIGSTOP -> 'Watchdog timeout' {acted:.2f} s (WatchdogSec {limit:g} s), "
          f"process gone {gone:.1f} s, active again {back:.1f} s; NRestarts {restarts} -> {q['NRestarts']}")
    assert acted <= limit + 0.3, f"the watchdog acted {acted:.2f} s after the STOP, WatchdogSec is {limit:g} s"
    assert acted >= limit - 1.0 - 0.3, f"killed {acted:.2f} s after the STOP: before the watchdog could have"
    assert int(q["NRestarts"]) == restarts + 1, q
    ready = wait_line(after, r"^INFO ptdamp\.daemon: ready: bus open", 5, "_PID=" + q["MainPID"])
    assert _monotonic(ready) - stopped <= back + 0.5


def test_stop_puts_the_final_off_command_on_the_bus():
    from ptdamp.drivers.codec import Codec
    from ptdamp.drivers.frame import Frame

    assert show("ptdamp", "ActiveState")["ActiveState"] == "active"
    after = cursor()
    dump = subprocess.Popen(["candump", "-L", "vcan0,140:7FF"], stdout=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(dump.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        # stop while the simulator unit is mid-run: between its repeated runs (ptdamp sim
        # --repeat, a 1 s pause) no trigger comes, so no command would precede the off command
        # (it failed so once in CI). A full run and its pause take 7 s.
        deadline = time.monotonic() + 8.0
        while len(lines) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        t0 = time.monotonic()
        run("systemctl", "stop", "ptdamp")
        took = time.monotonic() - t0
        time.sleep(0.3)
    finally:
        dump.send_signal(signal.SIGINT)
        dump.wait(timeout=5)
        reader.join(5)
    codec = Codec()
    commands = []
    for line in lines:  # "(1765684000.123456) vcan0 140#0011223344556677"
        _, _, frame = line.split()
        can_id, data = frame.split("#")
        commands.append(codec.decode_any(Frame(int(can_id, 16), bytes.fromhex(data)))[1])
    offs = [c for c in commands if c["Mode"] == 0]
    p = show("ptdamp", "ActiveState", "Result", "ExecMainStatus")
    print(f"stop: {took:.2f} s; {len(commands)} TorqueCommands seen by candump, {len(offs)} off; unit {p}")
    assert len(commands) >= 2 and offs == [commands[-1]], commands[-5:]
    assert offs[0]["Torque"] == 0, offs
    assert p == {"ActiveState": "inactive", "Result": "success", "ExecMainStatus": "0"}, p
    assert took < 5.0  # TimeoutStopSec
    lines = messages(journal(after, "-u", "ptdamp"))
    assert any(m.startswith("INFO ptdamp.daemon: stopping: final off command sent") for m in lines), lines


def _security(*args: str) -> tuple[float, dict[str, tuple[bool, float, str]]]:
    """systemd-analyze security: the overall exposure, and per setting (passed, exposure, text)."""
    out = run("systemd-analyze", "security", "--no-pager", *args, check=False)
    m = re.search(r"Overall exposure level for ptdamp\.service: (\d+\.\d+)", out)
    assert m, out
    items = {}
    for line in out.splitlines():
        f = line.split()
        if len(f) > 1 and f[0] in ("✓", "✗"):
            weight = float(f[-1]) if re.fullmatch(r"\d+\.\d+", f[-1]) else 0.0
            items[f[1]] = (f[0] == "✓", weight, " ".join(f))
    return float(m[1]), items


def test_systemd_analyze_security_of_the_loaded_unit_is_no_worse_than_the_shipped_file():
    """The exposure systemd gives the unit it runs, beside the offline verdict on the shipped
    file: no setting is weaker in the running unit, so the guest's set-up relaxed nothing."""
    loaded, running = _security("ptdamp.service")
    offline, shipped = _security("--offline=true", "/etc/systemd/system/ptdamp.service")
    worst = sorted((v for v in running.values() if not v[0]), key=lambda v: -v[1])
    differ = sorted(k for k in running.keys() | shipped.keys() if running.get(k) != shipped.get(k))
    print(f"systemd-analyze security ptdamp.service: loaded {loaded}, offline {offline}; differing: "
          + ("; ".join(f"{k}: loaded {running.get(k, (None,))[0]}, offline {shipped.get(k, (None,))[0]}"
                       for k in differ) or "none"))
    print("  top items (loaded):\n    " + "\n    ".join(v[2] for v in worst[:8]))

    def is_weaker(k: str) -> bool:
        """The running unit fails a check the file passes, or fails it by more."""
        r, f = running.get(k), shipped.get(k)
        return r is None or (f is not None and not r[0] and (f[0] or r[1] > f[1]))
    weaker = [k for k in differ if is_weaker(k)]
    assert loaded <= offline and weaker == [], (loaded, offline, weaker)

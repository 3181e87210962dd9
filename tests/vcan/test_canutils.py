"""The service on a real vcan0 with can-utils as the parts the tests did not write: `candump -L`
the observer of the whole bus, `cangen`/`cansend` the garbage source, `ip`/`tc` the faults.

What the service is judged by here is what candump saw, checked with cantools directly against
the contract (docs/bus.md, "E2E protection"), never through the project's own codec, and the
counts the service itself reports at stop (its `STATUS=` line in the journal, "Reading its
status" in docs/operation.md). These run wherever vcan0 and can-utils exist (tests/vcan/run.sh's
guest, a rig PC, a laptop); the ones that take vcan0 down, change its MTU or its queue need
root, and each skips with its reason elsewhere.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc

VCAN = "vcan0"
SYS = Path("/sys/class/net") / VCAN
ROOT = Path(__file__).resolve().parents[2]
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not SYS.exists(), reason="no vcan0 here: run tests/vcan/run.sh (User-Mode Linux) or create one"),
    pytest.mark.skipif(not all(shutil.which(c) for c in ("candump", "cansend", "cangen")),
                       reason="can-utils (candump, cansend, cangen) is not installed: apt-get install can-utils"),
]
as_root = pytest.mark.skipif(os.geteuid() != 0, reason="changes vcan0 itself (ip link, tc): needs root, as the "
                                                       "guest of tests/vcan/run.sh is")

DBC = cantools.database.load_file(str(ROOT / "configs" / "rig.dbc"))
ID = {m.name: m.frame_id for m in DBC.messages}
SERVICE_RX = {ID["BodyEncoder"], ID["CrankTrigger"], ID["DriverDemand"]}
SERVICE_TX = {ID["TorqueCommand"], ID["ControllerStatus"], ID["ControllerTrace"]}
DURATION = 4.0  # s of rig run: about 100 triggers, enough for a fault in the middle and a run after it
INJECT_AFTER = 25  # rig triggers before a fault is injected: 1 s into the run, 3 s still to come


@dataclass(frozen=True)
class Seen:
    """One frame as candump printed it."""
    t: float
    id: int
    extended: bool
    fd: bool
    data: bytes


def parse_candump(path: Path) -> list[Seen]:
    """`candump -L` lines, `(stamp) iface ID#DATA` or `ID##<flags>DATA` for FD, read here rather
    than by python-can so the observer shares no code with the project's drivers."""
    out = []
    for line in path.read_text().splitlines():
        assert not line.startswith("DROPCOUNT"), f"candump itself lost frames, so it saw less than the bus: {line}"
        stamp, _, frame = line.split()
        can_id, data = frame.split("#", 1)
        fd = data.startswith("#")
        payload = bytes.fromhex(data[2:] if fd else data)  # FD: '#', one flags digit, then the bytes
        out.append(Seen(float(stamp[1:-1]), int(can_id, 16), len(can_id) == 8, fd, payload))
    return out


@contextmanager
def candump(path: Path):
    """candump on the whole bus for the block: -D keeps it through vcan0 going down, -d reports
    its own drops (parse_candump fails on them), -r 4 MiB holds a full-speed burst."""
    with open(path, "w") as out:
        proc = subprocess.Popen(["candump", "-L", "-D", "-d", "-r", str(4 << 20), VCAN], stdout=out,
                                stderr=subprocess.PIPE)
        time.sleep(0.2)  # bound before the first frame of interest (the service needs seconds to start)
        try:
            yield
        finally:
            time.sleep(0.1)  # the last frames through the kernel
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=5)
    assert proc.returncode == 0, f"candump exited {proc.returncode}: {err.decode()}"


def ip(*args: str) -> None:
    subprocess.run(["ip", "link", "set", VCAN, *args], check=True)


class Fault:
    """`script` (sh) run once the rig has sent `n` CrankTriggers, counted by a candump of its own:
    at the same point of every run, whenever the service got going. `began`/`ended`: when the
    script started and finished, on the bus clock (time.time())."""

    def __init__(self, n: int, script: str, workdir: Path):
        self.dir = workdir
        wait = f"candump -n {n} {VCAN},{ID['CrankTrigger']:03X}:C00007FF >/dev/null"
        self.proc = subprocess.Popen(["sh", "-c", f"{wait}; date +%s.%N > began; {script}; date +%s.%N > ended"],
                                     cwd=workdir, stderr=subprocess.PIPE, start_new_session=True)

    def finish(self) -> None:
        try:
            _, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:  # the run ended before the n-th trigger: no fault, no candump left over
            os.killpg(self.proc.pid, signal.SIGKILL)
            raise
        assert self.proc.returncode == 0, f"the fault script failed: {err.decode()}"
        self.began, self.ended = self.stamp("began"), self.stamp("ended")

    def stamp(self, name: str) -> float:
        return float((self.dir / name).read_text())


@dataclass
class FaultyRun:
    dir: Path
    fault: Fault
    rig: Any  # the RigReport
    seen: list[Seen]  # what candump saw
    trig: list  # (t, Event) of every trigger
    cmds: list  # (t, Mode, Event, frame) of every command
    log: str  # the service's log


def faulty_run(tmp_path: Path, script: str, attempts: int = 2) -> FaultyRun:
    """A closed-loop run watched by candump, with `script` run after INJECT_AFTER triggers and
    done before the service stops. A run the machine slowed so much that the script outlasted
    it says nothing about the service and is run again (seen with a soak running beside the
    guest: the fault began 0.8 s before the end of the rig's 4 s). Twice is a failure where the
    rig kept real time, and no result where it flagged both runs spoiled (`unjudged`)."""
    late, rigs = [], []
    for n in range(attempts):
        run_dir = tmp_path / f"run{n}"
        run_dir.mkdir()
        fault = Fault(INJECT_AFTER, script, run_dir)
        try:
            with candump(run_dir / "candump.log"):
                rig = closed_loop(run_dir)
        finally:
            fault.finish()
        seen = parse_candump(run_dir / "candump.log")
        trig, cmds = triggers_and_commands(seen)
        if fault.ended < cmds[-1][0]:
            return FaultyRun(run_dir, fault, rig, seen, trig, cmds, (run_dir / "six_rule.log").read_text())
        late.append(f"fault {fault.began:.3f} to {fault.ended:.3f}, service stopped at {cmds[-1][0]:.3f}")
        rigs.append(rig)
        print(f"run {n}: the machine ran too slowly for the fault to fit in the run ({late[-1]}); rig: {rig.line()}")
    unjudged(rigs, f"the machine ran too slowly for the fault to fit in the run, {attempts} times: {late}")


def unjudged(rigs: list, why: str) -> None:
    """A run that cannot be judged: no result (a skip, with the rig's numbers) where the rig
    flagged every run spoiled, as the other closed-loop tests treat a frozen machine; a
    failure where it kept real time, since the test itself is then wrong about its timing."""
    if rigs and all(r.spoiled for r in rigs):
        pytest.skip(f"no result: {why}; the rig could not keep real time: "
                    + "; ".join(f"lateness p50 {r.lateness_us['p50']:.0f} us, p99 {r.lateness_us['p99']:.0f} us"
                                for r in rigs))
    pytest.fail(why)


def config():
    """The shipped defaults on vcan0, the service at the rig's priority: one guest CPU runs rig,
    service and kernel (as in test_vcan.py, where below the rig one run missed 7 updates)."""
    from ptdamp.service.config import Config
    from ptdamp.sim import demo

    cfg = Config()
    return replace(cfg, service=replace(cfg.service, realtime_priority=demo.RIG_PRIORITY),
                   scenario=replace(cfg.scenario, duration=DURATION),
                   bus=replace(cfg.bus, interface="socketcan", channel=VCAN))


def closed_loop(tmp_path: Path, service_record: Path | None = None):
    from ptdamp.sim import demo

    return demo.run_over_bus(config(), "six_rule", "nominal", None, tmp_path, interface="socketcan",
                             channel=VCAN, service_record=service_record)


@dataclass
class Final:
    """The service's counts at stop, from its last log line (the STATUS= text, docs/operation.md "Reading the status")."""
    line: str
    rejected: dict
    send_errors: int
    send_causes: dict
    reopens: int
    overruns: int
    internal_errors: int
    bus_up: bool


def final_status(log_text: str) -> Final:
    assert "Traceback" not in log_text, log_text[-3000:]
    stop = [x for x in log_text.splitlines() if "stopping: final off command" in x]
    assert stop, f"the service did not stop through its shutdown (a crash?): {log_text[-2000:]}"
    line = stop[-1]

    def pairs(text):
        return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", text)} if text not in (None, "none") else {}

    send = re.search(r"send errors (\d+)(?: \[(.*?)\])?", line)
    return Final(line, pairs(re.search(r"rejected (.*?); overruns", line)[1]), int(send[1]), pairs(send[2]),
                 int(re.search(r"reopens (\d+)", line)[1]), int(re.search(r"overruns (\d+)", line)[1]),
                 int(re.search(r"internal errors (\d+)", line)[1]), "bus up" in line)


def signals(f: Seen) -> dict:
    return DBC.get_message_by_frame_id(f.id).decode(f.data, decode_choices=False)


def triggers_and_commands(seen: list[Seen]):
    """The rig's triggers (t, Event) and the service's commands (t, Mode, Event, frame), classic frames only."""
    classic = [f for f in seen if not (f.extended or f.fd)]
    trig = [(f.t, int(signals(f)["Event"])) for f in classic if f.id == ID["CrankTrigger"] and len(f.data) == 8
            and check_profile2_crc(f.data, f.id & 0xFF)]
    cmds = [(f.t, int(s["Mode"]), int(s["Event"]), f) for f in classic if f.id == ID["TorqueCommand"]
            for s in [signals(f)]]
    return trig, cmds


def answered_once(trig, cmds) -> list[str]:
    """What breaks "one TorqueCommand per trigger, after it": a trigger with no or several
    active commands carrying its Event, or a command before its trigger."""
    by_event: dict[int, list[float]] = {}
    for t, mode, ev, _ in cmds:
        if mode != 0:
            by_event.setdefault(ev, []).append(t)
    wrong = []
    for t, ev in trig:
        got = by_event.get(ev, [])
        if len(got) != 1 or not got[0] >= t:
            wrong.append(f"event {ev} at {t:.6f}: commands at {got}")
    return wrong


def assert_same(name: str, from_dump: np.ndarray, from_own: np.ndarray) -> None:
    """Equal to candump's 1 us (a BLF stamp near 1.8e9 s keeps about 0.2 us)."""
    diff = np.nanmax(np.abs(from_dump - from_own)) if from_dump.size else 0.0
    assert np.allclose(from_dump, from_own, rtol=0, atol=2e-6, equal_nan=True), \
        f"{name}: candump's log and the service's differ by up to {diff:g}"


def assert_same_but_at_steps(name: str, from_dump: np.ndarray, from_own: np.ndarray) -> None:
    """As assert_same, except where the series steps: a series sampled at the encoder's stamps
    from other frames (r interpolated between trace pages, u held from the last latch) takes
    the neighbouring value when a stamp within candump's 1 us of another frame's moves across
    it (CI: r differed by 2.37 um at one of 4000 points). There the two may differ by at most
    the step the series makes between its neighbours."""
    diff = np.abs(from_dump - from_own)
    padded = np.concatenate(([from_own[0]], from_own, [from_own[-1]]))
    step = np.maximum(np.abs(padded[1:-1] - padded[:-2]), np.abs(padded[2:] - padded[1:-1]))
    off = np.flatnonzero(diff > 2e-6)
    assert np.all(diff[off] <= step[off] + 2e-6), \
        f"{name}: differs beyond its own steps at {off[diff[off] > step[off] + 2e-6][:5]} (of {from_own.size} points)"
    assert off.size <= 0.01 * from_own.size, f"{name}: {off.size} of {from_own.size} points differ"


def test_candump_sees_one_valid_command_per_trigger_and_report_draws_the_same_run_from_its_log(tmp_path, capsys):
    """The whole closed-loop run as candump -L saw it: one active TorqueCommand per trigger (by
    its Event, after it) and one off at the end; every command's CRC and alive counter checked
    with cantools on candump's bytes (the counter steps by exactly 1: the service encodes one
    command per answer and every send went out); and `ptdamp report` reads candump's log to the
    same run as the service's own recording (its TX frames logged from the kernel's echo, so the
    stamps are the kernel's, as candump's are, to candump's 1 us)."""
    from ptdamp import cli
    from ptdamp.sim import report

    dump, own = tmp_path / "candump.log", tmp_path / "service.log"
    with candump(dump):
        rep = closed_loop(tmp_path, service_record=own)
    seen = parse_candump(dump)
    trig, cmds = triggers_and_commands(seen)
    active = [c for c in cmds if c[1] != 0]
    print(f"candump: {len(seen)} frames, {len(trig)} triggers, {len(active)} active commands, "
          f"{len(cmds) - len(active)} off; rig: {rep.line()}; answer round trip {rep.answer_rtt_us}")
    assert len(trig) == rep.updates + rep.missed >= 90, (len(trig), rep.line())  # candump saw all the rig sent
    assert len(active) == len(trig), f"{len(active)} commands for {len(trig)} triggers"
    assert answered_once(trig, cmds) == []
    assert [c[1] for c in cmds[-1:]] == [0] and len(cmds) == len(active) + 1, "one off command, the last"
    bad_crc = [c[3].data.hex() for c in cmds if not check_profile2_crc(c[3].data, ID["TorqueCommand"] & 0xFF)]
    assert bad_crc == [], f"{len(bad_crc)} of {len(cmds)} commands fail the CRC: {bad_crc[:5]}"
    counters = [c[3].data[1] & 0x0F for c in cmds]
    steps = {(b - a) % 16 for a, b in zip(counters, counters[1:])}
    assert steps == {1}, f"alive counter steps {steps} over {len(counters)} commands: {counters[:40]}"

    from_dump, from_own = report.read(str(dump)), report.read(str(own))
    for name in ("encoder", "triggers", "commands", "ticks", "updates", "missed"):
        a, b = getattr(from_dump, name), getattr(from_own, name)
        assert len(a) == len(b), f"{name}: {len(a)} from candump's log, {len(b)} from the service's"
        if a:
            assert_same(name, np.array(a, float), np.array(b, float))
    fig_dump, fig_own = report.series(from_dump, "candump"), report.series(from_own, "service")
    for name in ("t", "y", "t_upd", "t_k", "u_k", "u_k1", "u_cmd", "weights"):
        assert_same(f"figure series {name}", getattr(fig_dump, name), getattr(fig_own, name))
    for name in ("r", "u"):  # sampled at the encoder's stamps from other frames' values
        assert_same_but_at_steps(f"figure series {name}", getattr(fig_dump, name), getattr(fig_own, name))
    # the command itself on candump's file, in this process (a second interpreter costs seconds in the guest)
    assert cli.main(["report", str(dump), "--out", str(tmp_path / "fig")]) == 0
    said = capsys.readouterr().out
    print(said)
    assert f"{len(from_own.triggers)} triggers, {len(trig)} commands" in said
    assert len(list((tmp_path / "fig").glob("*.png"))) == 3


@pytest.fixture
def fd_capable():
    """vcan0 at the CAN FD MTU (72), which cansend insists on, and back as it was after."""
    was = SYS.joinpath("mtu").read_text().strip()
    ip("down"), ip("mtu", "72"), ip("up")  # vcan refuses an MTU change while up
    yield
    ip("down"), ip("mtu", was), ip("up")


def trigger_bytes(event: int, crc_ok: bool = True) -> str:
    """A CrankTrigger with a good E2E payload (or its CRC flipped), in cansend's hex."""
    m = DBC.get_message_by_name("CrankTrigger")
    payload = m.encode({"CRC": 0, "Counter": 0, "CrankAngle": 0, "EngineSpeed": 1500, "LatchDelay": 0.002,
                        "Event": event}, strict=False)
    data = bytearray(apply_profile2_crc(payload, m.frame_id & 0xFF))
    data[0] ^= 0x00 if crc_ok else 0xFF
    return data.hex().upper()


@as_root
def test_garbage_from_can_utils_is_rejected_by_reason_while_every_trigger_is_answered(tmp_path, fd_capable):
    """In the middle of a closed-loop run: 200 cangen frames of random length and payload on
    the encoder's ID (ten bursts of 20, 10 ms apart: the guest's 100 Hz tick stretched a 1 ms
    gap to 10 ms, and 200 gaps outlasted the run), a 1000-frame burst at full speed there (cangen -g 0, at the rig's
    priority: it holds the one guest CPU while it lasts), a trigger with a bad CRC, a valid
    trigger on the extended ID 0x00000120, a valid trigger as a CAN FD frame and a 64-byte FD
    frame. The counts that follow from the bytes alone are computed from candump's log with
    cantools: `length` (not 8 bytes), `crc` (8 bytes, CRC wrong), `fd` (2). A random payload
    that passes the CRC (1 in 256) goes on to the counter and range checks, whose outcome
    depends on the genuine frames around it; those counts are printed, not predicted. The
    extended frame never reaches the service (its receive filters are for standard IDs), so no
    command answers its Event, nor the bad or the FD trigger's."""
    fake = {"bad_crc": 200, "extended": 201, "fd": 202}
    enc = f"{ID['BodyEncoder']:03X}"
    trg = f"{ID['CrankTrigger']:03X}"
    run = faulty_run(tmp_path, "; ".join([
        f"cangen {VCAN} -I {enc} -L r -D r -g 10 -c 20 -n 200",
        f"cangen {VCAN} -I {enc} -L 8 -D r -g 0 -n 1000",
        f"cansend {VCAN} {trg}#{trigger_bytes(fake['bad_crc'], crc_ok=False)}",
        f"cansend {VCAN} 00000{trg}#{trigger_bytes(fake['extended'])}",
        f"cansend {VCAN} {trg}##0{trigger_bytes(fake['fd'])}",
        f"cansend {VCAN} {enc}##1{'A5' * 64}"]))
    final = final_status(run.log)
    to_service = [f for f in run.seen if f.id in SERVICE_RX and not f.extended]
    expected = {"fd": sum(f.fd for f in to_service),
                "length": sum(not f.fd and len(f.data) != 8 for f in to_service),
                "crc": sum(not f.fd and len(f.data) == 8 and not check_profile2_crc(f.data, f.id & 0xFF)
                           for f in to_service)}
    rig_trig = [t for t in run.trig if t[1] not in fake.values()]
    t0 = run.trig[0][0]
    print(f"service: {final.line}\nexpected from candump's bytes: {expected}; {len(run.seen)} frames; garbage sent "
          f"from {run.fault.began - t0:.2f} s to {run.fault.ended - t0:.2f} s of the run; rig: {run.rig.line()}")
    assert {k: final.rejected.get(k, 0) for k in expected} == expected, final.line
    # cangen's random length is 8 half the time, 0..7 otherwise: about 100 of the 200 are short
    assert expected["fd"] == 2 and expected["length"] > 50 and expected["crc"] > 1000, expected
    assert final.internal_errors == 0 and final.bus_up, final.line
    assert len(rig_trig) == run.rig.updates + run.rig.missed and answered_once(rig_trig, run.cmds) == []
    assert [c for c in run.cmds if c[2] in fake.values()] == [], "a command answered a trigger that was garbage"


def first_after(seen: list[Seen], t: float, ids: set[int]) -> float | None:
    return next((f.t for f in seen if f.t > t and f.id in ids and not f.extended), None)


@as_root
def test_vcan0_down_and_up_mid_run_is_counted_survived_and_recovered(tmp_path):
    """`ip link set vcan0 down`, 0.5 s, `up`, after 25 triggers. While down every send fails and
    is counted; the encoder times out and the service falls back; it reopens once the link is
    back (one reopen: a channel that is down is not opened, drivers/open_bus.py) and answers every
    trigger from its first frame after the outage on. The only time limit is the port's
    promise: the next open is tried within its largest back-off, BusPort.BACKOFF_MAX (2 s)."""
    from ptdamp.drivers.bus import BusPort

    try:
        run = faulty_run(tmp_path, f"ip link set {VCAN} down && date +%s.%N > down_at && sleep 0.5 && "
                                   f"ip link set {VCAN} up && date +%s.%N > up_at")
    finally:
        ip("up")  # whatever happened, the next test finds vcan0 up
    log, seen, trig, cmds, rep = run.log, run.seen, run.trig, run.cmds, run.rig
    final = final_status(log)
    down_at, up_at = run.fault.stamp("down_at"), run.fault.stamp("up_at")
    back = first_after(seen, up_at, SERVICE_TX)
    first_cmd = first_after(seen, up_at, {ID["TorqueCommand"]})
    # the daemon logs each change of mode: the last before the reopen is the outage's, the first after it the recovery
    during, after_back = log.split("back after", 1)
    modes = [re.findall(r"mode (active|fallback)$", part, re.M) for part in (during, after_back)]
    status_back = next(f for f in seen if f.t > up_at and f.id == ID["ControllerStatus"])
    print(f"service: {final.line}\noutage {up_at - down_at:.3f} s; service's first frame {back - up_at:.3f} s and "
          f"first command {first_cmd - up_at:.3f} s after the link was up; modes logged before and after the "
          f"reopen {modes}; first status back: {signals(status_back)}; rig: {rep.line()}")
    assert "bus socketcan:vcan0 down" in log and "back after" in log, log[-2000:]
    assert final.reopens == 1 and final.bus_up, final.line
    assert final.send_causes.get("down", 0) > 0 and final.send_errors == sum(final.send_causes.values()), final.line
    assert set(final.send_causes) <= {"down", "ENETDOWN"}, final.line
    assert modes[0][-1:] == ["fallback"], modes
    assert int(signals(status_back)["Faults"]) & 16, "the first status after the outage shows no bus fault"
    assert back - up_at <= BusPort.BACKOFF_MAX and first_cmd - up_at <= BusPort.BACKOFF_MAX + 0.06, \
        (back - up_at, first_cmd - up_at)  # + the longest crank interval (50 ms) to the rig's next trigger
    # Triggers are answered in order, so the outage's are those after the last one answered
    # before it and before the service's first frame back (queued when the link went, or sent
    # while the service was away): they may have lost their answer, but never got two. Every
    # other trigger must have its one answer.
    answered_before = {ev for t, mode, ev, _ in cmds if mode != 0 and t < run.fault.began}
    last = max(t for t, ev in trig if ev in answered_before)
    before, after = [t for t in trig if t[0] <= last], [t for t in trig if t[0] > back]
    if not (len(before) >= INJECT_AFTER // 2 and len(after) >= 20):
        unjudged([rep], f"{len(before)} triggers answered before the outage, {len(after)} after it: not the middle "
                        f"of a run")
    assert answered_once(before + after, cmds) == []
    answers = [ev for _, mode, ev, _ in cmds if mode != 0]
    assert len(answers) == len(set(answers)), "a trigger answered twice"
    assert final.internal_errors == 0, final.line
    # Back to active takes encoder frames fresher than the encoder timeout after the outage. A
    # rig that runs later than that keeps the service in fallback, rightly (a CI guest had
    # the rig 40 ms late at p50 and 2.6 s at most, no "mode active" after the reopen).
    if "active" not in modes[1]:
        unjudged([rep], f"the service never went active again after the reopen: modes logged {modes[1]}")


@as_root
def test_a_full_transmit_queue_is_counted_as_enobufs_and_the_loop_keeps_its_period(tmp_path):
    """vcan0 has no queue of its own (noqueue), so a full one is made: `tc qdisc add dev vcan0
    root pfifo limit 0` refuses every frame with ENOBUFS, as a full queue of a real adapter
    does. For 1 s the service (no rig: the queue would take its frames too) sends into it. Every
    send error must be ENOBUFS, the port must stay up (no reopen), and the loop must have gone on
    ticking: its tick trace (page 3, TickTime on the tick grid) resumes after the window, and
    the ENOBUFS count is the frames of the ticks missing from candump's log, 5 per tick (the
    status and the 4 trace pages), give or take one tick at each edge and less any period the
    service counted as overrun."""
    from ptdamp.sim.service_process import ServiceProcess

    cfg = config()
    h = cfg.controller.period
    dump = tmp_path / "candump.log"
    with candump(dump):
        service = ServiceProcess(tmp_path, cfg, name="enobufs")
        try:
            service.wait_running()
            time.sleep(0.5)
            subprocess.run(["tc", "qdisc", "add", "dev", VCAN, "root", "pfifo", "limit", "0"], check=True)
            try:
                time.sleep(1.0)
            finally:
                subprocess.run(["tc", "qdisc", "del", "dev", VCAN, "root"], check=True)
            time.sleep(0.5)
        finally:
            code = service.stop()
    final = final_status(service.log_path.read_text())
    ticks = [int(signals(f)["TickTime"]) for f in parse_candump(dump)
             if f.id == ID["ControllerTrace"] and (f.data[1] >> 4) == 3]
    gaps = [round(((b - a) % 2**32) * 1e-6 / h) for a, b in zip(ticks, ticks[1:])]
    lost = sum(g - 1 for g in gaps)  # ticks whose page 3 never reached the bus
    print(f"service: {final.line}\n{len(ticks)} ticks seen, {lost} lost in gaps {[g for g in gaps if g > 1]}")
    assert code == 0, final.line
    enobufs = final.send_causes.get("ENOBUFS", 0)
    assert enobufs > 0 and final.send_errors == enobufs, final.line
    assert final.reopens == 0 and final.bus_up and final.internal_errors == 0, final.line
    assert [g for g in gaps if g > 1] and len(ticks) > 0.5 / h, gaps  # ticks before and after the window
    per_tick = 5  # ControllerStatus and ControllerTrace pages 0, 1, 3, 4
    assert per_tick * (lost - final.overruns) - per_tick <= enobufs <= per_tick * lost + per_tick, \
        (enobufs, lost, final.overruns)


def tsc1_checksum(data: bytes, can_id: int) -> int:
    """TSC1's message checksum written here from the published formula (J1939-71 as engine
    makers publish it: bytes 1-7, the counter nibble and the four ID bytes summed, folded as
    (((s >> 6) & 3) + (s >> 3) + s) & 7), not taken from the project's drivers."""
    s = sum(data[:7]) + (data[7] & 0x0F) + sum(can_id.to_bytes(4, "little"))
    return (((s >> 6) & 3) + (s >> 3) + s) & 7


def example_config(name: str):
    """A worked example of configs/examples/ on vcan0, the service at the rig's priority."""
    from ptdamp import configs
    from ptdamp.service.config import load
    from ptdamp.sim import demo

    cfg = load(str(configs.path("examples") / name / "ptdamp.toml"))
    return replace(cfg, service=replace(cfg.service, realtime_priority=demo.RIG_PRIORITY),
                   scenario=replace(cfg.scenario, duration=DURATION),
                   bus=replace(cfg.bus, interface="socketcan", channel=VCAN))


def example_run(tmp_path: Path, name: str):
    """A closed-loop run of a worked example on vcan0 under candump: its DBC (cantools), the
    rig's report and what candump saw."""
    from ptdamp.sim import demo

    db = cantools.database.load_file(str(ROOT / "configs" / "examples" / name / "rig.dbc"))
    dump = tmp_path / "candump.log"
    with candump(dump):
        rep = demo.run_over_bus(example_config(name), "six_rule", "nominal", None, tmp_path,
                                interface="socketcan", channel=VCAN)
    seen = parse_candump(dump)
    print(f"candump: {len(seen)} frames; rig: {rep.line()}")
    return db, rep, seen


def test_candump_sees_the_j1939_example_on_its_own_ids_with_every_checksum_good(tmp_path):
    """The J1939 example (configs/examples/j1939/) on vcan0, as candump saw it and as its DBC
    decodes it with cantools directly: the service sends on its 29-bit IDs only (TSC1 from
    source address 0x2A and its diagnostics on proprietary-B IDs), one active TSC1 per crank
    frame and an off at stop, every TSC1's counter stepping 0-7 by one and its checksum good by
    the formula written in this file; the diagnostics' profile 2 CRCs good with their data IDs
    (cantools)."""
    db, rep, seen = example_run(tmp_path, "j1939")
    ours = {0x0C00002A: "TSC1", 0x18FF302A: 0x30, 0x18FF312A: 0x31, 0x18FF322A: 0x32}
    rigs = {0x18FF2090, 0x18FF2190, 0x08FF1080, 0x0CF00400}
    assert {f.id for f in seen} <= set(ours) | rigs and all(f.extended for f in seen)
    cranks = [f for f in seen if f.id == 0x08FF1080]
    tsc1 = [f for f in seen if f.id == 0x0C00002A]
    modes = [db.decode_message(f.id, f.data, decode_choices=False)["EngOverrideCtrlMode"] for f in tsc1]
    assert len(cranks) == rep.updates + rep.missed >= 90, (len(cranks), rep.line())
    assert modes[:-1] == [2] * len(cranks) and modes[-1] == 0, "one torque-control TSC1 per crank frame, then off"
    bad = [f.data.hex() for f in tsc1 if f.data[7] >> 4 != tsc1_checksum(f.data, f.id)]
    assert bad == [], f"{len(bad)} of {len(tsc1)} TSC1 frames fail the checksum: {bad[:5]}"
    counters = [f.data[7] & 0x0F for f in tsc1]
    assert {(b - a) % 8 for a, b in zip(counters, counters[1:])} == {1} and max(counters) == 7
    for can_id, data_id in ours.items():
        if can_id != 0x0C00002A:
            frames = [f for f in seen if f.id == can_id]
            assert frames and all(check_profile2_crc(f.data, data_id) for f in frames), hex(can_id)


def test_candump_sees_the_classic_example_with_profile_5_on_every_frame(tmp_path):
    """The classic example (configs/examples/classic_p5/) on vcan0: every frame of both sides
    on the example's 11-bit IDs, every profile-5 CRC good with the data ID its configuration
    gives (cantools), one active command per crank frame and an off at stop, no trace."""
    from cantools.autosar.end_to_end import check_profile5_crc

    db, rep, seen = example_run(tmp_path, "classic_p5")
    p5 = {0x0A1: 0x00A1, 0x0B0: 0x00B0, 0x0C8: 0x00C8, 0x1F0: 0x01F0}
    p2 = {0x3F0: 0xF0, 0x3F1: 0xF1}  # ptdamp's status and supervisor status: the low byte of the ID
    assert {f.id for f in seen} <= set(p5) | set(p2) and not any(f.extended for f in seen)
    bad = [(hex(f.id), f.data.hex()) for f in seen
           if not (check_profile5_crc(f.data, p5[f.id]) if f.id in p5 else check_profile2_crc(f.data, p2[f.id]))]
    assert bad == [], f"{len(bad)} of {len(seen)} frames fail their CRC: {bad[:5]}"
    cranks = [f for f in seen if f.id == 0x0B0]
    cmds = [db.decode_message(f.id, f.data, decode_choices=False) for f in seen if f.id == 0x1F0]
    assert len(cranks) == rep.updates + rep.missed >= 90, (len(cranks), rep.line())
    active = [c for c in cmds if c["TrqReqMode"] != 0]
    assert len(active) == len(cranks) and cmds[-1]["TrqReqMode"] == 0
    events = {int(db.decode_message(f.id, f.data)["SyncCnt"]) for f in cranks}
    assert {int(c["TrqReqSync"]) for c in active} == events

"""The daemon under a rig's load, as a real process on udp_multicast.

    python bench/daemon_load.py [--seconds 60] [--triggers 5000] [--strategy six_rule] [--warm-answer false]

Phase 1 (--seconds): the rig's traffic (1 kHz encoder, 100 Hz demand, a trigger every
37 ms): the daemon's CPU share and its resident memory after start-up and at the end.
Phase 2: triggers every --trigger-every s (default the rig's 37 ms) until --triggers were answered: the latency from the
trigger's receive timestamp to the command handed to the bus, as the daemon measures it
(targets: p99 <= 200 us). Also the round trip as the rig sees it.
"""
import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _report import percentiles, write  # noqa: E402
from tests.rig_peer import RigPeer, ServiceProcess, free_udp_port  # noqa: E402


def proc_stat(pid: int) -> tuple[float, int]:
    """(CPU seconds used, resident kB) of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / 100.0  # utime + stime in clock ticks (USER_HZ = 100)
    rss = int(re.search(r"VmRSS:\s+(\d+)", Path(f"/proc/{pid}/status").read_text()).group(1))
    return cpu, rss


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--triggers", type=int, default=5000)
    ap.add_argument("--trigger-every", type=float, default=0.037,
                    help="phase 2 trigger interval (s); the rig's is 28-50 ms, smaller loads the daemon harder")
    ap.add_argument("--strategy", default="six_rule", help="the daemon's strategy (results: daemon_load_STRATEGY)")
    ap.add_argument("--warm-answer", choices=("true", "false"), default="true",
                    help="[service] warm_answer: false for what the loop's warm-up costs (results: ..._cold)")
    args = ap.parse_args()
    port = free_udp_port()
    tmp = Path(tempfile.mkdtemp())
    proc = ServiceProcess(tmp, f'[controller]\nstrategy = "{args.strategy}"\n[bus]\ninterface = "udp_multicast"\n'
                               f'port = {port}\n[service]\nwarm_answer = {args.warm_answer}\n', name="rig")
    peer = RigPeer(port)
    proc.wait_for("READY=1", 20.0, while_doing=lambda: peer.play(0.1))
    peer.play(2.0)
    cpu0, rss_start = proc_stat(proc.pid)
    t0 = time.monotonic()
    samples = []
    while time.monotonic() - t0 < args.seconds:
        peer.play(min(5.0, args.seconds - (time.monotonic() - t0)))
        samples.append((round(time.monotonic() - t0, 1), proc_stat(proc.pid)[1]))
    cpu1, rss_end = proc_stat(proc.pid)
    wall = time.monotonic() - t0

    sent0 = len(peer.sent_events)
    heard0 = len(peer.heard.commands)
    # round trip as the rig sees it: trigger sent -> command received (both timestamps on this host)
    rtt = []
    orig_send = peer.send

    def send_and_stamp(name, signals, corrupt=None):
        orig_send(name, signals, corrupt)
        if name == "CrankTrigger":
            peer._trigger_sent = peer.bus.last_send_at  # the instant before it went out
    peer.send = send_and_stamp
    while len(peer.heard.commands) - heard0 < args.triggers:
        n = len(peer.heard.commands)
        peer.play(0.2 if args.trigger_every < 0.02 else 2.0, trigger_every=args.trigger_every)
        rtt += [t - peer._trigger_sent for t, _ in peer.heard.commands[n:]][-1:]  # the last one is unambiguous
    answered = len(peer.heard.commands) - heard0
    sent = len(peer.sent_events) - sent0
    proc.stop(10.0)
    peer.close()
    text = proc.log_path.read_text()
    lat = re.search(r"answer latency: p50 (\d+) us, p99 (\d+) us, p99.9 (\d+) us over (\d+) triggers", text)
    name = "daemon_load" + ("" if args.strategy == "six_rule" else f"_{args.strategy}") + \
        ("" if args.warm_answer == "true" else "_cold")
    write(name, {
        "strategy": args.strategy, "warm_answer": args.warm_answer == "true",
        "phase1_rig_traffic_s": round(wall, 1),
        "daemon_cpu_share_percent": round(100 * (cpu1 - cpu0) / wall, 1),
        "rss_kB_after_startup": rss_start, "rss_kB_at_end": rss_end, "rss_growth_kB": rss_end - rss_start,
        "rss_kB_every_5s": samples,
        "phase2_trigger_every_s": args.trigger_every, "phase2_triggers_sent": sent, "phase2_commands_heard": answered,
        "answer_latency_in_daemon_us": {"p50": int(lat.group(1)), "p99": int(lat.group(2)),
                                        "p99_9": int(lat.group(3)), "n (last 65536 of the run)": int(lat.group(4))},
        "target_p99_us": 200,
        "rig_round_trip_trigger_sent_to_command_received": percentiles(rtt),
        "daemon_log_tail": text.strip().splitlines()[-3:],
    })


if __name__ == "__main__":
    main()

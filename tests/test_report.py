"""`ptdamp report` and the figures: the target where it is known, the error on the tip-in.

Before its first input the service's target is a placeholder of 0 mm (the first body sample
sets it where the body rests, control/reference.py): drawn, the dashed line started there and
jumped to -20 mm. A daemon runs in-process here, ticking before the rig's frames come, and
taking the first one in only after the tick that follows its send stamp, as the rig's log
shows it.
"""
from dataclasses import replace
from pathlib import Path

import numpy as np

from ptdamp.drivers.codec import RIG_TX, Codec
from ptdamp.drivers.frame import Frame
from ptdamp.drivers.record import Recorder
from ptdamp.service import checks
from ptdamp.service.config import Config
from ptdamp.service.daemon import Daemon
from ptdamp.sim import figures, report, study
from tests.fake_port import FakePort

RIG = Codec(produce=RIG_TX, consume=())
PERIOD = 0.030


def _frame(name, signals, t) -> Frame:
    return replace(RIG.encode(name, signals), timestamp=t)


def _run(tmp_path: Path, start: float):
    """Ticks every 30 ms from t0; the rig's encoder (1 kHz) and demand (-3 N, 100 Hz) from
    `start` to 0.3 s, each delivered 0.5 ms after its stamp. Returns the daemon's port log."""
    path = tmp_path / "rig.toml"
    path.write_text("")
    port = FakePort()
    daemon = Daemon(checks.check(str(path)), port)
    t0 = 1.8e9
    timeline = [(t + 5e-4, _frame("BodyEncoder", {"Position": -0.02}, t)) for t in np.arange(t0 + start, t0 + 0.3, 1e-3)]
    timeline += [(t + 5e-4, _frame("DriverDemand", {"Force": -3.0}, t)) for t in np.arange(t0 + start, t0 + 0.3, 0.01)]
    timeline.sort(key=lambda x: x[0])
    deadline = t0 + PERIOD
    for now in np.arange(t0, t0 + 0.3, 1e-4):
        while timeline and timeline[0][0] <= now:
            port.queued.append(timeline.pop(0)[1])
        port.now = now
        if now >= deadline:
            daemon.tick(deadline)
            deadline += PERIOD
        else:
            daemon.drain()
            daemon.learn()
    return port.log, t0


def _write(path: Path, frames) -> str:
    rec = Recorder(str(path))
    for frame, rx in frames:
        rec.write(frame, rx)
    rec.close()
    return str(path)


def test_the_target_is_drawn_from_the_first_tick_that_had_an_input_in_the_services_log_and_the_rigs(tmp_path):
    # the rig's first frames are stamped 0.2 ms before the tick at 120 ms and reach the service after it
    log, t0 = _run(tmp_path, 0.1198)
    own = report.read(_write(tmp_path / "service.log", log))
    assert [round(t - t0, 6) for t, _ in own.target][:2] == [0.15, 0.18]
    assert all(abs(r + 0.02) < 1e-3 for _, r in own.target)  # -3 N on K_B: -20 mm, never the placeholder
    before = [r for t, _, _, r in own.ticks if t < t0 + 0.15]
    assert len(before) >= 3 and all(r == 0.0 for r in before)  # what is left out is the placeholder
    # the rig's log: its first frame stamped at its send, before the trace of the tick that lacked it
    first = next(i for i, (_, rx) in enumerate(log) if rx)
    trace_of_120 = next(i for i, (f, rx) in enumerate(log) if not rx and f.timestamp > t0 + 0.120)
    assert first > trace_of_120
    rigs = log[:trace_of_120] + [(replace(log[first][0], timestamp=t0 + 0.1198), False)] + \
        [x for i, x in enumerate(log[trace_of_120:], trace_of_120) if i != first]
    from_rig = report.read(_write(tmp_path / "rig.log", rigs))
    assert from_rig.target == own.target
    # a log begun after the service had received frames: its counts lead the log's
    late = log[:first] + log[first + 40:]
    assert report.read(_write(tmp_path / "late.log", late)).target[0][0] > own.target[0][0]
    s = report.series(own, "six_rule")
    t_first = own.target[0][0] - own.encoder[0][0]
    assert np.isnan(s.r[s.t < t_first]).all() and not np.isnan(s.r[s.t >= t_first]).any()


def test_an_offline_run_knows_its_target_from_t0_and_its_error_panel_is_on_the_tip_in():
    cfg = Config()
    run = study.run_one(cfg, study.RunSpec("six_rule", 3, 0, PERIOD, "nominal"), record=True)
    s = figures.Series.from_run("six_rule", run)
    assert not np.isnan(s.r).any() and s.r[0] == cfg.scenario.force_before / cfg.plant.K_B
    lo, hi = figures.tip_in(s)
    sc = cfg.scenario
    assert sc.t_step <= lo + 0.1 <= sc.t_step + sc.ramp and hi - lo == 1.6
    sel = (s.t >= lo) & (s.t <= hi)
    # where the methods differ: the error there is most of the run's
    e = s.y - s.r
    assert np.dot(e[sel], e[sel]) > 0.9 * np.dot(e, e)
    untraced = replace(s, r=np.full(len(s.t), np.nan))
    assert figures.tip_in(untraced) is None

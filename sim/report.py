"""`ptdamp report LOG`: the figures of a run drawn from its bus log alone, decoded through
the DBC, so any recorded run (from the rig, the demo or the simulator unit) can be looked at.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ptdamp.drivers.codec import CONTROLLER_RX, CONTROLLER_TX, PAGE_OF, Codec, each
from ptdamp.drivers.mapping import Mapping
from ptdamp.drivers.messages import ActuatorReport, CommandSample, DemandSample, EncoderSample, Trigger
from ptdamp.drivers.record import read_log
from ptdamp.service.config import ActuatorSpec
from ptdamp.service.control.latches import Latch

from . import figures
from .replay import STAMP_MOD, unwrap


@dataclass
class LogContents:
    encoder: list = field(default_factory=list)  # (t, X_B measured)
    triggers: list = field(default_factory=list)  # (t, event, latch delay)
    commands: list = field(default_factory=list)  # (t, torque, mode, event)
    ticks: list = field(default_factory=list)  # (t, u_k, u_k1, r)
    # (t, r) of the ticks whose target the service knew: from the first that had an input setting it
    target: list = field(default_factory=list)
    updates: list = field(default_factory=list)  # (t, u_k, u_k1, u_cmd, t_star, r, w1..w6)
    missed: list = field(default_factory=list)  # trigger times of the updates the actuator missed
    feedback: list = field(default_factory=list)  # (t, applied torque, event, latch, held for) of ActuatorFeedback


def read(path: str, latch_window: float = ActuatorSpec.latch_window, mapping: Mapping | None = None) -> LogContents:
    """Decode a log through `mapping` (the shipped contract by default). The service sends a
    tick's trace as pages 0, 1, 3, 4 and an update's as pages 0, 1, 2, 4, in order, and the n-th
    update trace belongs to the n-th command. A trigger is missed when no command with its Event is
    stamped within `latch_window` after it: the rule the virtual rig applies to the same stamps,
    so both count the same misses. A log that holds the actuator's own reports
    (ActuatorFeedback) says which updates it missed, the ones it was made to miss between the
    service and the engine too (sim/actuator.py): those count then."""
    codec = Codec(CONTROLLER_RX, CONTROLLER_TX, mapping=mapping)
    tx = set(codec.tx_ids())
    out = LogContents()
    groups: list[dict] = []
    received = 0  # the frames of the log the service would have received, as page 4 counts them
    # `received` with the first frame that sets the service's target: its first body sample
    # (the rest position) or demand; a fixed demand sets it at the first tick
    first_input = None if codec.mapping.fixed_demand is None else 0
    for frame in read_log(path):
        received += frame.arbitration_id not in tx
        for got in each(codec.read(frame)):
            t = frame.timestamp
            if isinstance(got, (EncoderSample, DemandSample)) and first_input is None:
                first_input = received
            if isinstance(got, EncoderSample):
                out.encoder.append((t, got.x_b))
            elif isinstance(got, Trigger):
                out.triggers.append((t, got.event, got.latch_delay))
            elif isinstance(got, CommandSample):
                # a command that echoes no event (TSC1) is for the newest trigger before it, as
                # the actuator takes it for the update that is open (sim/rig.py)
                event = got.event if got.event is not None else out.triggers[-1][1] if out.triggers else -1
                out.commands.append((t, got.torque, 1 if got.mode is None else got.mode, event))
            elif isinstance(got, ActuatorReport):
                out.feedback.append((t, got.torque, got.event, got.latch, got.held_for))
            elif type(got) in PAGE_OF:
                page = PAGE_OF[type(got)]
                if page == 0 or not groups:
                    groups.append({"t": t, "received": received})
                groups[-1][page] = got
    active = iter([c for c in out.commands if c[2] != 0])
    for g in groups:
        if 0 not in g or 1 not in g:
            continue
        p0, p1 = g[0], g[1]
        if 2 in g:
            cmd = next(active, None)
            t_upd = cmd[0] if cmd else g["t"]
            out.updates.append((t_upd, p0.u_k, p0.u_k1, p0.u_cmd, p1.t_star, p1.r, *g[2].weights))
        else:
            out.ticks.append((g["t"], p0.u_k, p0.u_k1, p1.r))
    out.target = _known_target(groups, first_input)
    answered: dict[int, list[float]] = {}
    for t, _, _, ev in out.commands:
        answered.setdefault(ev, []).append(t)
    if out.feedback:  # each report belongs to the latest trigger with its Event before it
        missed = {max((tt for tt, e, _ in out.triggers if e == ev and tt < tf), default=None)
                  for tf, _, ev, latch, _ in out.feedback if latch == Latch.MISSED}
        out.missed = sorted(missed - {None})
    else:
        out.missed = [t for t, ev, _ in out.triggers
                      if not any(t < tc <= t + latch_window for tc in answered.get(ev, []))]
    return out


def _known_target(groups: list[dict], first_input: int | None) -> list:
    """The ticks' (t, r) from the first tick that had taken in an input setting the target. Before
    it the service's target is a placeholder of 0 mm (control/reference.py): drawn, it jumped to
    the real one. Page 4 says how many frames received a tick had taken in; a log counts them
    from its own start, the service from its own, so the difference is the largest lead of the
    one over the other, which a tick with all its input taken in shows (each tick takes in all
    it has received first). A rig's log stamps a frame when the rig sent it, before the service
    had it: a tick just after that stamp may still have lacked it, and its count says so."""
    traced = [g for g in groups if 0 in g and 1 in g and 3 in g and 4 in g]
    if first_input is None or not traced:
        return []
    lead = max((g[4].taken_in - g["received"] + 2**31) % 2**32 - 2**31 for g in traced)
    # at the tick's own instant (page 3), not its trace's: an idle loop sends that a period late
    return [(unwrap(int(round(g[3].t_k * 1e6)), STAMP_MOD, round(g["t"] * 1e6)) / 1e6, g[1].r) for g in traced
            if (g[4].taken_in - lead - first_input + 2**31) % 2**32 - 2**31 >= 0]


def series(log: LogContents, label: str) -> figures.Series:
    enc = np.array(log.encoder)
    t0 = enc[0, 0]
    t = enc[:, 0] - t0
    # the target comes with the trace, from the first tick that knew it: before it, and on a bus
    # without a trace, there is none to draw
    known = np.array(log.target).reshape(-1, 2)
    r = np.full(len(t), np.nan)
    if len(known):
        after = enc[:, 0] >= known[0, 0]
        r[after] = np.interp(enc[after, 0], known[:, 0], known[:, 1])
    cmds = np.array([c for c in log.commands if c[2] != 0])
    trig = {ev: (tt, d) for tt, ev, d in log.triggers}
    if log.feedback:  # the actuator's word: the force it applied, from each report on
        fb = np.array(log.feedback)
        idx = np.searchsorted(fb[:, 0], enc[:, 0], side="right") - 1
        u = np.where(idx >= 0, fb[np.clip(idx, 0, None), 1], np.nan)
        return _series(log, label, t, enc, r, u, t0)
    # the applied force: each command from its trigger's latch instant on
    latch = np.array([trig[int(ev)][0] + trig[int(ev)][1] if int(ev) in trig else tc
                      for tc, _, _, ev in cmds]) if len(cmds) else np.zeros(0)
    order = np.argsort(latch)
    idx = np.searchsorted(latch[order], enc[:, 0], side="right") - 1
    u = np.where(idx >= 0, cmds[order][np.clip(idx, 0, None), 1], np.nan) if len(cmds) else np.zeros(len(t))
    return _series(log, label, t, enc, r, u, t0)


def _series(log: LogContents, label: str, t, enc, r, u, t0) -> figures.Series:
    upd = np.array(log.updates).reshape(-1, 12)
    return figures.Series(label, t, enc[:, 1], r, u, upd[:, 0] - t0, upd[:, 0] - t0 - upd[:, 4], upd[:, 1],
                          upd[:, 2], upd[:, 3], upd[:, 6:12])


def draw(path: str, out: Path, label: str | None = None,
         latch_window: float = ActuatorSpec.latch_window, mapping: Mapping | None = None) -> list[Path]:
    log = read(path, latch_window, mapping)
    label = label or Path(path).stem
    s = series(log, label)
    untraced = "" if log.ticks or log.updates else "; no trace on this bus: no target, u(k), u(k+1) or weights"
    title = f"{label} (from the bus log {Path(path).name}; {len(log.missed)} missed updates{untraced})"
    return [figures.response([s], out / f"{label}_response.png", title),
            figures.rule_weights(s, out / f"{label}_rule_weights.png", title),
            figures.commands(s, out / f"{label}_commands.png", title)]

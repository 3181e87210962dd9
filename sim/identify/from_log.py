"""One log as an Experiment: the encoder's samples put back on their grid, and the force the
actuator applied from each latch instant (docs/identification.md, "What it reads").

A log stamps a frame when its recorder took it, a little after the rig sent it and with the
recorder's jitter; the encoder samples at a fixed rate. So the sample instants are the line
through the stamps (a robust fit: a late stamp does not pull it), and the latch instants are
the actuator's own chain of HeldFor (each the time since the previous latch, on the rig's
grid) placed on the stamps of its reports. A rig whose actuator sends no report gives the
latch instants by its triggers and their LatchDelay, the force by the command answering each.
"""
from __future__ import annotations


import numpy as np

from ptdamp.drivers.record import cut_tail
from ptdamp.service.config import Config
from ptdamp.service.control.latches import Latch

from .. import report
from .experiment import DT, Experiment
from .fit import IdentifyError


def experiment(path: str, cfg: Config, name: str | None = None) -> Experiment:
    if cut := cut_tail(path):
        raise IdentifyError(f"{path}: its last line is cut off ({cut} bytes after the last whole frame): a crash or "
                            f"a copy cut short; `ptdamp export {path} --to whole.log` keeps its whole frames")
    try:
        log = report.read(path, cfg.actuator.latch_window, cfg.mapping())
    except (ValueError, OSError, EOFError, KeyError) as exc:  # python-can's readers raise these on a damaged file
        raise IdentifyError(f"{path}: cannot be read to its end ({type(exc).__name__}: {exc}): truncated or "
                            "damaged; a log written by ptdamp's record is readable up to a crash") from exc
    if len(log.encoder) < 2:
        raise IdentifyError(f"{path}: no body_position frames in it: is it a log of this rig's bus, "
                            f"decoded with {cfg.bus.dbc or 'the shipped DBC'}?")
    period = 1.0 / cfg.encoder.rate
    stride = int(round(period / DT))
    t_grid, index = sample_grid(np.array([t for t, _ in log.encoder]), period)
    y = np.full(index[-1] + 1, np.nan)
    y[index] = [x for _, x in log.encoder]
    if log.feedback:
        stamps, forces, source = _latches_by_feedback(log, t_grid[0], cfg.actuator.command_timeout)
    elif log.triggers and log.commands:
        stamps, forces, source = _latches_by_commands(log, cfg)
    else:
        raise IdentifyError(f"{path}: neither ActuatorFeedback nor crank triggers with commands: the instants the "
                            "force changed are not in it")
    at = np.round((stamps - t_grid[0]) / DT).astype(np.int64)
    keep = at < len(y) * stride
    at, forces = at[keep], forces[keep]
    if len(at) == 0:
        raise IdentifyError(f"{path}: no latch falls inside the encoder's samples")
    # the force before the first latch inside the log is the one the first latch in it replaced: unknown,
    # taken as the first (the log opens on a settled rig, docs/identification.md)
    before = at < 0
    if before.any():
        last = int(np.flatnonzero(before)[-1])
        at, forces = np.concatenate([[0], at[last + 1:]]), np.concatenate([[forces[last]], forces[last + 1:]])
    return Experiment(name or path, float(t_grid[0]), stride, y, at, forces, source)


def sample_grid(stamps: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """The grid instants and the grid index of each stamped sample. A frame is never early,
    only late (by less than 3/4 of a period, mostly), and a late one is followed by others
    caught up at once: so a frame is at most the sample its stamp rounds down to on the line
    under the stamps, and before the next frame's. Indices from the last frame back, then the
    line again through them (lower_line), three times."""
    # first on the configured rate from the first frames' floor (a clock off by 50 ppm drifts a
    # quarter period in 5 s only), then on the line through the indices found
    slope, start = period, float(np.min(stamps[:200] - np.arange(min(200, len(stamps))) * period))
    for _ in range(3):
        most = np.floor((stamps - start) / slope + 0.25).astype(np.int64)
        # index[j] = min(most[j], index[j + 1] - 1), from the last frame back
        index = np.minimum.accumulate((most - np.arange(len(stamps)))[::-1])[::-1] + np.arange(len(stamps))
        index -= index[0]
        slope, start = lower_line(index, stamps)
    return start + np.arange(index[-1] + 1) * slope, index


def lower_line(x: np.ndarray, y: np.ndarray, block: int = 200) -> tuple[float, float]:
    """The line under the points (x increasing): fitted to the least of each block of x, taken
    about a first slope (the median one), then again without the blocks whose least sits well
    above it (a stretch where the rig or the recorder ran late for a whole block does not lift it)."""
    x = np.asarray(x, dtype=float)
    dx = np.diff(x)
    s0 = float(np.median(np.diff(y)[dx > 0] / dx[dx > 0])) if (dx > 0).any() else 0.0
    r = y - y[0] - s0 * (x - x[0])
    edges = range(0, len(x), block)
    at = [i + int(np.argmin(r[i:i + block])) for i in edges]
    bx, by = x[at] - x[0], r[at]
    keep = np.ones(len(bx), dtype=bool)
    for _ in range(3):
        slope, start = np.polyfit(bx[keep], by[keep], 1) if keep.sum() >= 2 else (0.0, float(by.min()))
        above = by - (start + slope * bx)
        spread = 1.4826 * float(np.median(np.abs(above - np.median(above)))) + 1e-9
        keep = above <= np.median(above) + 3.0 * spread
    slope += s0
    return float(slope), float(y[0] + start - slope * x[0])


PINNED = 0.655  # s: HeldFor's largest value; a longer hold is pinned there (docs/bus.md)


def _latches_by_feedback(log: report.LogContents, t0: float, timeout: float) -> tuple[np.ndarray, np.ndarray, str]:
    """The latched reports' instants: each report's stamp is its latch plus the way to the
    recorder (never negative, often jittered by milliseconds), while the chain of HeldFor has the
    rig's own spacing. So the chain is cut where it cannot be trusted (a pinned HeldFor, or the
    stamps' floor stepping by more than a millisecond for good) and each piece is laid on its
    earliest stamp. A hold longer than `command_timeout` ends in the actuator letting go, which
    it does not report: the force is zero from then on."""
    fb = [f for f in log.feedback if f[3] != Latch.MISSED]
    if not fb:
        raise IdentifyError("every ActuatorFeedback in the log reports a missed update: no force was ever applied")
    stamps = np.array([f[0] for f in fb])
    forces = np.array([f[1] for f in fb])
    held = np.array([f[4] if f[4] is not None else np.nan for f in fb], dtype=float)
    held[0] = 0.0
    if not np.isfinite(held[1:]).any():  # a mapping without HeldFor: the stamps alone
        return _let_go(stamps, forces, timeout) + ("ActuatorFeedback (stamps)",)
    cut = ~np.isfinite(held) | (held >= PINNED)
    held = np.where(cut, 0.0, held)
    chain = np.cumsum(held)
    off = stamps - chain
    k = 8
    behind = np.array([off[max(0, i - k):i].min() if i else np.inf for i in range(len(off))])
    ahead = np.array([off[i:i + k].min() for i in range(len(off))])
    cut |= np.abs(ahead - behind) > 1e-3
    cut[0] = True
    piece = np.cumsum(cut) - 1
    floor = np.array([off[piece == j].min() for j in range(piece[-1] + 1)])
    return _let_go(chain + floor[piece], forces, timeout) + ("ActuatorFeedback (HeldFor chain)",)


def _let_go(at: np.ndarray, forces: np.ndarray, timeout: float) -> tuple[np.ndarray, np.ndarray]:
    """The latch instants and forces with the actuator's letting go after `timeout` without a latch."""
    gaps = np.diff(at, append=np.inf)
    go = gaps > timeout
    t = np.concatenate([at, at[go] + timeout])
    u = np.concatenate([forces, np.zeros(int(go.sum()))])
    order = np.argsort(t, kind="stable")
    return t[order], u[order]


def _latches_by_commands(log: report.LogContents, cfg: Config) -> tuple[np.ndarray, np.ndarray, str]:
    """Without the actuator's word: each trigger latches its answer at trigger + LatchDelay; a
    trigger not answered within the latch window keeps the force; none for command_timeout lets
    it go to zero, as the actuator does (docs/bus.md)."""
    answers: dict[int, list[tuple[float, float]]] = {}
    for t, torque, mode, ev in log.commands:
        answers.setdefault(ev, []).append((t, torque))
    stamps, forces = [], []
    for t, ev, delay in log.triggers:
        got = [u for tc, u in answers.get(ev, []) if t < tc <= t + cfg.actuator.latch_window]
        if got:
            stamps.append(t + (delay if delay is not None else cfg.actuator.latch_delay))
            forces.append(got[0])
    if not stamps:
        raise IdentifyError("no crank trigger in the log was answered by a command: no force was ever applied")
    return _let_go(np.array(stamps), np.array(forces), cfg.actuator.command_timeout) + ("commands + LatchDelay",)

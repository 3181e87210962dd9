"""Figures of a run, like the paper's Fig. 8-10 and 14, and the compensation map.

The plotting functions take plain series (time, body position, target, applied force, and
per-update traces) so the same code draws an offline run and, later, a decoded bus log.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ptdamp.service.control import compensation  # noqa: E402


@dataclass
class Series:
    """What a figure needs of one run."""

    label: str
    t: np.ndarray  # 1 kHz samples
    y: np.ndarray  # body position X_B
    r: np.ndarray  # target
    u: np.ndarray  # force the actuator held
    t_upd: np.ndarray  # update (latch) instants
    t_k: np.ndarray
    u_k: np.ndarray
    u_k1: np.ndarray
    u_cmd: np.ndarray  # the command sent at the update
    weights: np.ndarray  # (n_updates, 6)

    @classmethod
    def from_run(cls, label: str, run) -> "Series":
        cmds = run.commands
        arr = lambda f: np.array([f(c) for c in cmds])
        return cls(label, run.t, run.y, run.r, run.u, arr(lambda c: c.t), arr(lambda c: c.trace.t_k),
                   arr(lambda c: c.trace.u_k), arr(lambda c: c.trace.u_k1), arr(lambda c: c.u),
                   np.array([c.trace.weights for c in cmds]).reshape(-1, 6))


def tip_in(s: Series, before: float = 0.1, after: float = 1.5) -> tuple[float, float] | None:
    """The stretch around the first move of the target, where the methods part ways; None where
    the target is not known or never moves."""
    known = ~np.isnan(s.r)
    if not known.any():
        return None
    moved = known & (np.abs(s.r - s.r[known][0]) > 1e-4)  # 0.1 mm off where the target began
    if not moved.any():
        return None
    t = s.t[np.argmax(moved)]
    return t - before, t + after


def response(series: list[Series], path: Path, title: str) -> Path:
    """Body position against the target and the applied force, per method (Fig. 8-9), and the
    error X_B - r zoomed on the tip-in: at full scale the methods' responses lie on one another.
    The target is drawn where it is known only (NaN elsewhere)."""
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(10, 10), gridspec_kw={"height_ratios": [3, 2, 3]})
    ax2.sharex(ax1)
    ax1.plot(series[0].t, series[0].r * 1e3, "k--", lw=1.5, label="target r")
    window = tip_in(series[0])
    lo, hi = np.inf, -np.inf
    for s in series:
        ax1.plot(s.t, s.y * 1e3, lw=1, label=s.label)
        ax2.step(s.t, s.u, where="post", lw=1, label=s.label)
        if window:
            sel = (s.t >= window[0]) & (s.t <= window[1])
            e = (s.y[sel] - s.r[sel]) * 1e3
            ax3.plot(s.t[sel], e, lw=1, label=s.label)
            if np.isfinite(e).any():
                lo, hi = min(lo, np.nanmin(e)), max(hi, np.nanmax(e))
    ax1.set_ylabel("X_B (mm)")
    ax2.set_ylabel("applied force (N)")
    ax2.set_xlabel("t (s)")
    ax1.legend(fontsize=8, ncol=2)
    ax1.set_title(title)
    if window:
        ax3.axhline(0.0, color="k", lw=0.8)
        ax3.set_xlim(*window)
        if hi > lo:
            pad = 0.05 * (hi - lo)
            ax3.set_ylim(lo - pad, hi + pad)
        ax3.set_ylabel("X_B - r (mm)")
        ax3.set_title("error on the tip-in", fontsize=9)
        ax3.legend(fontsize=8, ncol=2)
    else:
        ax3.text(0.5, 0.5, "no error to draw: the target is not known here", ha="center", va="center",
                 transform=ax3.transAxes)
        ax3.set_axis_off()
    ax3.set_xlabel("t (s)")
    for ax in (ax1, ax2, ax3):
        ax.grid(alpha=0.3)
    return _save(fig, path)


def rule_weights(s: Series, path: Path, title: str) -> Path:
    """Degrees of match w1..w6 at each update (Fig. 10)."""
    fig, axes = plt.subplots(6, 1, figsize=(10, 8), sharex=True)
    for i, ax in enumerate(axes):
        ax.vlines(s.t_upd, 0, s.weights[:, i], lw=1)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(f"w{i + 1}")
    axes[0].set_title(title)
    axes[-1].set_xlabel("t (s)")
    return _save(fig, path)


def commands(s: Series, path: Path, title: str, window: tuple[float, float] = (1.95, 2.6)) -> Path:
    """u(k), u(k+1), the compensated command and the applied force, enlarged (Fig. 14)."""
    fig, ax = plt.subplots(figsize=(10, 5))
    sel = (s.t_upd >= window[0]) & (s.t_upd <= window[1])
    ax.step(s.t_k[sel], s.u_k[sel], where="post", color="tab:blue", label="u(k) (SDC)")
    ax.step(s.t_k[sel], s.u_k1[sel], where="post", color="tab:cyan", label="u(k+1) (prediction)")
    ax.plot(s.t_upd[sel], s.u_cmd[sel], "ko", ms=4, label="u(t*) command")
    tsel = (s.t >= window[0]) & (s.t <= window[1])
    ax.step(s.t[tsel], s.u[tsel], where="post", color="tab:red", lw=1, label="applied")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("force (N)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def hold_prediction(label: str, commands: list, path: Path, title: str) -> Path:
    """Each command's predicted hold (from its trigger) against the hold it really got."""
    t = np.array([c.t for c in commands])
    predicted = np.array([c.trace.hold for c in commands])[:-1] * 1e3
    actual = np.diff(t) * 1e3
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(actual, predicted, "o", ms=3, alpha=0.6, label=label)
    lo, hi = min(actual.min(), predicted.min()), max(actual.max(), predicted.max())
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="exact")
    rms = float(np.sqrt(np.mean((predicted - actual) ** 2)))
    ax.set_xlabel("hold the command got (ms)")
    ax.set_ylabel("hold predicted at its trigger (ms)")
    ax.set_title(f"{title}\nrms prediction error {rms:.1f} ms")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def compensation_map(path: Path) -> Path:
    """Where each strategy puts u(t*) between u(k) (0) and u(k+1) (1) over s = t*/h."""
    s = np.linspace(0, 1, 801)
    fig, ax = plt.subplots(figsize=(8, 5))
    for name, f in compensation.BLENDS.items():
        speeds = (0.0, 0.5, 1.0) if name == "six_rule" else (0.0,)
        for v in speeds:
            label = f"{name}" + (f" v={v}" if name == "six_rule" else "")
            ax.plot(s, [f(0.0, 1.0, si, v) for si in s], lw=1.2, label=label)
    ax.set_xlabel("s = t*/h")
    ax.set_ylabel("fraction of the way from u(k) to u(k+1)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

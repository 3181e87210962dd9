"""What `ptdamp design` prints: the SDC gains and the poles at the configured period, so a
retune shows what it did before anything runs on the rig."""
from __future__ import annotations

import json

import numpy as np

from .config import Config, ConfigError
from .control.design import ControllerDesign, DesignError
from .control.model import modes


def report(cfg: Config) -> dict:
    """Raises ConfigError, one line naming the file, for a design that does not solve."""
    c = cfg.controller
    try:
        d = ControllerDesign.solve(cfg.plant, c).sdc
    except DesignError as exc:
        raise ConfigError(f"{cfg.path}: {exc}") from None
    poles = lambda z: [{"hz": round(f, 4), "zeta": round(zeta, 4), "abs_z": round(r, 5)}
                       for f, zeta, r in d.continuous_equivalent(z)]
    out = {
        "config": cfg.path,
        "period_s": c.period,
        "state_order": ["X_B", "x_G", "X_E", "dX_B", "dx_G", "dX_E"],
        "K": d.k.ravel().tolist(),
        "M": d.m.ravel().tolist(),
        "D_c": float(d.d_c[0, 0]),
        "plant_modes_engaged": [{"hz": round(f, 4), "zeta": round(z, 4)} for f, z in modes(cfg.plant, 1)],
        "state_feedback_poles": poles(d.state_feedback_poles()),
        "estimator_poles": poles(d.estimator_poles()),
        "closed_loop_spectral_radius": float(max(abs(np.linalg.eigvals(d.closed_loop())))),
    }
    return out


def text(rep: dict) -> str:
    fmt_vec = lambda v: "  ".join(f"{x:11.4g}" for x in v)
    lines = [f"SDC design for {rep['config']} at h = {rep['period_s'] * 1e3:g} ms",
             "state order: " + " ".join(rep["state_order"]),
             f"K  (u = -K x_hat):  {fmt_vec(rep['K'])}",
             f"M  (estimator):     {fmt_vec(rep['M'])}",
             f"D_c (direct e->u):  {rep['D_c']:.6g} N/m",
             "plant modes (gear engaged):  " + ", ".join(f"{m['hz']:.3f} Hz zeta {m['zeta']:.3f}"
                                                         for m in rep["plant_modes_engaged"])]
    for key, title in (("state_feedback_poles", "state-feedback loop poles"), ("estimator_poles", "estimator poles")):
        lines.append(f"{title} (as s = ln z / h):")
        lines += [f"  {p['hz']:8.3f} Hz  zeta {p['zeta']:6.3f}  |z| {p['abs_z']:.4f}" for p in rep[key]]
    lines.append(f"closed loop spectral radius: {rep['closed_loop_spectral_radius']:.5f} (stable below 1)")
    return "\n".join(lines)


def dumps(rep: dict) -> str:
    return json.dumps(rep, indent=1)

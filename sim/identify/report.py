"""`ptdamp identify`: read the logs, fit, judge the fit, write the configuration with the
identified [plant] (the report in its comment block) and the figure."""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ptdamp.service.config import Config, to_toml
from ptdamp.service.control.design import ControllerSettings
from ptdamp.service.control.model import XB, PlantParams

from . import stats
from .experiment import Experiment
from .fit import Fit, FitSettings, identify
from .response import simulate


@dataclass
class Identification:
    fit: Fit
    exps: list[Experiment]
    model: PlantParams
    uncertainty: stats.Uncertainty  # of the linear parameters, from the engaged windows
    sigma: float  # um, the whole model's residual rms
    fit_percent: dict[str, float]
    ceiling: dict[str, float]
    whiteness: dict[str, stats.Whiteness]
    crossings: int
    play: tuple[float, float] | None  # the gear play's 95 % interval (m), from its profile
    validation: dict[str, tuple[float, float, np.ndarray]]  # name -> (fit %, ceiling, simulated y)
    validate_exps: list[Experiment]

    def lines(self) -> list[str]:
        u, f = self.uncertainty, self.fit
        out = ["ptdamp identify: " + ", ".join(e.name for e in self.exps)]
        for e in self.exps:
            out.append(f"  estimation {e.name}: simulation fit {self.fit_percent[e.name]:.2f} % (noise ceiling "
                       f"{self.ceiling[e.name]:.2f} %), force from {e.source}")
        out.append(f"  residual rms {self.sigma:.2f} um over the whole model's run, {u.sigma:.2f} um on the "
                   "windows with the gear engaged")
        for name, (pct, ceil, _) in self.validation.items():
            out.append(f"  validation {name}: simulation fit {pct:.2f} % (noise ceiling {ceil:.2f} %)")
        out.append("  parameter   model        identified   95 % interval             x model")
        for n in f.names:
            value, m = getattr(f.plant, n), getattr(self.model, n)
            if n == "delta":
                lo, hi = self.play if self.play else (np.nan, np.nan)
            else:
                i = u.names.index(n)
                lo, hi = u.low[i], u.high[i]
            out.append(f"  {n:<10}  {m:<11.6g}  {value:<11.6g}  [{lo:.6g}, {hi:.6g}]".ljust(66) + f"  {value / m:.4f}")
        held = [n for n in ("M_B", "m_G", "M_E", "K_B", "K_D", "K_G", "C_B", "C_D", "C_G", "C_E", "delta")
                if n not in f.names]
        out.append("  held at the model's values: " + (", ".join(held) or "none"))
        if f.play_held:
            out.append(f"  gear play: {f.play_held}")
        elif "delta" in f.names:
            out.append(f"  gear play: crossed {self.crossings} times; its interval is from its cost profile, the rest "
                       "held")
        if u.names:
            out.append("  correlation:  " + "".join(f" {n:>6}" for n in u.names))
            for i, n in enumerate(u.names):
                out.append(f"  {n:>12}" + "".join(f" {x:+6.2f}" for x in u.correlation[i]))
            out.append(f"  condition number of the scaled Jacobian: {u.condition:.3g}")
        pairs = u.pairs()
        if pairs:
            out.append("  WARNING: strongly correlated (|rho| > 0.95), each poorly determined apart from the other: "
                       + ", ".join(f"{a}-{b} {r:+.3f}" for a, b, r in pairs))
        if u.condition > 1e6:
            out.append("  WARNING: the Jacobian is nearly singular: hold some parameters (--fit)")
        for name, w in self.whiteness.items():
            out.append(f"  residuals {name}: autocorrelation outside the 99 % band at {w.auto_outside} of "
                       f"{len(w.lags)} lags (lag 1: {w.auto[0]:+.3f}, band +-{w.band:.3f}); cross-correlation "
                       f"with the force outside it at {w.cross_outside} of {len(w.cross_lags)} lags")
        spread = [r for r, _ in f.starts]
        if spread:
            out.append(f"  stage 1 from {len(spread)} starts: rms {min(spread):.3f} .. {max(spread):.3f} um")
        for st in f.stages:
            out.append(f"  stage {st.name}: rms {st.rms:.3f} um after {st.evaluations} model runs"
                       + (f" ({st.note})" if st.note else ""))
        return out


def run(logs: list[Experiment], model_cfg: Config, settings: FitSettings,
        validate: list[Experiment] = ()) -> Identification:
    fit = identify(logs, model_cfg.plant, settings)
    enc = model_cfg.encoder
    pct, ceil, white = {}, {}, {}
    for e in logs:
        pct[e.name] = stats.fit_percent(np.where(np.isfinite(fit.residuals[e.name]), e.y, np.nan),
                                        fit.simulated[e.name] - fit.offsets[e.name])
        ceil[e.name] = stats.noise_ceiling(e.y[np.isfinite(fit.residuals[e.name])], enc.noise, enc.resolution)
        white[e.name] = stats.whiteness(fit.residuals[e.name], e.force_at_samples())
    unc = stats.uncertainty(fit.plant, fit.linear_names, fit.linear_jac, fit.linear_residual)
    residual = np.concatenate([r[np.isfinite(r)] for r in fit.residuals.values()])
    whole_sigma = float(np.sqrt(np.mean(residual ** 2)))
    lag1 = float(np.mean([w.auto[0] for w in white.values()]))
    play = stats.play_interval(fit.play_profile, whole_sigma, lag1) if fit.play_profile is not None else None
    if play is not None and fit.play_sensitivity is not None and unc.names:
        play = stats.play_interval_carried(play, fit.plant.delta, unc, fit.play_sensitivity)
    val = {}
    for e in validate:
        ys = simulate(fit.plant, e.latch_at, e.forces, e.n, e.stride)[:, XB]
        m = np.isfinite(e.y)
        m[: int(round(settings.skip / (e.stride * 1e-4)))] = False
        off = float(np.mean((e.y - ys)[m]))
        val[e.name] = (stats.fit_percent(np.where(m, e.y, np.nan), ys + off),
                       stats.noise_ceiling(e.y[m], enc.noise, enc.resolution), ys + off)
    crossings = sum(e.crossings(settings.margin) for e in logs)
    return Identification(fit, logs, model_cfg.plant, unc, whole_sigma, pct, ceil, white, crossings, play, val,
                          list(validate))


def identified_config(result: Identification, model_cfg: Config) -> tuple[Config, str]:
    """The model's configuration with the identified [plant]; an excitation run's configuration
    comes back with the default damping strategy."""
    controller = model_cfg.controller
    header = "\n".join(result.lines())
    if controller.strategy == "excite":
        controller = replace(controller, strategy=ControllerSettings.strategy)
        header += f"\n[controller] strategy: {ControllerSettings.strategy} (the model ran the excitation)"
    return replace(model_cfg, plant=result.fit.plant, controller=controller), header


def write(result: Identification, model_cfg: Config, out: Path, figure: Path) -> None:
    cfg, header = identified_config(result, model_cfg)
    from . import figure as fig  # matplotlib only when a figure is drawn

    fig.draw(result, figure, model_cfg.encoder.rate)
    out.write_text(to_toml(cfg, header))


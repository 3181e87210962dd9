"""The identification's figure: measured against simulated body position, the residuals, and
the empirical frequency response with its coherence against the model's."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import stats  # noqa: E402


def draw(result, path: Path, rate: float) -> None:
    e = result.exps[0]
    fit = result.fit
    t = e.t - e.t0
    fig, ax = plt.subplots(4, 1, figsize=(11, 11))
    ax[0].plot(t, e.y * 1e3, lw=0.8, label="measured")
    ax[0].plot(t, (fit.simulated[e.name] - fit.offsets[e.name]) * 1e3, lw=0.8, ls="--", label="identified model")
    ax[0].set(ylabel="X_B (mm)", title=f"{e.name}: simulation fit {result.fit_percent[e.name]:.2f} %")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, fit.residuals[e.name], lw=0.6)
    ax[1].set(xlabel="t (s)", ylabel="residual (um)", title=f"residual rms {result.sigma:.2f} um "
              "(gaps: left out of the cost)")
    f, h, coh = stats.empirical_frf(e.force_at_samples(), e.y, rate)
    band = (f > 0.3) & (f < 30)
    ax[2].loglog(f[band], np.abs(h[band]), ".", ms=3, label="empirical (Welch H1)")
    ax[2].loglog(f[band], np.abs(stats.model_frf(fit.plant, f[band])), label="identified, engaged")
    ax[2].loglog(f[band], np.abs(stats.model_frf(result.model, f[band])), ls=":", label="model it started from")
    ax[2].set(ylabel="|X_B / F| (m/N)", title="frequency response, force to body position")
    ax[2].legend(loc="lower left")
    ax[3].semilogx(f[band], coh[band])
    ax[3].set(xlabel="f (Hz)", ylabel="coherence", ylim=(0, 1.05))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)

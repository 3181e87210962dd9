"""Configurations for the identification tests: the shipped excitation run, shortened."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ptdamp.service.config import Config, load

ROOT = Path(__file__).resolve().parent.parent
EXCITE = ROOT / "configs" / "excite.toml"


def excite_config(seed: int = 0, duration: float | None = None) -> Config:
    cfg = load(EXCITE)
    x = replace(cfg.controller.excite, seed=seed, **({"duration": duration - 2.0} if duration else {}))
    sc = replace(cfg.scenario, seed=seed, **({"duration": duration} if duration else {}))
    return replace(cfg, controller=replace(cfg.controller, excite=x), scenario=sc)

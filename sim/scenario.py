"""The tip-in scenario: the demanded propelling force over time (docs/parameters.md, "Scenario")."""
from __future__ import annotations

import math

from ptdamp.service.config import ScenarioSpec


def demand(spec: ScenarioSpec, t: float) -> float:
    """-3 N, then a raised-cosine change to +3 N over `ramp` seconds from `t_step`."""
    if t <= spec.t_step:
        return spec.force_before
    if spec.ramp <= 0 or t >= spec.t_step + spec.ramp:
        return spec.force_after
    phase = (t - spec.t_step) / spec.ramp
    return spec.force_before + (spec.force_after - spec.force_before) * 0.5 * (1 - math.cos(math.pi * phase))

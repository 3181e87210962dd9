"""Model prediction of the next SDC command (docs/control.md, section 5).

From the filter's estimate at its last sample, the predictor runs the switched Euler
model (paper eq. 8-9) up to t_{k+1} and hands the predicted body position to the SDC's
`peek`. The step count follows the real elapsed time from the estimate's instant, which
is what the paper's N_pre = h / dT_predict + 1 accounts for.
"""
from __future__ import annotations

import numpy as np

from .model import XB, EulerModel, PlantParams


class Predictor:
    def __init__(self, p: PlantParams, dt_predict: float):
        self.model = EulerModel(p, dt_predict)
        self.dt = dt_predict

    def steps(self, t_from: float, t_to: float) -> int:
        return max(0, int(round((t_to - t_from) / self.dt)))

    def state(self, x0: np.ndarray, u: float, t_from: float, t_to: float) -> np.ndarray:
        """The predicted state at t_to with the force u held from t_from."""
        return self.model.run(x0, u, self.steps(t_from, t_to))

    def body_position(self, x0: np.ndarray, u: float, t_from: float, t_to: float) -> float:
        """Predicted X_B at t_to with the force u held from t_from.

        u is the SDC's own command u(k): the SDC's zero-order-hold model assumes exactly
        that input over the period, so u(k+1) is the command the SDC will compute at
        t_{k+1} for the plant it was designed for.
        """
        return float(self.state(x0, u, t_from, t_to)[XB])

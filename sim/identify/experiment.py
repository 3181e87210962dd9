"""What a fit needs of one log: the encoder's samples on their grid and the force applied from
each latch instant, both on the rig's fine grid of 0.1 ms counted from the first sample."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics import DT  # the fine grid the latch instants are placed on: the virtual rig's


@dataclass(frozen=True)
class Experiment:
    name: str
    t0: float  # s, the first encoder sample's instant in the log's clock
    stride: int  # fine steps between two encoder samples
    y: np.ndarray  # m, every grid sample from t0 on; NaN where the log lost one
    latch_at: np.ndarray  # fine indices from t0 (int, sorted, >= 0)
    forces: np.ndarray  # N applied from each latch on
    source: str  # where the forces came from: "ActuatorFeedback" or "commands + latch delay"

    @property
    def n(self) -> int:
        return len(self.y)

    @property
    def t(self) -> np.ndarray:
        return self.t0 + np.arange(self.n) * self.stride * DT

    def force_at_samples(self) -> np.ndarray:
        idx = np.searchsorted(self.latch_at, np.arange(self.n) * self.stride, side="right") - 1
        return self.forces[np.maximum(idx, 0)]

    def crossings(self, margin: float) -> int:
        """How often the applied force changed sign beyond `margin` N: each is a crossing of the
        gear play, the only part of a log that says anything about its size."""
        f = self.force_at_samples()
        side = np.where(f >= margin, 1, np.where(f <= -margin, -1, 0))
        side = side[side != 0]
        return int(np.count_nonzero(np.diff(side)))

"""The model's body position on a log's encoder grid, for a force that changes at the log's
latch instants (and the whole state there), simulated with the project's exact stepper (model.ExactStepper): whole holds in
one batched product (ExactStepper.hold), the jumps to and from a latch between two encoder
samples as ExactStepper.advance takes them."""
from __future__ import annotations

import numpy as np

from ptdamp.service.control.model import N_STATES, ExactStepper, PlantParams, equilibrium

from .experiment import DT


def simulate(p: PlantParams, latch_at: np.ndarray, forces: np.ndarray, n: int, stride: int,
             x0: np.ndarray | None = None) -> np.ndarray:
    """The states at the n encoder instants i * stride (fine steps from the first sample), forces[k]
    applied from fine index latch_at[k] on (sorted, >= 0); before the first latch the plant
    rests in equilibrium under forces[0], or starts at x0."""
    stepper = ExactStepper(p, DT, stride)
    y = np.empty((n, N_STATES))
    x = equilibrium(p, float(forces[0])) if x0 is None else x0
    y[0] = x
    last = (n - 1) * stride
    at, k, u = 0, -1, float(forces[0])
    bounds = [int(b) for b in latch_at] + [last + 1]
    while at < last:
        nxt = bounds[k + 1]
        while nxt <= at:  # latches at or before `at` (two in one fine step: the later one holds)
            k += 1
            u = float(forces[k])
            nxt = bounds[k + 1]
        stop = min(nxt, last)
        step = min((-at) % stride or stride, stop - at)
        if step < stride or at % stride:  # to the grid, or to a latch before it
            x = stepper.advance(x, u, step)
            at += step
            if at % stride == 0:
                y[at // stride] = x
            continue
        jumps = (stop - at) // stride
        xs = stepper.hold(x, u, jumps)
        y[at // stride + 1:at // stride + 1 + jumps] = xs
        x, at = xs[-1], at + jumps * stride
    return y

"""Coverage's tracer paused: for the tests whose result is a number of the closed loop, not a
line count (pyproject.toml, markers `realtime` and `study`)."""
from contextlib import contextmanager

import coverage


@contextmanager
def untraced():
    """Every running Coverage stopped, not just the newest: in a pytest-xdist worker a second one
    runs beneath pytest-cov's, and stopping the newest hands the thread back to it (its tracer
    stayed on, and a study test ran as slowly as traced)."""
    stopped = []
    while (cov := coverage.Coverage.current()) is not None:
        cov.stop()
        stopped.append(cov)
    try:
        yield
    finally:
        for cov in reversed(stopped):
            cov.start()

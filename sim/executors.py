"""Where the offline runs execute: local processes, or a Dask distributed cluster.

Both are `concurrent.futures` executors, so the study and the tuner submit runs the same way
and a result cannot depend on where it was computed (every run is seeded by its spec).
Dask is an optional extra (`pip install 'ptdamp[dask]'`); only `--scheduler` needs it.
"""
from __future__ import annotations

import os
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def executor(scheduler: str | None = None, workers: int | None = None) -> Iterator[Executor]:
    """Local processes (`workers`, default one per core), or the Dask scheduler at `scheduler`
    (an address such as tcp://10.0.0.5:8786; the cluster's workers need ptdamp installed)."""
    if not scheduler:
        pool = ProcessPoolExecutor(max_workers=workers or os.cpu_count())
        try:
            yield pool
        finally:
            pool.shutdown()
        return
    try:
        from distributed import Client
    except ImportError:
        raise SystemExit("--scheduler needs Dask distributed: pip install 'ptdamp[dask]'") from None
    with Client(scheduler) as client:
        pool = client.get_executor()
        try:
            yield pool
        finally:
            pool.shutdown()

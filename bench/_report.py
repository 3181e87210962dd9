"""Benchmarks print their figures and write them to bench/results/NAME.json; a bench with a
table in docs/results.md writes it there too, in its block `bench/NAME` (sim/results_doc.py)."""
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from ptdamp.sim import results_doc

RESULTS = Path(__file__).resolve().parent / "results"


def percentiles(samples_s, unit=1e6) -> dict:
    """p50 / p99 / p99.9 / max of samples in seconds, in microseconds."""
    a = np.asarray(samples_s) * unit
    return {"n": int(a.size), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "p99_9_us": float(np.percentile(a, 99.9)), "max_us": float(a.max())}


def write(name: str, figures: dict, table: str | None = None) -> Path:
    RESULTS.mkdir(exist_ok=True)
    figures = {"when": time.strftime("%Y-%m-%dT%H:%M:%S"), "machine": platform.node(),
               "python": platform.python_version(), **figures}
    command = shlex.join(["python", f"bench/{Path(sys.argv[0]).name}", *sys.argv[1:]])
    path = RESULTS / f"{name}.json"
    # the table and its command kept too, for bench/_report.py NAME where the documents were read-only
    path.write_text(json.dumps({**figures, **({"table": table, "command": command} if table else {})}, indent=1))
    print(json.dumps(figures, indent=1))
    print(f"written to {path}")
    if table is not None:
        print(table)
        into_docs(name, table, command)
    return path


def into_docs(name: str, table: str, command: str) -> None:
    try:
        written = results_doc.refresh_all(f"bench/{name}", table, command)
        print("written into " + ", ".join(map(str, written)))
    except results_doc.NoBlock as e:
        print(f"not written into the results document: {e}")
    except OSError as e:  # the vcan guest mounts the checkout read-only, bench/results writable
        print(f"not written into the results document ({e.strerror}): on the host, "
              f"`python bench/_report.py {name}` writes it from bench/results/{name}.json")


if __name__ == "__main__":  # a table a bench saved where it could not write the documents
    saved = json.loads((RESULTS / f"{sys.argv[1]}.json").read_text())
    into_docs(sys.argv[1], saved["table"], saved["command"])

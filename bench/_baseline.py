"""An older commit's ptdamp beside this tree's, for a bench that times the two side by side.

`git archive REV` of the package's folders, laid out as `pip install` lays them out (ptdamp/ with
service, drivers, sim and configs inside, as pyproject.toml's package-dir maps them): a folder
put first on PYTHONPATH then imports REV's ptdamp ahead of this tree's editable install. It
needs no venv, pip or worktree of its own. Run the child from outside both trees: from a
tree's root, `python -c` would import that tree's bare ptdamp/ folder instead.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
PACKAGE_DIRS = ("service", "drivers", "sim", "configs")  # pyproject.toml's package-dir, inside ptdamp/


def package_of(rev: str, into: Path) -> Path:
    """The folder to put on PYTHONPATH for REV's ptdamp (`into` must exist and be empty)."""
    src = into / "src"
    src.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "ptdamp", *PACKAGE_DIRS],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
    pkg = into / "pkg" / "ptdamp"
    pkg.parent.mkdir()
    (src / "ptdamp").rename(pkg)
    for part in PACKAGE_DIRS:
        (src / part).rename(pkg / part)
    return pkg.parent


def short(rev: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], check=True, capture_output=True,
                          text=True).stdout.strip()



def config_fields(tree: Path) -> dict[str, list[str]]:
    """The configuration fields the ptdamp in `tree` (package_of's folder) knows, by section: a
    configuration written for it names no other (config.to_toml's `known`), which it would refuse."""
    code = ("import sys, json; sys.path.insert(0, %r); from ptdamp.service.config import RULES; "
            "print(json.dumps({k: list(v) for k, v in RULES.items()}))" % str(tree))
    proc = subprocess.Popen([sys.executable, "-P", "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd="/")
    return outcome(proc, f"reading the configuration fields of {tree}")


def start(module: str, call: str, tree: Path | None) -> subprocess.Popen:
    """`module.call` (a bench module of this folder and an expression on it, "measure()") in a
    fresh process, on this checkout's ptdamp (`tree` None) or on the folder package_of made; the
    process prints its result as JSON (outcome)."""
    code = ("import sys, json; sys.path[:0] = %r; sys.path.insert(0, %r); import %s as bench; "
            "print(json.dumps(bench.%s))" % ([str(tree)] if tree else [], str(BENCH), module, call))
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd="/")


def outcome(proc: subprocess.Popen, what: str) -> Any:
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"{what} failed:\n{err}")
    return json.loads(out.strip().splitlines()[-1])


def run_in(module: str, call: str, tree: Path | None) -> Any:
    """start() and its outcome, one process at a time."""
    return outcome(start(module, call, tree), f"the measurement in {tree or 'this checkout'}")


def rounds(module: str, call: str, rev: str, n: int) -> list[tuple[Any, Any]]:
    """`n` rounds of `module.call` on this tree and then on REV, each in a fresh process: the
    machine's speed drifts, and a pair of neighbours shares it. [(this tree's, REV's)]"""
    with tempfile.TemporaryDirectory() as tmp:
        base = package_of(rev, Path(tmp))
        return [(run_in(module, call, None), run_in(module, call, base)) for _ in range(n)]

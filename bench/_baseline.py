"""An older commit's ptdamp beside this tree's, for a bench that times the two side by side.

`git archive REV` of the package's folders, laid out as `pip install` lays them out (ptdamp/ with
service, drivers, sim and configs inside, as pyproject.toml's package-dir maps them): a folder
put first on PYTHONPATH then imports REV's ptdamp ahead of this tree's editable install. It
needs no venv, pip or worktree of its own. Run the child from outside both trees: from a
tree's root, `python -c` would import that tree's bare ptdamp/ folder instead.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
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


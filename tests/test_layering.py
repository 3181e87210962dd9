"""The rooms stay separate: the core imports no bus, the daemon no study or plots."""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_control_core_imports_only_numerics():
    allowed = {"numpy", "scipy", "control", "filterpy", "__future__", "dataclasses", "enum", "functools",
               "math", "typing", "bisect"}
    for f in (ROOT / "service" / "control").glob("*.py"):
        assert _imports(f) <= allowed, (f.name, _imports(f) - allowed)


def test_only_drivers_import_python_can_and_cantools():
    for f in ROOT.rglob("*.py"):
        rel = f.relative_to(ROOT)
        if rel.parts[0] in ("drivers", "tests", ".venv", "build") or "site-packages" in rel.parts:
            continue
        assert not _imports(f) & {"can", "cantools"}, rel


def test_the_daemon_does_not_load_the_study_or_plotting():
    code = ("import sys, service.daemon, service.cli; "
            "bad = [m for m in ('sim', 'matplotlib', 'sim.study') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.stdout.strip() == "[]", out.stderr

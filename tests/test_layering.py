"""The rooms stay separate: the core imports no bus, the service no simulator, the daemon no
study or plots, and every import names the one installed package `ptdamp`."""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("ptdamp", "service", "drivers", "sim", "configs", "tests", "bench")


def _sources(*folders):
    for folder in folders:
        yield from (ROOT / folder).rglob("*.py")


def _imports(path: Path, depth: int = 1) -> set[str]:
    """Absolute imports of a file, each cut to its first `depth` dotted parts."""
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {".".join(a.name.split(".")[:depth]) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(".".join(node.module.split(".")[:depth]))
    return names


def test_control_core_imports_only_numerics():
    allowed = {"numpy", "scipy", "filterpy", "__future__", "dataclasses", "enum", "functools",
               "math", "typing", "bisect", "collections"}
    for f in (ROOT / "service" / "control").glob("*.py"):
        assert _imports(f) <= allowed, (f.name, _imports(f) - allowed)


def test_only_drivers_import_python_can_and_cantools():
    for f in _sources(*(d for d in FOLDERS if d not in ("drivers", "tests"))):
        assert not _imports(f) & {"can", "cantools"}, f.relative_to(ROOT)


def test_the_service_package_does_not_import_the_simulator():
    for f in _sources("service", "drivers"):
        assert "ptdamp.sim" not in _imports(f, 2), f.relative_to(ROOT)


def test_every_import_names_the_installed_package():
    """A bare `import service` next to `import ptdamp.service` would load the same file twice,
    as two modules with two sets of classes (a Mode from one is not a Mode of the other)."""
    bare = {"service", "drivers", "sim", "configs"}
    for f in _sources(*FOLDERS):
        assert not _imports(f) & bare, (f.relative_to(ROOT), _imports(f) & bare)


def test_the_daemon_does_not_load_the_study_or_plotting():
    """`ptdamp run` goes through the composed CLI, which declares the lab commands' arguments
    (ptdamp.sim.cli) but must import none of their code."""
    code = ("import sys, ptdamp.cli, ptdamp.service.daemon; "
            "bad = [m for m in sys.modules if m.startswith(('ptdamp.sim.', 'matplotlib', "
            "'distributed')) and m != 'ptdamp.sim.cli']; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.stdout.strip() == "[]", out.stdout + out.stderr

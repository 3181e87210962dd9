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


def _package(path: Path) -> list[str]:
    """The dotted package a source file is installed in: every folder is ptdamp.FOLDER."""
    parts = list(path.relative_to(ROOT).parent.parts)
    return parts if parts[:1] == ["ptdamp"] else ["ptdamp", *parts]


def _imports(path: Path, depth: int = 99, package: list[str] | None = None) -> set[str]:
    """Every module a file imports, relative imports resolved, each cut to its first `depth`
    dotted parts. `from ptdamp import sim` counts as ptdamp.sim: the names imported from a
    package may be its modules."""
    tree = ast.parse(path.read_text())
    package = package or _package(path)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = [*base, *(node.module.split(".") if node.module else [])]
            names.add(".".join(module))
            names |= {".".join([*module, a.name]) for a in node.names if a.name != "*"}
    return {".".join(n.split(".")[:depth]) for n in names}


def test_imports_are_resolved_relative_and_from_packages(tmp_path):
    f = ROOT / "service" / "control" / "controller.py"
    assert "ptdamp.service.control.safety" in _imports(f) and "ptdamp.service.control.latches" in _imports(f)
    probe = tmp_path / "probe.py"  # as if it were a module of ptdamp.service
    probe.write_text("from ..sim import study\nfrom ptdamp import sim\n")
    assert {"ptdamp.sim", "ptdamp.sim.study"} <= _imports(probe, package=["ptdamp", "service"])


def test_control_core_imports_only_numerics():
    allowed = {"numpy", "scipy", "__future__", "dataclasses", "enum", "functools",
               "math", "operator", "typing", "bisect", "collections"}  # none owns a bus, clock, thread or file
    core = "ptdamp.service.control"
    for f in (ROOT / "service" / "control").glob("*.py"):
        outside = {n for n in _imports(f) if n != core and not n.startswith(core + ".")}
        assert {n.split(".")[0] for n in outside} <= allowed, (f.name, outside)


def test_only_drivers_import_python_can_and_cantools():
    for f in _sources(*(d for d in FOLDERS if d not in ("drivers", "tests"))):
        assert not _imports(f, 1) & {"can", "cantools"}, f.relative_to(ROOT)


def test_the_service_package_does_not_import_the_simulator():
    for f in _sources("service", "drivers"):
        assert "ptdamp.sim" not in _imports(f, 2), f.relative_to(ROOT)


def test_every_import_names_the_installed_package():
    """A bare `import service` next to `import ptdamp.service` would load the same file twice,
    as two modules with two sets of classes (a Mode from one is not a Mode of the other)."""
    bare = {"service", "drivers", "sim", "configs"}
    for f in _sources(*FOLDERS):
        assert not _imports(f, 1) & bare, (f.relative_to(ROOT), _imports(f, 1) & bare)


def test_the_daemon_does_not_load_the_study_or_plotting():
    """`ptdamp run` goes through the composed CLI, which declares the lab commands' arguments
    (ptdamp.sim.cli) but must import none of their code."""
    code = ("import sys, ptdamp.cli, ptdamp.service.daemon; "
            "bad = [m for m in sys.modules if m.startswith(('ptdamp.sim.', 'matplotlib', "
            "'distributed')) and m != 'ptdamp.sim.cli']; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.stdout.strip() == "[]", out.stdout + out.stderr

"""The architecture as a test: data flows one way through the layers, with no import circles.

Each module may import only its own layer or lower ones; the command-line modules
(``*.cli``, ``__main__``) sit on top. Nothing below the plots imports matplotlib, and
importing kbctrl changes no matplotlib setting.
"""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "kbctrl"
RANK = {"errors": 0, "io": 0, "progress": 0, "resources": 0, "model": 1, "comms": 1, "options": 2, "sim": 3,
        "design": 4, "analysis": 5, "breakpoint": 5, "plan": 5, "identify": 5, "mpc": 6, "robot": 6, "campaign": 7,
        "link": 7, "plots": 8}


def _modules() -> dict[str, Path]:
    mods = {}
    for p in ROOT.rglob("*.py"):
        name = ".".join(p.relative_to(ROOT.parent).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    return mods


MODULES = _modules()


def _imports(path: Path) -> set[str]:
    deps = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "kbctrl":
            for a in node.names:
                full = f"{node.module}.{a.name}"
                deps.add(full if full in MODULES else node.module)
        elif isinstance(node, ast.Import):
            deps |= {a.name for a in node.names if a.name.split(".")[0] in ("kbctrl", "matplotlib")}
    return deps


def _is_command(name: str) -> bool:
    return name.endswith((".cli", ".__main__")) or name in ("kbctrl.cli", "kbctrl.__main__", "kbctrl")


def _rank(name: str) -> int:
    return RANK[name.split(".")[1]]


@pytest.mark.parametrize("name", sorted(n for n in MODULES if not _is_command(n)))
def test_imports_only_its_own_layer_or_lower(name):
    for dep in _imports(MODULES[name]):
        if dep.startswith("kbctrl") and dep != "kbctrl" and not MODULES[dep].name == "__init__.py":
            assert not _is_command(dep), f"{name} imports the command-line module {dep}"
            assert _rank(dep) <= _rank(name), f"{name} (layer {_rank(name)}) imports {dep} (layer {_rank(dep)})"


def test_no_import_circles():
    graph = {n: {d for d in _imports(p) if d in MODULES and MODULES[d].name != "__init__.py" and d != n}
             for n, p in MODULES.items() if p.name != "__init__.py"}
    state: dict[str, int] = {}

    def visit(n, path):
        state[n] = 1
        for d in graph.get(n, ()):
            assert state.get(d) != 1, "import circle: " + " -> ".join(path + [d])
            if d not in state:
                visit(d, path + [d])
        state[n] = 2
    for n in graph:
        if n not in state:
            visit(n, [n])


def test_compute_layers_never_import_matplotlib():
    for name, path in MODULES.items():
        if not _is_command(name) and name.split(".")[1:2] != ["plots"]:
            roots = {d.split(".")[0] for d in _imports(path)}
            assert "matplotlib" not in roots and "import matplotlib" not in path.read_text(), name


def test_importing_kbctrl_configures_nothing():
    code = ("import matplotlib as mpl; before = dict(mpl.rcParams); backend = mpl.rcParams['backend'];"
            "import kbctrl, kbctrl.plots.common, kbctrl.plots.mpc, kbctrl.model, kbctrl.mpc;"
            "assert dict(mpl.rcParams) == before and mpl.rcParams['backend'] == backend; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr


def test_every_package_is_installed():
    # A package missing from pyproject's list works from the checkout and fails from a wheel.
    import tomllib
    listed = set(tomllib.loads((ROOT.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT.parent).parts) for p in ROOT.rglob("__init__.py")}
    assert found <= listed, f"not in pyproject.toml's packages: {sorted(found - listed)}"

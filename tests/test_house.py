"""The house's rules (docs/architecture.md): layers, no import circles, short modules.

Every import of `src/hangnet` counts, at the top of a module, inside a
function or under TYPE_CHECKING, so that a circle cannot hide behind a
function-level import. The one exception is the package face's lazy
re-export (`hangnet/__init__.py` hands on `hangnet.api`'s names).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"

# From the ground up; a module may import its own layer or any layer below.
LAYERS = (
    ("hangnet.errors", "hangnet.version", "hangnet.outputs", "hangnet.config", "hangnet.presets"),
    ("hangnet.sim",),
    ("hangnet.data",),
    ("hangnet.models", "hangnet.label"),
    ("hangnet.training",),
    ("hangnet.eval", "hangnet.plan"),
    ("hangnet.api",),
    ("hangnet.cli", "hangnet.console"),
)
FACE = "hangnet"  # the package's __init__: it only re-exports hangnet.api, lazily
MAX_LINES = 400
# Numba's on-disk cache checks only the file that defines a kernel, and these
# kernels call each other's helpers: the jitted code stays in one file.
LONG_ON_PURPOSE = {"hangnet.sim.kernels"}


def module_name(path: Path, src: Path = SRC) -> str:
    parts = path.relative_to(src).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(src: Path = SRC) -> dict[str, Path]:
    return {module_name(p, src): p for p in sorted((src / "hangnet").rglob("*.py"))}


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The modules of hangnet that `path` imports, wherever in the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] != "hangnet":
                continue
            for alias in node.names:  # `from hangnet import api` imports a module
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in known else node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "hangnet"}
    return found


def import_graph(src: Path = SRC) -> dict[str, set[str]]:
    known = modules(src)
    graph = {name: imports(path, known) - {name} for name, path in known.items()}
    graph[FACE] = set()  # the lazy re-export
    return graph


def layer(module: str) -> int:
    for level, roots in enumerate(LAYERS):
        if any(module == r or module.startswith(r + ".") for r in roots):
            return level
    raise AssertionError(f"{module} is on no layer: add it to tests/test_house.py's LAYERS")


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{a} -> {b}"
        for a, targets in graph.items()
        for b in targets
        if a != FACE and (b == FACE or layer(b) > layer(a))
    )


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_module_is_on_a_layer():
    for name in modules():
        if name != FACE:
            layer(name)


def test_no_import_runs_up_a_layer():
    assert upward_imports(import_graph()) == []


def test_no_import_circles():
    assert circles(import_graph()) == []


def test_no_module_is_long_but_the_kernels():
    long = {
        name: n
        for name, path in modules().items()
        if (n := len(path.read_text().splitlines())) > MAX_LINES and name not in LONG_ON_PURPOSE
    }
    assert long == {}


@pytest.mark.parametrize(
    "files, rule",
    [
        ({"a.py": "from hangnet import b\n", "b.py": "def f():\n    import hangnet.a\n"}, "circle"),
        ({"sim/x.py": "from hangnet.data import y\n", "data/y.py": ""}, "upward"),
    ],
)
def test_the_checks_can_fail(tmp_path, files, rule):
    for name, text in files.items():
        path = tmp_path / "hangnet" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    graph = import_graph(tmp_path)
    graph.pop(FACE, None)
    if rule == "circle":
        assert circles(graph) == [["hangnet.a", "hangnet.b"]]
    else:
        assert upward_imports(graph) == ["hangnet.sim.x -> hangnet.data.y"]

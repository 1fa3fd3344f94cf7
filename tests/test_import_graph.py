"""The import graph of ``src/mks``, read from the source files with ``ast``: no cycle, and the top layers stay on top.

Rules of the graph (no module is imported to build it):

- A node is a module of ``src/mks`` (a package is its ``__init__.py``).
- ``import a.b.c`` is an edge to ``a.b.c``; ``from a.b import c`` is an edge to the module ``a.b.c`` when that is
  a module of the tree, else to ``a.b``; relative imports are resolved against the importing module. Only edges
  to ``mks`` modules count.
- Importing a submodule does not add edges to its parent packages: a package's ``__init__`` re-exporting its
  submodules is not a cycle.
- **Cycles** are sought among *module-level* imports: those that run when the module is imported, including
  imports in class bodies and in ``try``/``if`` blocks at module level, but not imports inside functions (they run
  when the function is called, after every module has loaded) and not ``if TYPE_CHECKING:`` blocks. Any cycle
  fails; there are no exemptions.
- **Layer rules** count *every* import, function-level included: nothing outside ``mks.cli`` imports ``mks.cli``
  (``mks.__main__``, the ``python -m mks`` entry point, is the command line's own), and nothing outside
  ``mks.apps`` and ``mks.cli`` imports ``mks.apps``.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
ROOT = SRC / "mks"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py")) if "__pycache__" not in p.parts}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.Module) -> list[tuple[ast.stmt, bool]]:
    """Every import statement, with whether it runs at module import time."""
    out: list[tuple[ast.stmt, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                out.append((child, top))
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, False)
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                for stmt in child.body:
                    visit(ast.Module(body=[stmt], type_ignores=[]), False)
                for stmt in child.orelse:
                    visit(ast.Module(body=[stmt], type_ignores=[]), top)
            else:
                visit(child, top)

    visit(tree, True)
    return out


def _targets(stmt: ast.stmt, module: str, is_package: bool, modules: dict[str, Path]) -> list[str]:
    if isinstance(stmt, ast.Import):
        return [a.name for a in stmt.names]
    base = stmt.module or ""
    if stmt.level:
        pkg = module.split(".") if is_package else module.split(".")[:-1]
        pkg = pkg[: len(pkg) - (stmt.level - 1)]
        base = ".".join(pkg + ([base] if base else []))
    out = []
    for alias in stmt.names:
        sub = f"{base}.{alias.name}"
        out.append(sub if sub in modules else base)
    return out


def _graph() -> tuple[dict[str, set[str]], dict[str, list[tuple[str, int]]]]:
    """(module-level edges, every import with its line) of every module."""
    modules = _modules()
    top_edges: dict[str, set[str]] = {m: set() for m in modules}
    every: dict[str, list[tuple[str, int]]] = {m: [] for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for stmt, top in _imports(tree):
            for target in _targets(stmt, name, path.name == "__init__.py", modules):
                if target != "mks" and not target.startswith("mks."):
                    continue
                every[name].append((target, stmt.lineno))
                if top and target in modules and target != name:
                    top_edges[name].add(target)
    return top_edges, every


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as a sorted list."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    import sys

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(edges) + 100))
    try:
        for v in sorted(edges):
            if v not in index:
                strong(v)
    finally:
        sys.setrecursionlimit(limit)
    return out


def _path_in(comp: list[str], edges: dict[str, set[str]]) -> list[str]:
    """One cycle through the component's first module, for the message."""
    start = comp[0]
    members = set(comp)
    prev = {start: None}
    todo = [start]
    while todo:
        v = todo.pop(0)
        for w in sorted(edges[v] & members):
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return list(reversed(path)) + [start]
            if w not in prev:
                prev[w] = v
                todo.append(w)
    return comp


def test_the_graph_reader_sees_the_package():
    """Guard against a vacuous pass: the reader finds the package's modules and their known imports."""
    edges, every = _graph()
    assert len(edges) > 50
    assert "mks.sensors.driver" in edges["mks.sensors.registry"]
    assert "mks.sensors.kernel" in edges["mks.sensors"]


def test_cycle_finder_finds_a_planted_cycle():
    """Oracle: a hand-made graph with one 3-cycle and a self-contained chain."""
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(edges) == [["a", "b", "c"]]
    assert _path_in(["a", "b", "c"], edges) == ["a", "b", "c", "a"]


def test_no_import_cycle():
    edges, _ = _graph()
    cycles = _cycles(edges)
    msg = "\n".join(" -> ".join(_path_in(c, edges)) + f"   (component: {', '.join(c)})" for c in cycles)
    assert not cycles, f"module-level import cycles:\n{msg}"


@pytest.mark.parametrize("layer, allowed", [("mks.cli", ("mks.cli", "mks.__main__")),
                                            ("mks.apps", ("mks.apps", "mks.cli", "mks.__main__"))])
def test_top_layers_are_imported_only_from_above(layer, allowed):
    """Nothing outside mks.cli imports mks.cli; the library (outside mks.apps and mks.cli) never imports
    mks.apps; function-level imports count."""
    _, every = _graph()
    bad = []
    for module, targets in every.items():
        if any(module == a or module.startswith(a + ".") for a in allowed):
            continue
        for target, line in targets:
            if target == layer or target.startswith(layer + "."):
                bad.append(f"{module}:{line} imports {target}")
    assert not bad, "\n".join(bad)

"""The package's modules import one another one way: no circle, function-level and TYPE_CHECKING imports included.

A circle that only works because one import sits inside a function (or under ``TYPE_CHECKING``) breaks the day that
import moves to the top of its file, and it ties the lower layer to the upper one; this walks every module's
``import`` statements with :mod:`ast` and fails on any cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]

KNOWN_CYCLES: set[frozenset[str]] = set()
"""cycles the package still has, each named by its modules (none left)"""


def package_modules() -> dict[str, Path]:
    """Every module of the distribution by its installed name, ``bufferx_o3d.pipelines`` from the ``pipelines/``
    folder as pyproject's package-dir maps it."""
    roots = {"bufferx_o3d": ROOT / "bufferx_o3d", **{name: ROOT / folder for name, folder in PACKAGE_DIRS.items()}}
    modules: dict[str, Path] = {}
    for name, folder in roots.items():
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join((name, *parts))] = path
    return modules


def imported_modules(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that module ``name`` imports anywhere in its file: ``import X`` counts X, ``from X
    import y`` counts X.y when y is a module and X otherwise (a module's parent packages are imported before it
    runs, so they are not its dependencies)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            targets = [f"{origin}.{a.name}" if f"{origin}.{a.name}" in modules else origin for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # `import a.b.c` of a name inside a.b
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = package_modules()
    return {name: imported_modules(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted: every import circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_walker_sees_the_packages_modules_and_their_function_level_imports():
    graph = import_graph()
    assert "bufferx_o3d.pipelines.pose_graph" in graph and "bufferx_o3d.sim.scenes" in graph
    # pipeline.py imports the diagnosis at module level, metrics.py the solvers inside align_trajectories, and
    # `from . import props` in a scene is props, not the package
    assert "bufferx_o3d.diagnosis" in graph["bufferx_o3d.pipeline"]
    assert "bufferx_o3d.solvers" in graph["bufferx_o3d.metrics"]
    assert graph["bufferx_o3d.sim.scenes.forest"] >= {"bufferx_o3d.sim.scenes.props", "bufferx_o3d.sim.mesh"}
    assert "bufferx_o3d.sim.scenes" not in graph["bufferx_o3d.sim.scenes.forest"]


def test_the_walker_finds_a_cycle_through_a_function_level_import():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_among_the_packages_modules():
    found = [c for c in cycles(import_graph()) if frozenset(c) not in KNOWN_CYCLES]
    assert not found, "import cycles (each a set of modules that import one another): " + "; ".join(
        " <-> ".join(c) for c in found
    )

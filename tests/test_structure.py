"""The package's shape, checked from its source: no import circle, no module over 400 lines, each
method name spelled in one module (issue 14)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from acpstudy.methods import METHODS

PACKAGE = Path(__file__).resolve().parents[1] / "acpstudy"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """acpstudy modules that ``name`` imports when it runs: at import time or inside functions
    (lazy imports count: they run too), not under ``if TYPE_CHECKING``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for other in child.orelse:
                    visit(other)
                continue
            if isinstance(child, ast.Import):
                found.update(a.name for a in child.names if a.name.split(".")[0] == "acpstudy")
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                if target.split(".")[0] != "acpstudy":
                    continue
                found.add(target)
                for alias in child.names:  # `from . import x` where x is a module
                    if f"{target}.{alias.name}" in modules:
                        found.add(f"{target}.{alias.name}")
            visit(child)

    visit(ast.parse(path.read_text()))
    return {m for m in found if m in modules and m != name}


def test_no_import_circle() -> None:
    modules = _modules()
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    # a package imports its parents' __init__ on the way: those edges are Python's, not a circle
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt.startswith(node + ".") or node.startswith(nxt + "."):
                continue  # a package and its own submodules
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt) :] + [nxt]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if nxt not in state:
                walk(nxt)
        stack.pop()
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            walk(name)


def test_no_module_over_400_lines() -> None:
    long = {n: len(p.read_text().splitlines()) for n, p in _modules().items()}
    assert {n: k for n, k in long.items() if k > 400} == {}


def test_each_method_name_is_spelled_in_one_module() -> None:
    names = list(METHODS)
    assert {"np", "ap", "pirl", "acp", "acp-no-res", "acp-no-ext"} <= set(names)
    for method in names:
        spelled = sorted(
            n for n, p in _modules().items() if f'"{method}"' in p.read_text() or f"'{method}'" in p.read_text()
        )
        assert spelled == ["acpstudy.methods"], f"{method!r} is spelled in {spelled}"

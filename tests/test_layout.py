"""The framework's layout: no import cycle, no method, case or study named, no back end at import.

The import graph is read from the source (``ast``), function-level imports included (a cycle
through a deferred import is still a cycle), ``if TYPE_CHECKING:`` blocks excluded.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

FRAMEWORK = Path(__file__).resolve().parent.parent / "comparison"
MODULES = sorted(p for p in FRAMEWORK.glob("*.py"))


def _module_name(path: Path) -> str:
    return "comparison" if path.name == "__init__.py" else f"comparison.{path.stem}"


def _runtime_nodes(tree: ast.Module) -> list[ast.AST]:
    """Every node but those under ``if TYPE_CHECKING:``."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    return [n for n in ast.walk(tree) if id(n) not in skip]


def imports(path: Path) -> list[tuple[str, bool]]:
    """``(absolute module, at module level)`` for every import the module runs."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    out = []
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                out.append((node.module or "", id(node) in top))
                continue
            base = "comparison" + (f".{node.module}" if node.module else "")
            if node.module:
                out.append((base, id(node) in top))
            else:  # from . import x: the submodule x, or a name of the package
                for a in node.names:
                    sub = f"comparison.{a.name}"
                    out.append((sub if (FRAMEWORK / f"{a.name}.py").exists() else "comparison", id(node) in top))
    return out


def graph() -> dict[str, set[str]]:
    return {_module_name(p): {m for m, _ in imports(p) if m == "comparison" or m.startswith("comparison.")}
            for p in MODULES}


def test_the_framework_has_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(g.get(node, ())):
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node, [node])
    assert len(g) >= 15  # the walk saw the whole package, not an empty folder


def test_records_import_nothing_of_the_package():
    # the harness and the store meet in records.py, so it must stay a leaf
    assert graph()["comparison.records"] == set()


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_the_framework_imports_no_method_case_or_back_end(path: Path):
    for module, top_level in imports(path):
        root = module.split(".")[0]
        assert root not in {"methods", "cases"}, f"{path.name} imports {module}"
        if top_level:
            assert root not in {"dolfinx", "dolfinx_solver", "skfem", "mpi4py", "petsc4py", "numba",
                                "pyvista", "matplotlib", "dask"}, f"{path.name} imports the back end {module} at load"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_no_module_of_the_framework_mentions_a_paper_or_a_study(path: Path):
    text = path.read_text()
    hits = [m.group(0) for m in re.finditer(r"(?i)\bpaper(s|'s)?\b|jiang", text)]
    assert not hits, f"{path.name} names {sorted(set(hits))}"

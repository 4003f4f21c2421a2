"""gexplore's import graph is a DAG, and no gexplore module is imported inside a function.

The graph is read from the source with ``ast``: module -> each gexplore module its top
level imports (``if TYPE_CHECKING:`` blocks aside, since they never run), plus the
``__init__`` of every package of the imported module that the importer lies outside of
(importing ``gexplore.pg.scores`` from ``gexplore.sweep`` first runs
``gexplore/pg/__init__.py``). A failure names the file and line of every edge of the
circle, or of the function-level import.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# package directory -> its module name (envs/ and configs/ install as gexplore.envs, gexplore.configs)
PACKAGES = {ROOT / "gexplore": "gexplore", ROOT / "envs": "gexplore.envs", ROOT / "configs": "gexplore.configs"}


def modules() -> dict[str, Path]:
    found = {}
    for folder, name in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = [name, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _targets(node, module: str, path: Path, known) -> list[str]:
    """The gexplore modules one import statement names."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name in known]
    base = node.module or ""
    if node.level:
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for _ in range(node.level - 1):
            package = package.rpartition(".")[0]
        base = f"{package}.{base}" if base else package
    out = []
    for alias in node.names:
        sub = f"{base}.{alias.name}"
        if sub in known:
            out.append(sub)
        elif base in known:
            out.append(base)
    return out


def _walk_top(body, in_function=False):
    """(import node, inside a function?) for every import of a body, skipping TYPE_CHECKING blocks."""
    for node in body:
        if isinstance(node, ast.If) and _is_type_checking(node):
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, in_function
            continue
        inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        for field in ("body", "orelse", "finalbody", "handlers"):
            children = getattr(node, field, None)
            if isinstance(children, list):
                yield from _walk_top(children, inner)
        if isinstance(node, ast.Try):
            for handler in node.handlers:
                yield from _walk_top(handler.body, inner)


def graph():
    """(edges: module -> {target: (path, line)}, function-level imports: [(path, line, target)])."""
    known = modules()
    edges: dict[str, dict[str, tuple[Path, int]]] = {m: {} for m in known}
    inner = []
    for module, path in known.items():
        tree = ast.parse(path.read_text(), str(path))
        for node, in_function in _walk_top(tree.body):
            for target in _targets(node, module, path, known):
                if in_function:
                    inner.append((path, node.lineno, target))
                    continue
                edges[module].setdefault(target, (path, node.lineno))
                parts = target.split(".")
                for k in range(2, len(parts)):
                    parent = ".".join(parts[:k])
                    if parent in known and not (module == parent or module.startswith(parent + ".")):
                        edges[module].setdefault(parent, (path, node.lineno))
    return edges, inner


def find_cycle(edges) -> list[str] | None:
    colour = {m: 0 for m in edges}
    stack: list[str] = []

    def visit(m):
        colour[m] = 1
        stack.append(m)
        for t in sorted(edges[m]):
            if t == m:
                continue
            if colour[t] == 1:
                return stack[stack.index(t):] + [t]
            if colour[t] == 0:
                found = visit(t)
                if found:
                    return found
        stack.pop()
        colour[m] = 2
        return None

    for m in sorted(edges):
        if colour[m] == 0:
            found = visit(m)
            if found:
                return found
    return None


def _describe(cycle, edges) -> str:
    lines = []
    for a, b in zip(cycle, cycle[1:]):
        path, line = edges[a][b]
        lines.append(f"{path.relative_to(ROOT)}:{line}: {a} imports {b}")
    return "\n".join(lines)


def test_the_import_graph_has_no_circle():
    edges, _ = graph()
    cycle = find_cycle(edges)
    assert cycle is None, "import circle:\n" + _describe(cycle, edges)


def test_no_gexplore_module_is_imported_inside_a_function():
    _, inner = graph()
    found = [f"{path.relative_to(ROOT)}:{line}: imports {target} inside a function" for path, line, target in inner]
    assert not found, "\n".join(found)


def test_the_cycle_finder_names_a_circle_with_its_lines():
    a, b = ROOT / "a.py", ROOT / "b.py"
    edges = {"x.a": {"x.b": (a, 3)}, "x.b": {"x.a": (b, 7)}}
    cycle = find_cycle(edges)
    assert cycle == ["x.a", "x.b", "x.a"]
    assert _describe(cycle, edges) == "a.py:3: x.a imports x.b\nb.py:7: x.b imports x.a"


def test_the_walk_sees_imports_inside_functions_and_skips_type_checking():
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import gexplore.sweep\n"
                     "def f():\n    from gexplore import config\n")
    found = [(node.lineno, inside) for node, inside in _walk_top(tree.body)]
    assert found == [(1, False), (5, True)]


def test_every_package_declares_all():
    for folder in (ROOT / "gexplore").rglob("__init__.py"):
        tree = ast.parse(folder.read_text())
        names = [t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)]
        assert "__all__" in names, f"{folder.relative_to(ROOT)} declares no __all__"


def test_no_module_re_exports_with_noqa():
    found = []
    for path in modules().values():
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if "noqa: F401" in line and "gexplore" in line:
                found.append(f"{path.relative_to(ROOT)}:{i}")
    assert not found, "re-exports kept alive by noqa: F401 (declare __all__ instead):\n" + "\n".join(found)


def test_pyproject_lists_every_package():
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    packages = {m for m, p in modules().items() if p.name == "__init__.py"}
    assert packages <= listed, f"packages missing from pyproject.toml: {sorted(packages - listed)}"

"""The layering: escortopt's core imports neither escortopt.solvers nor escortopt.studies
(the folders solvers/ and studies/, installed under the escortopt name), solvers does not
import studies, and no product module imports the tests (their oracles, tests/oracles/) or
the development tools (tools/); and no module of the three reaches itself through its
imports (no import circle).  Every module's imports are parsed (those inside functions too),
relative ones resolved."""

import ast
from functools import cache
from itertools import pairwise
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


INSTALLED_AS = {"solvers": "escortopt.solvers", "studies": "escortopt.studies"}
"""The folders installed under another name (pyproject.toml's package-dir)."""
SOLVERS, STUDIES = INSTALLED_AS["solvers"], INSTALLED_AS["studies"]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    if parts and parts[0] in INSTALLED_AS:
        parts = [INSTALLED_AS[parts[0]], *parts[1:]]
    return ".".join(parts)


def imports(path: Path, source: str | None = None) -> set[str]:
    """The absolute names of every module a file (its text ``source`` if given) imports,
    anywhere in it."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8") if source is None else source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            out.add(module)
            out |= {f"{module}.{a.name}" if module else a.name for a in node.names}  # (a submodule by name)
    return out


def _files(package: str):
    return sorted((ROOT / package).rglob("*.py"))


def _violations(package: str, forbidden) -> list[str]:
    bad = []
    for path in _files(package):
        for module in sorted(imports(path)):
            if any(module == f or module.startswith(f + ".") for f in forbidden(path)):
                bad.append(f"{path.relative_to(ROOT)} imports {module}")
    return bad


def test_escortopt_imports_neither_solvers_nor_studies():
    assert not _violations("escortopt", lambda path: (SOLVERS, STUDIES, "solvers", "studies"))


def test_solvers_do_not_import_studies():
    assert not _violations("solvers", lambda path: (STUDIES, "studies"))


def test_the_folders_install_under_the_escortopt_name(tmp_path):
    """pyproject.toml maps each folder to its name, and outside the repository only the
    escortopt name imports (no top-level solvers or studies to clash with a user's own)."""
    import subprocess
    import sys
    import tomllib

    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert {v: k for k, v in setup["package-dir"].items() if v != "escortopt"} == INSTALLED_AS
    assert all(p.split(".")[0] == "escortopt" for p in setup["packages"])
    code = ("import importlib.util, escortopt.solvers, escortopt.studies.cli\n"
            "print(escortopt.solvers.__file__, escortopt.studies.cli.__file__)\n"
            "print(importlib.util.find_spec('solvers'), importlib.util.find_spec('studies'))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    files, tops = out.stdout.splitlines()
    assert files == f"{ROOT / 'solvers' / '__init__.py'} {ROOT / 'studies' / 'cli.py'}"
    assert tops == "None None"
    for folder in INSTALLED_AS:  # from the root the folder is importable by its own name: refused
        res = subprocess.run([sys.executable, "-c", f"import {folder}"], cwd=ROOT, capture_output=True, text=True)
        assert res.returncode == 1
        assert f"ImportError: '{folder}' is the package {INSTALLED_AS[folder]}: import it by that name" in res.stderr


def test_no_product_module_imports_the_tests_or_the_tools():
    for package in ("escortopt", "solvers", "studies"):
        assert not _violations(package, lambda path: ("tests", "tools"))


@pytest.mark.parametrize("source, expected", [
    ("import escortopt.solvers.team", "escortopt.solvers.team"),
    ("def f():\n    from escortopt.studies.bench import bench_context", "escortopt.studies.bench"),
    ("from .. import solvers", "solvers"),
    ("from ..studies import cli", "studies"),
    ("from tests.oracles import detection", "tests.oracles"),
])
def test_the_import_parser_sees_every_form(source, expected):
    """(The checks above cannot pass vacuously: the parser finds each form of import, a
    relative one resolved, one inside a function too.)"""
    assert expected in imports(ROOT / "escortopt" / "_probe.py", source)


# --- no import circles -------------------------------------------------------------------

PRODUCT = ("escortopt", "solvers", "studies")
"""The product's folders (their modules named as installed: :func:`_module_name`)."""


def _reached(path: Path, node: ast.Import | ast.ImportFrom, modules) -> set[str]:
    """The modules of ``modules`` one import statement of a file reaches: ``import a.b``
    reaches a.b; ``from a import b`` reaches a.b if that is a module, else a (a package:
    its __init__).  The packages above a module do not count (whatever imports them, they
    are imported before it)."""
    names = imports(path, ast.unparse(node))
    if isinstance(node, ast.Import):
        return names & modules
    module = min(names, key=len)  # (every other name is module.name)
    return {name if name in modules else module for name in names - {module}} & modules


@cache
def module_graph(packages=PRODUCT) -> dict[str, dict[str, int]]:
    """Every module of ``packages`` -> the modules of them it imports (anywhere in it),
    each with the line of its first such import."""
    files = {_module_name(path): path for package in packages for path in _files(package)}
    graph: dict[str, dict[str, int]] = {}
    for name, path in files.items():
        edges = graph[name] = {}
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target in _reached(path, node, files.keys() - {name}):
                    edges[target] = min(edges.get(target, node.lineno), node.lineno)
    return graph


def strongly_connected(graph) -> list[list[str]]:
    """The strongly connected components of a directed graph {node: successors}
    (Tarjan's algorithm): a component of more than one node is a set of circles."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    components = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            components.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return components


def shortest_circle(graph, component: list[str]) -> list[str]:
    """A shortest circle through the first node of a component: [a, b, ..., a]."""
    start, inside = component[0], set(component)
    parent: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w in inside and w not in parent:
                    parent[w] = v
                    following.append(w)
        frontier = following
    raise ValueError(f"{start} is on no circle")


def _describe(graph, component: list[str]) -> str:
    circle = shortest_circle(graph, component)
    steps = " -> ".join(f"{a} (line {graph[a][b]})" for a, b in pairwise(circle))
    return f"  {steps} -> {circle[-1]}\n    (the whole component: {', '.join(component)})"


def test_no_import_circles():
    """No module of escortopt, solvers or studies reaches itself through its imports (those
    inside functions and under TYPE_CHECKING too: each layer imports only those below it)."""
    graph = module_graph()
    circles = [c for c in strongly_connected(graph) if len(c) > 1]
    assert not circles, "import circles (each module with the line where it imports the next):\n" + \
        "\n".join(_describe(graph, c) for c in circles)


@pytest.mark.parametrize("source, expected", [
    ("from . import kernels", {"escortopt.kernels"}),
    ("from .motion import track", {"escortopt.motion"}),
    ("from escortopt import Config, belief", {"escortopt", "escortopt.belief"}),
    ("import escortopt.kernels.escort", {"escortopt.kernels.escort"}),
    ("import numpy", set()),
])
def test_an_import_reaches_the_module_it_names(source, expected):
    path = ROOT / "escortopt" / "_probe.py"
    modules = set(module_graph())
    assert _reached(path, ast.parse(source).body[0], modules) == expected


def test_the_circle_finder_sees_a_circle():
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1, "d": 1}, "d": {"c": 1}, "e": {"a": 1}}
    assert [c for c in strongly_connected(graph) if len(c) > 1] == [["a", "b", "c", "d"]]
    assert shortest_circle(graph, ["a", "b", "c", "d"]) == ["a", "b", "c", "a"]
    assert shortest_circle(graph, ["d", "a", "b", "c"]) == ["d", "c", "d"]

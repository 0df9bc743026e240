"""The layering: escortopt imports neither solvers nor studies, solvers does not import
studies, and no product module imports the test oracles of escortopt.reference.  Every
module's imports are parsed (those inside functions too), relative ones resolved."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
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
    assert not _violations("escortopt", lambda path: ("solvers", "studies"))


def test_solvers_do_not_import_studies():
    assert not _violations("solvers", lambda path: ("studies",))


def test_no_product_module_imports_the_reference_oracles():
    def forbidden(path):
        inside = (ROOT / "escortopt" / "reference") in path.parents
        return () if inside else ("escortopt.reference",)
    assert not _violations("escortopt", forbidden)
    assert not _violations("solvers", forbidden)


@pytest.mark.parametrize("source, expected", [
    ("import solvers.team", "solvers.team"),
    ("def f():\n    from studies.bench import bench_context", "studies.bench"),
    ("from .. import solvers", "solvers"),
    ("from ..studies import cli", "studies"),
    ("from .reference import detection", "escortopt.reference"),
])
def test_the_import_parser_sees_every_form(source, expected):
    """(The checks above cannot pass vacuously: the parser finds each form of import, a
    relative one resolved, one inside a function too.)"""
    assert expected in imports(ROOT / "escortopt" / "_probe.py", source)

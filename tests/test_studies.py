"""Every study is one module of the same shape, the command line only dispatches to it,
and the figure scripts import study modules, never the command line (issue 11, item 1)."""

import ast
import importlib
from pathlib import Path

import pytest

from studies import cli

ROOT = Path(__file__).resolve().parents[1]
SHAPE = ("NAME", "HELP", "add_arguments", "runs", "summarise", "format_tables", "run")


@pytest.mark.parametrize("name", cli.STUDIES)
def test_every_study_module_has_the_same_shape(name):
    module = importlib.import_module(f"studies.{name}")
    missing = [a for a in SHAPE if not hasattr(module, a)]
    assert not missing, f"studies/{name}.py lacks {missing}"
    assert module.NAME == name
    parser = cli.build_parser()
    args = parser.parse_args(["study", name])
    assert args.func is module.run and args.out == f"out/{name}"
    for option in ("workers", "engine", "address", "resume", "fresh", "config", "base_seed", "quiet"):
        assert hasattr(args, option), option


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names if node.module == "studies"}
    return names


@pytest.mark.parametrize("script", sorted((ROOT / "paper_figs").glob("*.py")), ids=lambda p: p.name)
def test_figure_scripts_import_study_modules_never_the_command_line(script):
    allowed = {f"studies.{name}" for name in cli.STUDIES} | {"studies", "studies.store", "studies.figures",
                                                             "studies.plots"}
    ours = {n for n in _imports(script) if n.split(".")[0] == "studies"}
    assert ours <= allowed, f"{script.name} imports {sorted(ours - allowed)}"


def test_the_command_line_module_holds_no_study():
    tree = ast.parse((ROOT / "studies" / "cli.py").read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert not {f for f in functions if f.startswith("cmd_") and f[4:] in cli.STUDIES}
    assert not {f for f in functions if f.startswith("format_")}
    assert not (ROOT / "studies" / "study_cli.py").exists()

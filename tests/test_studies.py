"""Every study is one module of the same shape, the command line only dispatches to it,
and the figure scripts import study modules, never the command line."""

import ast
import importlib
from pathlib import Path

import pytest

from escortopt.studies import cli

ROOT = Path(__file__).resolve().parents[1]
SHAPE = ("NAME", "HELP", "add_arguments", "runs", "summarise", "format_tables", "run")


@pytest.mark.parametrize("name", cli.STUDIES)
def test_every_study_module_has_the_same_shape(name):
    module = importlib.import_module(f"escortopt.studies.{name}")
    missing = [a for a in SHAPE if not hasattr(module, a)]
    assert not missing, f"studies/{name}.py lacks {missing}"
    assert module.NAME.replace("-", "_") == name  # the command's name; its module's with _ for -
    parser = cli.build_parser()
    args = parser.parse_args(["study", module.NAME])
    assert args.func is module.run and args.out == f"out/{module.NAME}"
    for option in ("workers", "engine", "address", "resume", "fresh", "config", "base_seed", "quiet"):
        assert hasattr(args, option), option


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names if node.module == "escortopt.studies"}
    return names


@pytest.mark.parametrize("script", sorted((ROOT / "paper_figs").glob("*.py")), ids=lambda p: p.name)
def test_figure_scripts_import_study_modules_never_the_command_line(script):
    allowed = {f"escortopt.studies.{name}" for name in cli.STUDIES} | {
        "escortopt.studies", "escortopt.studies.store", "escortopt.studies.figures", "escortopt.studies.plots",
        "escortopt.studies.files"}  # (files: the study directory or store a script is given)
    ours = {n for n in _imports(script) if n.startswith("escortopt.studies")}
    assert ours <= allowed, f"{script.name} imports {sorted(ours - allowed)}"


def test_the_command_line_module_holds_no_study():
    tree = ast.parse((ROOT / "studies" / "cli.py").read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert not {f for f in functions if f.startswith("cmd_") and f[4:] in cli.STUDIES}
    assert not {f for f in functions if f.startswith("format_")}
    assert not (ROOT / "studies" / "study_cli.py").exists()


TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 5.0\n')


def _table(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(("|", "Outcomes"))]


def test_calibrate_runs_through_the_sweep_runner_and_resumes(tmp_path, capsys):
    from escortopt.studies.store import ResultStore

    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "cal"
    args = ["calibrate", "--seeds", "2", "--config", str(config), "--out", str(out), "--quiet", "--workers", "1"]
    assert cli.main(args) == 0
    first = capsys.readouterr().out
    table = _table(first)
    assert table[0] == f"Outcomes over environments (seeds) 0..1; `escortopt calibrate --seeds 2 --config {config}`:"
    assert table[1] == "| case | reached | collided | timeout | median time to goal |"
    assert [row.split(" | ")[0] for row in table[3:]] == ["| no objects", "| known objects (oracle)", "| blind",
                                                          "| mi-ucb, 2 escorts", "| si, 2 escorts", "| se, 2 escorts"]
    assert (out / "calibration.md").read_text().splitlines()[0] == table[0]
    records = ResultStore(out / "results.jsonl").records()
    assert len(records) == 12 and {r["study"] for r in records} == {"calibrate"}
    assert all(r["seed"] == r["tags"]["env"] for r in records)  # plain seeds: 'escortopt run --seed' replays a row
    assert {r["config"]["scenario"]["n_objects"] for r in records if r["tags"]["case"] == "no objects"} == {0}
    assert cli.main(args) == 2  # the store exists: --resume or --fresh, as for every study
    capsys.readouterr()
    assert cli.main(["study", *args, "--resume"]) == 0  # 'study calibrate' is the same command
    again = capsys.readouterr().out
    assert "12 already done" in again and _table(again) == table
    assert len(ResultStore(out / "results.jsonl").records()) == 12


def test_calibration_cases_that_are_one_run_are_run_once_and_counted_in_each(tmp_path, capsys):
    config = tmp_path / "no-objects.toml"
    config.write_text(TINY + "[scenario]\nn_objects = 0\n")
    out = tmp_path / "cal"
    assert cli.main(["calibrate", "--seeds", "1", "--config", str(config), "--out", str(out), "--quiet",
                     "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "runs: 5 " in text  # 'blind' is the 'no objects' run here
    rows = {row.split(" | ")[0][2:]: row for row in _table(text)[3:]}
    assert rows["no objects"].split(" | ")[1:] == rows["blind"].split(" | ")[1:]
    for row in rows.values():  # every case has its one episode
        counts = row.split(" | ")[1:4]
        assert all(c.endswith("/1") for c in counts) and sum(int(c[0]) for c in counts) == 1, row

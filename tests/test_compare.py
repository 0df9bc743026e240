"""``escortopt study compare``: your solvers paired on the same environments, from the
command line and from the Python recipe of docs/compare.md; a script without a main
guard is refused before any run."""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from escortopt.params import Config, ConfigError
from escortopt.studies import compare, sweep
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore, read_csv

ROOT = Path(__file__).resolve().parents[1]
TINY_TOML = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
             '[task]\ntime_limit = 6.0\n')
TINY = Config.from_dict(tomllib.loads(TINY_TOML))


def test_every_solver_meets_the_same_environments():
    specs = compare.runs(TINY, solvers=["cem", "pa=ilqr, ea=cem", "centralised-ipopt"], methods=["blind", "se"],
                         escorts=[1, 2], envs=2)
    solvers = {s.tags["solver"] for s in specs}
    assert solvers == {"cem", "pa=ilqr,ea=cem", "centralised-ipopt"}  # stored as every study stores them
    cells = {solver: sorted((s.tags["method"], s.tags["escorts"], s.tags["env"], s.config["seed"])
                            for s in specs if s.tags["solver"] == solver) for solver in solvers}
    assert len({tuple(c) for c in cells.values()}) == 1  # the same seeds, cell for cell
    assert len(cells["cem"]) == 2 + 4  # blind once per environment, SE per team size
    bicycle = compare.runs(TINY, solvers=["cem"], envs=1, robots=["unicycle", "bicycle"])
    assert sorted(s.config["robots"]["pa"]["model"] for s in bicycle) == ["bicycle", "unicycle"]


@pytest.mark.parametrize("solvers, message", [
    (["pa=ilqr"], "--solver 'pa=ilqr': solver: give both roles"),
    (["cem", "foo"], "--solver 'foo': solver must be one of"),
    (["cem", " cem"], "--solver cem given twice"),
])
def test_a_bad_solver_is_refused_before_any_work(solvers, message, tmp_path, capsys):
    out = tmp_path / "cmp"
    argv = ["study", "compare", "--out", str(out), "--quiet"]
    for s in solvers:
        argv += ["--solver", s]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1
    assert not out.exists()


def _record(spec, collided):
    return {"key": spec.key, "study": spec.study, "tags": spec.tags, "solver": spec.solver, "config": spec.config,
            "status": "ok", "collided": collided, "reached": not collided, "time_to_goal": None if collided else 40.0,
            "solver_failures": 0, "plan_time_median_s": 0.002}


def test_summary_pairs_every_solver_with_the_first_and_the_figure(tmp_path):
    specs = compare.runs(TINY, solvers=["cem", "ipopt"], methods=["se"], escorts=[2], envs=6)
    failed = {("cem", 0), ("ipopt", 0), ("ipopt", 1), ("ipopt", 2)}  # both fail env 0; only ipopt 1 and 2
    records = [_record(s, (s.tags["solver"], s.tags["env"]) in failed) for s in specs]
    summary, pairwise = compare.summarise(records)
    assert [(r["solver"], r["envs"], r["failures"], r["reached"]) for r in summary] == [("cem", 6, 1, 5),
                                                                                       ("ipopt", 6, 3, 3)]
    assert summary[0]["failure_lo"] < 1 / 6 < summary[0]["failure_hi"] and summary[0]["plan_time_median_ms"] == 2.0
    (pair,) = pairwise
    assert (pair["reference"], pair["solver"], pair["envs"], pair["only_ref_failed"], pair["only_cell_failed"]) == \
        ("cem", "ipopt", 6, 0, 2)
    assert pair["p_mcnemar"] == 0.5
    text = compare.format_tables(summary, pairwise)
    assert "| se | 2 | ipopt | 6 | 0.50 [" in text and "| se | 2 | cem | ipopt | 6 | 1 | 3 | 0 | 2 | 0.5 |" in text
    png = compare.draw_compare(summary, tmp_path / "compare.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


UNGUARDED = """from escortopt.studies.store import ResultStore
from escortopt.studies.sweep import execute
from escortopt.studies import compare
from escortopt.params import Config, Task

specs = compare.runs(Config(task=Task(time_limit=4)), solvers=["cem"], envs=1)
execute(specs, ResultStore(STORE), workers=1, progress=False)
"""


def test_a_script_without_a_main_guard_is_refused_before_any_run(tmp_path, monkeypatch):
    script = tmp_path / "mine.py"
    script.write_text(UNGUARDED)
    store = tmp_path / "out" / "results.jsonl"
    with pytest.raises(ConfigError, match=r"mine\.py, line 7: .*put the call under if __name__ == \"__main__\":"):
        exec(compile(UNGUARDED, str(script), "exec"), {"__name__": "__main__", "STORE": store})
    assert not store.exists()
    guarded = UNGUARDED.replace("\nexecute(", "\nif __name__ == '__main__':\n    execute(")
    script.write_text(guarded)
    assert sweep._guarded(str(script), 8) and sweep._guarded(str(script), 7) is False
    # a worker importing its parent's script (spawn's bootstrap) refuses to start a sweep too
    monkeypatch.setattr(sweep.mp.current_process(), "_inheriting", True, raising=False)
    with pytest.raises(ConfigError, match="main"):
        sweep.execute(compare.runs(TINY, solvers=["cem"], envs=1), ResultStore(store), workers=1, progress=False)
    assert not store.exists()


@pytest.mark.slow  # real episodes in spawned workers: about 20 s
def test_compare_from_the_command_line_writes_its_files_and_resumes(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    out = tmp_path / "cmp"
    argv = ["study", "compare", "--solver", "cem", "--solver", "pa=icem,ea=cem", "--methods", "se", "--escorts", "1",
            "--envs", "2", "--config", str(config), "--out", str(out), "--quiet", "--workers", "1"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "runs: 4 (0 already done, 4 ok, 0 failed)" in text
    assert "| se | 1 | cem | pa=icem,ea=cem | 2 |" in text
    for name in ("runs.csv", "summary.csv", "pairwise.csv"):
        assert (out / name).is_file()
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    runs = read_csv(out / "runs.csv", "")
    seeds = {s: sorted((r["tags.env"], r["seed"]) for r in runs if r["tags.solver"] == s) for s in
             ("cem", "pa=icem,ea=cem")}
    assert seeds["cem"] == seeds["pa=icem,ea=cem"] and len(seeds["cem"]) == 2
    assert len(read_csv(out / "summary.csv", "")) == 2 and len(read_csv(out / "pairwise.csv", "")) == 1
    assert main([*argv, "--resume", "--solver", "mppi"]) == 0  # a solver added later runs alone
    text = capsys.readouterr().out
    assert "runs: 6 (4 already done, 2 ok, 0 failed)" in text and "| se | 1 | cem | mppi | 2 |" in text
    assert len(ResultStore(out / "results.jsonl").records()) == 6


def _recipe() -> str:
    text = (ROOT / "docs" / "compare.md").read_text(encoding="utf-8")
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "execute(" in b]
    return block


@pytest.mark.slow  # the recipe as a script (its spawned workers import it): about 30 s
def test_the_documented_python_recipe_runs_as_written(tmp_path):
    (tmp_path / "my.toml").write_text(TINY_TOML)
    script = tmp_path / "recipe.py"
    script.write_text(_recipe())
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "| se | 2 | cem | pa=ilqr,ea=cem | 3 |" in proc.stdout
    assert (tmp_path / "out" / "my-compare" / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(ResultStore(tmp_path / "out" / "my-compare" / "results.jsonl").records()) == 9
    # without its main guard: one clear error before any run, no dead workers, no records
    unguarded = _recipe().replace('if __name__ == "__main__":\n', "if True:\n")
    script.write_text(unguarded)
    (tmp_path / "out" / "my-compare" / "results.jsonl").unlink()
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1].endswith('put the call under if __name__ == "__main__":')
    assert "worker" not in proc.stdout and not (tmp_path / "out" / "my-compare" / "results.jsonl").exists()

"""Every episode and study record names the versions it was made with; rerun says when they differ."""

from __future__ import annotations

import json
from importlib import metadata

import numpy as np

from escortopt.params import Config, Planner, Solvers, Task
from escortopt.provenance import version_differences, versions
from escortopt.solvers.cem_settings import Cem


def tiny_spec() -> dict:
    from escortopt.studies.sweep import Study

    base = Config(planner=Planner(rounds=1, horizon=4),
                  solvers=Solvers(cem=Cem(samples=20, elites=4, iterations=1)), task=Task(time_limit=3))
    return Study("provenance", base, axes={"method": ["se"], "escorts": [1]}, envs=1).runs()[0].to_dict()


def test_versions_name_python_and_the_numerical_packages():
    v = versions()
    assert v["numpy"] == np.__version__
    for name in ("python", "escortopt", "scipy", "numba", "casadi", "cvxpy"):
        assert v[name]
    assert v["casadi"] == metadata.version("casadi")


def test_differences_are_named_package_by_package():
    running = {"python": "3.11.7", "numpy": "2.4.6", "numba": "0.68.1"}
    assert version_differences(dict(running), running) == []
    assert version_differences({**running, "numpy": "2.3.0"}, running) == ["numpy 2.3.0 -> 2.4.6"]
    assert version_differences({"python": "3.11.7", "numpy": "2.4.6"}, running) == ["numba absent -> 0.68.1"]
    assert version_differences(None, running) == ["versions not recorded"]


def test_episode_and_study_records_carry_versions(tmp_path):
    from escortopt.studies.sweep import run_one

    ok = run_one(tiny_spec())
    assert ok["status"] == "ok" and ok["versions"] == versions()
    bad = run_one({**tiny_spec(), "config": {"method": "no-such-method"}})
    assert bad["status"] == "error" and bad["versions"] == versions()
    kept = run_one({**tiny_spec(), "keep_episode": True})
    assert kept["episode"]["versions"] == versions()
    json.dumps(ok)  # a record stays plain JSON


def _rerun_lines(tmp_path, capsys, **versions_change) -> list[str]:
    """What ``escortopt rerun`` prints of one tiny run whose stored versions are changed as
    given (a value of None drops the field)."""
    from escortopt.studies.cli import main
    from escortopt.studies.store import ResultStore
    from escortopt.studies.sweep import run_one

    rec = run_one(tiny_spec())
    changed = {**rec["versions"], **versions_change}
    rec["versions"] = {k: v for k, v in changed.items() if v is not None}
    store = tmp_path / "results.jsonl"
    ResultStore(store).append(rec)
    assert main(["rerun", "--sample", "1", str(store)]) == 0
    return capsys.readouterr().out.splitlines()


def test_rerun_names_the_versions_that_differ(tmp_path, capsys):
    out = "\n".join(_rerun_lines(tmp_path, capsys, numpy="1.0.0"))
    assert "identical" in out
    assert f"numpy 1.0.0 -> {np.__version__}" in out


def _versions_in_child(**env: str) -> dict:
    import os
    import subprocess
    import sys

    code = "import json; from escortopt.provenance import versions; print(json.dumps(versions()))"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout)


def test_versions_name_the_compiled_target_and_a_pinned_one():
    import llvmlite.binding as llvm
    from numba.core import config

    if config.CPU_NAME is None and config.CPU_FEATURES is None:
        assert versions()["cpu_target"].startswith(llvm.get_host_cpu_name() + ": ")
    assert _versions_in_child(NUMBA_CPU_NAME="haswell", NUMBA_CPU_FEATURES="")["cpu_target"] == \
        "haswell (pinned): its own features"
    assert _versions_in_child(NUMBA_CPU_NAME="generic", NUMBA_CPU_FEATURES="+sse2,+avx2,-fma")["cpu_target"] == \
        "generic (pinned): avx2"


def test_the_git_commit_is_named_and_left_out_of_the_differences(tmp_path):
    import subprocess
    from pathlib import Path

    import escortopt
    from escortopt.provenance import git_commit

    root = Path(escortopt.__file__).resolve().parents[1]
    if (root / ".git").exists():
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert git_commit().split("+")[0] == head.strip()
    running = {"numpy": "2.4.6", "git_commit": "abc"}
    assert version_differences({"numpy": "2.4.6", "git_commit": "def"}, running) == []
    assert version_differences({"numpy": "2.4.6", "cpu_target": "haswell: avx2,fma"}, running) == \
        ["cpu_target haswell: avx2,fma -> absent"]


def test_rerun_says_when_a_record_came_from_another_target(tmp_path, capsys):
    out = _rerun_lines(tmp_path, capsys, cpu_target="znver5: sse4.2,avx,avx2,fma,avx512f")
    target = [line for line in out if "another compiled target" in line]
    assert len(target) == 1 and f"znver5: sse4.2,avx,avx2,fma,avx512f -> {versions()['cpu_target']}" in target[0]
    assert not any("other versions" in line for line in out)


def test_rerun_refuses_a_negative_seed_and_a_sample_of_nothing(tmp_path, capsys):
    from escortopt.studies.cli import main
    from escortopt.studies.store import ResultStore
    from escortopt.studies.sweep import run_one

    store = tmp_path / "results.jsonl"
    ResultStore(store).append(run_one({**tiny_spec(), "config": {"method": "no-such-method"}}))  # an error record
    assert main(["rerun", "--seed", "-1", str(store)]) == 2
    assert capsys.readouterr().err.strip() == "error: --seed must be an integer >= 0, got -1"
    assert main(["rerun", str(store)]) == 2
    assert capsys.readouterr().err.strip() == f"error: store {str(store)!r}: no successful records to re-run"


def test_rerun_says_when_a_record_does_not_name_its_target(tmp_path, capsys):
    out = _rerun_lines(tmp_path, capsys, cpu_target=None)
    assert "  its compiled target was not recorded" in out and not any("another compiled target" in x for x in out)

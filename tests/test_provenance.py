"""Every episode and study record names the versions it was made with; rerun says when they differ."""

from __future__ import annotations

import json
from importlib import metadata

import numpy as np

from escortopt.params import Cem, Config, Planner, Solvers, Task
from escortopt.provenance import version_differences, versions


def tiny_spec() -> dict:
    from studies.sweep import Study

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
    from studies.sweep import run_one

    ok = run_one(tiny_spec())
    assert ok["status"] == "ok" and ok["versions"] == versions()
    bad = run_one({**tiny_spec(), "config": {"method": "no-such-method"}})
    assert bad["status"] == "error" and bad["versions"] == versions()
    kept = run_one({**tiny_spec(), "keep_episode": True})
    assert kept["episode"]["versions"] == versions()
    json.dumps(ok)  # a record stays plain JSON


def test_rerun_names_the_versions_that_differ(tmp_path, capsys):
    from studies.cli import main
    from studies.store import ResultStore
    from studies.sweep import run_one

    rec = run_one(tiny_spec())
    rec["versions"] = {**rec["versions"], "numpy": "1.0.0"}
    store = tmp_path / "results.jsonl"
    ResultStore(store).append(rec)
    assert main(["rerun", "--sample", "1", str(store)]) == 0
    out = capsys.readouterr().out
    assert "identical" in out
    assert f"numpy 1.0.0 -> {np.__version__}" in out

"""The development tools of tools/ other than the roofline (tests/test_roofline.py): the
build comparison and the samplers study's episodes re-timed."""

import subprocess
import sys
from pathlib import Path

import pytest

from tools import bench_builds, team_episodes

ROOT = Path(__file__).resolve().parents[1]


def test_the_tools_run_as_scripts():
    for tool in ("bench_builds", "team_episodes"):
        out = subprocess.run([sys.executable, f"tools/{tool}.py", "--help"], cwd=ROOT, capture_output=True,
                             text=True, check=True)
        assert out.stdout.startswith("usage:")


def test_builds_against_a_non_checkout_is_one_line(tmp_path, capsys):
    assert bench_builds.main([str(tmp_path)]) == 2
    assert capsys.readouterr().err == (f"error: {str(tmp_path)!r} is not a checkout of escortopt (a directory "
                                       "holding escortopt/)\n")
    assert bench_builds.main([str(ROOT), "--rounds", "0"]) == 2
    assert capsys.readouterr().err == "error: --rounds must be an integer >= 1, got 0\n"


@pytest.mark.slow
def test_builds_against_this_checkout_times_both_in_turn():
    r = bench_builds.compare_builds(str(ROOT), rounds=1, steps=1)
    assert len(r["this_ms"]) == len(r["other_ms"]) == 1 and r["ratio"] > 0


@pytest.mark.slow
def test_builds_compared_step_by_step():
    r = bench_builds.compare_builds_stepwise(str(ROOT), pairs=2)
    assert len(r["this_ms"]) == len(r["other_ms"]) == 2 and r["ratio"] > 0 and r["ratio_q1"] <= r["ratio_q3"]


def test_team_episodes_re_runs_the_stored_episodes_and_checks_them(tmp_path):
    """Dec-CEM's and the fast team's stored SE episodes re-run in turn, both planning times
    and their ratio, and each re-run checked against its record: a record changed by hand
    is counted as not identical."""
    from escortopt.params import load_config
    from escortopt.studies import samplers
    from escortopt.studies.store import ResultStore
    from escortopt.studies.sweep import run_one

    cfg_path = tmp_path / "tiny.toml"
    cfg_path.write_text('[planner]\nrounds = 1\nhorizon = 5\n[solvers.cem]\nsamples = 20\nelites = 4\n'
                        'iterations = 1\n[solvers.mppi]\nsamples = 20\niterations = 1\n[task]\ntime_limit = 3.0\n')
    cells = {c: samplers.CELLS[c] for c in (samplers.REFERENCE, samplers.FAST_CELLS[0])}
    store = ResultStore(tmp_path / "results.jsonl")
    for spec in samplers.runs(load_config(cfg_path), envs=2, escorts=(1,), methods=("se",), cells=cells):
        store.append(run_one(spec.to_dict()))
    (row,) = team_episodes.team_episodes(str(store.path), envs=2, escorts=(1,))
    assert row["envs"] == 2 and row["identical"] == row["reruns"] == 4
    assert row["reference_ms"] > 0 and row["cell_ms"] > 0 and row["ratio_per_env"] > 0
    assert row["ratio_of_medians"] == pytest.approx(row["cell_ms"] / row["reference_ms"])
    rec = next(iter(store.latest().values()))
    store.append({**rec, "min_clearance": rec["min_clearance"] + 1.0})
    (row,) = team_episodes.team_episodes(str(store.path), envs=2, escorts=(1,))
    assert row["identical"] == 3


def test_team_episodes_refuses_bad_input(tmp_path, capsys):
    assert team_episodes.main(["--envs", "0"]) == 2
    assert "--envs must be an integer >= 1" in capsys.readouterr().err
    assert team_episodes.main(["--envs", "2", "--store", str(tmp_path)]) == 2
    assert "is not a file" in capsys.readouterr().err
    other = ROOT / "paper_figs" / "results" / "fig3" / "results.jsonl"
    assert team_episodes.main(["--envs", "2", "--store", str(other)]) == 2
    assert "not a store of study 'samplers'" in capsys.readouterr().err

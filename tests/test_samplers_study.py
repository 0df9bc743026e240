"""``escortopt study samplers`` from the command line on a tiny configuration, then its
figure script on the store it wrote."""

import subprocess
import sys
from pathlib import Path

import pytest

from escortopt.studies import samplers
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]
TINY = ('[planner]\nrounds = 1\nhorizon = 5\n[solvers.cem]\nsamples = 20\nelites = 4\niterations = 1\n'
        '[task]\ntime_limit = 3.0\n'
        '[solvers.icem]\nsamples = 20\nelites = 4\niterations = 2\n'
        '[solvers.mppi]\nsamples = 20\niterations = 1\n'
        '[solvers.predictive_sampling]\nsamples = 20\niterations = 1\n')


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_samplers_study_runs_every_cell_pairs_it_with_cem_and_draws(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "samplers"
    assert main(["study", "samplers", "--envs", "2", "--escorts", "1", "--config", str(config), "--out", str(out),
                 "--quiet"]) == 0
    recs = ResultStore(out / "results.jsonl").records()
    assert len(recs) == len(samplers.CELLS) * len(samplers.METHODS) * 2
    assert {r["tags"]["cell"] for r in recs} == set(samplers.CELLS)
    low = next(r for r in recs if r["tags"]["cell"] == "icem-low")
    assert low["solver"] == "icem" and low["config"]["solvers"]["icem"]["samples"] == 50  # the cell's own budget
    summary, pairs = samplers.summarise(recs)
    assert len(summary) == len(samplers.CELLS) * len(samplers.METHODS)
    assert {p["cell"] for p in pairs} == set(samplers.CELLS) - {"cem"}
    assert all(r["time_vs_cem"] is not None for r in summary)
    assert next(r for r in summary if r["cell"] == "cem")["time_vs_cem"] == 1.0
    assert "predictive-sampling-low" in capsys.readouterr().out
    assert (out / "samplers.png").read_bytes()[:4] == b"\x89PNG"
    done = subprocess.run([sys.executable, str(ROOT / "paper_figs" / "samplers.py"), str(out), "--out",
                           str(tmp_path / "fig.png")], capture_output=True, text=True, check=True)
    assert "| se | 1 | icem |" in done.stdout and (tmp_path / "fig.png").exists()


def test_tuning_cells_run_on_other_environments_and_cells_interleave():
    from escortopt.studies.sweep import env_seed

    tune = samplers.runs(envs=2, escorts=(1,), methods=("se",), base_seed=samplers.TUNING_SEED,
                         cells=samplers.TUNING_CELLS)
    judge = samplers.runs(envs=2, escorts=(1,), methods=("se",))
    assert {r.tags["cell"] for r in tune} == set(samplers.TUNING_CELLS)
    assert {r.config["seed"] for r in tune} == {env_seed(samplers.TUNING_SEED, e) for e in range(2)}
    assert not {r.config["seed"] for r in tune} & {r.config["seed"] for r in judge}
    # environment by environment, every cell in turn
    assert [r.tags["env"] for r in judge] == [0] * len(samplers.CELLS) + [1] * len(samplers.CELLS)
    assert set(samplers.FAST_CELLS) <= set(samplers.CELLS) and set(samplers.FAST_CELLS) <= set(samplers.TUNING_CELLS)
    assert all(samplers.CELLS[c] == samplers.TUNING_CELLS[c] for c in samplers.FAST_CELLS)  # judged as tuned


def test_tune_refuses_other_environments_before_any_work(tmp_path, capsys):
    assert main(["study", "samplers", "--tune", "--base-seed", "7", "--envs", "1", "--out", str(tmp_path / "t")]) == 2
    assert "--tune runs on base_seed 1" in capsys.readouterr().err
    assert not (tmp_path / "t" / "results.jsonl").exists()


def test_the_bench_times_the_first_fast_cell_as_the_study_runs_it():
    from escortopt.studies.bench import bench_context, fast_team

    cell, solver, ctx = fast_team(bench_context(samples=200))
    assert cell == samplers.FAST_CELLS[0] and solver == samplers.CELLS[cell][0]
    settings = samplers.CELLS[cell][1]
    assert ctx.config.planner.rounds == settings["planner.rounds"]
    assert ctx.config.solvers.mppi.samples == settings["solvers.mppi.samples"]
    assert ctx.config.solvers.mppi.iterations == settings["solvers.mppi.iterations"]


def test_tune_writes_its_own_store_by_default(tmp_path, monkeypatch):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    monkeypatch.chdir(tmp_path)
    assert main(["study", "samplers", "--tune", "--envs", "1", "--escorts", "1", "--config", str(config),
                 "--quiet"]) == 0
    assert (tmp_path / "out" / "samplers-tuning" / "results.jsonl").exists()
    assert not (tmp_path / "out" / "samplers").exists()  # never the judging run's default store

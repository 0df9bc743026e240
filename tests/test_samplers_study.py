"""``escortopt study samplers`` from the command line on a tiny configuration, then its
figure script on the store it wrote."""

import subprocess
import sys
from pathlib import Path

from studies import samplers
from studies.cli import main
from studies.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]
TINY = ('[planner]\nsamples = 20\nelites = 4\niterations = 1\nrounds = 1\nhorizon = 5\n'
        '[task]\ntime_limit = 3.0\n'
        '[solvers.icem]\nsamples = 20\nelites = 4\niterations = 2\n'
        '[solvers.mppi]\nsamples = 20\niterations = 1\n'
        '[solvers.predictive_sampling]\nsamples = 20\niterations = 1\n')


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

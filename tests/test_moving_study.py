"""``escortopt study moving`` and moving worlds from the command line: the cells, the speed-0
cells being Fig. 3's runs, the pairing, the command, bad input."""

import subprocess
import sys
from pathlib import Path

import pytest

from escortopt.studies import cli, fig3, moving
from escortopt.studies.store import ResultStore

TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 4.0\n')
ROOT = Path(__file__).resolve().parents[1]


def test_cells_are_the_issues_grid():
    specs = moving.runs(envs=2)
    cells = {(s.tags["pursuers"], s.tags["speed"], s.tags["method"], s.tags["belief"], s.tags["escorts"])
             for s in specs}
    for v in (0.25, 0.5, 1.0):
        for b in (1, 2, 3):
            for m in ("mi-ucb", "si", "se"):
                assert {(0, v, m, "cv", b), (0, v, m, "static", b)} <= cells
            assert (0, v, "se-detection", "static", b) in cells
            assert (0, v, "se-detection", "cv", b) not in cells  # refused by the config
        assert {(0, v, "blind", "cv", 0), (0, v, "blind", "static", 0)} <= cells
    assert {(2, 1.0, "se", bel, b) for bel in ("cv", "static") for b in (1, 2, 3)} <= cells
    cfg = next(s.config for s in specs if s.tags["pursuers"] == 2 and s.tags["method"] == "se")
    assert cfg["objects"]["pursuers"] == 2 and cfg["objects"]["v_p"] == 1.0 and cfg["objects"]["motion"] == "cv"
    kinds = [(s.tags["escorts"] > 1, s.tags["pursuers"] > 0) for s in specs]
    assert kinds == sorted(kinds)  # one escort first, the pursuers after the speeds


def test_speed_zero_cells_are_fig3s_runs():
    """At v_obj = 0 the configuration is Fig. 3's, so the run key is Fig. 3's: the study reuses
    those runs, and a re-run of them is a re-run of Fig. 3."""
    ours = {s.key for s in moving.runs(envs=3, speeds=(0.0,), pursuers=False)}
    theirs = {s.key for s in fig3.runs(envs=3)}
    assert ours == theirs


def _rec(method, b, belief, env, collided, speed=1.0):
    return {"status": "ok", "tags": {"pursuers": 0, "speed": speed, "method": method, "belief": belief, "escorts": b,
                                     "env": env}, "collided": collided, "reached": not collided,
            "nees_final": 1.0 if belief == "cv" else 50.0, "revisits": 0, "pa_p_avoid_median": 0.1,
            "pa_p_below_half": 0.9}


def test_pairs_and_claims():
    recs = [_rec("se", 1, "cv", e, e < 2) for e in range(12)]
    recs += [_rec("se", 1, "static", e, e < 9) for e in range(12)]
    recs += [_rec("blind", 0, "cv", e, e < 10) for e in range(12)]
    recs += [_rec("mi-ucb", 1, "cv", e, e < 5) for e in range(12)]
    summary, pairs = moving.summarise(recs)
    got = {(r["method"], r["belief"], r["against"]): r for r in pairs}
    vs = got[("se", "cv", "static belief")]
    assert (vs["only_ref_failed"], vs["only_cell_failed"], vs["envs"]) == (7, 0, 12) and vs["p_mcnemar"] < 0.05
    assert got[("se", "cv", "blind")]["ref_failures"] == 10
    assert got[("se", "cv", "mi-ucb")]["ref_failures"] == 5
    text = "\n".join(moving.claims(summary, pairs))
    assert "the best method is se" in text and "significantly better than blind" in text
    assert "fails 2/12, with the static one 9/12" in text and "median NEES at the end 1 against 50" in text
    assert "| v_obj |" in moving.format_tables(summary, pairs)


@pytest.mark.slow
def test_the_command_runs_stores_draws_and_the_script_reads_it(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "moving"
    assert cli.main(["study", "moving", "--envs", "1", "--speeds", "0.5", "--escorts", "1", "--methods", "se",
                     "--no-pursuers", "--config", str(config), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "| pursuers | v_obj | escorts | method | belief |" in text
    records = ResultStore(out / "results.jsonl").records()
    assert len(records) == 4 and all(r["status"] == "ok" for r in records)
    assert all(r["nees_final"] is None or r["nees_final"] > 0 for r in records)
    assert (out / "moving.png").stat().st_size > 10_000
    script = subprocess.run([sys.executable, str(ROOT / "paper_figs" / "moving.py"), str(out), "--out",
                             str(tmp_path / "m.png")], capture_output=True, text=True, cwd=ROOT)
    assert script.returncode == 0, script.stderr
    assert "v_obj 0.5 m/s, 1 escort(s)" in script.stdout and (tmp_path / "m.png").exists()


@pytest.mark.parametrize("toml, words", [
    ('[objects]\nmotion = "wobbly"\n', "error: objects.motion must be one of"),
    ('[objects]\nmotion = "cv"\nv_obj = -1\n', "error: objects.v_obj"),
    ('[objects]\npursuers = 2\nv_p = 0\n', "error: objects.v_p must be > 0"),
    ('[objects]\nmotion = "cv"\n[belief]\nnegative_information = true\n', "error: the motion-aware belief"),
])
def test_bad_motion_config_is_one_line_exit_2(tmp_path, capsys, toml, words):
    config = tmp_path / "bad.toml"
    config.write_text(toml)
    assert cli.main(["run", "--config", str(config), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(words) and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_bad_study_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["study", "moving", "--speeds", "-1", "--out", str(tmp_path / "s")])
    assert "speeds must be >= 0" in capsys.readouterr().err
    assert cli.main(["study", "moving", "--beliefs", "psychic", "--out", str(tmp_path / "s")]) == 2
    assert "--beliefs must be among cv, static" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()

"""The vehicles study, nested grid axes, stored runs of earlier versions, and ``rerun``."""

import json

import numpy as np
import pytest

from escortopt.params import Config, ConfigError
from escortopt.studies import vehicles
from escortopt.studies.cli import main
from escortopt.studies.rerun import compare
from escortopt.studies.store import ResultStore, current_key
from escortopt.studies.sweep import run_key, set_field

from . import sweep_helpers

TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 5.0\n')


def test_nested_grid_axes_set_a_robot_field_and_name_bad_ones():
    cfg = set_field(Config(), "robots.pa.model", "bicycle")
    assert cfg.robots.pa.model == "bicycle" and cfg.robots.ea.model == "unicycle"
    assert set_field(Config(), "robots.ea.speed", 3.0).robots.ea.speed == 3.0
    with pytest.raises(ConfigError, match=r"robots\.pa\.delta_max"):
        set_field(Config(), "robots.pa.delta_max", 9.0)
    with pytest.raises(ConfigError, match="no 'wheels'"):
        set_field(Config(), "robots.pa.wheels", 3)
    with pytest.raises(ConfigError, match=r"section\.table\.field"):
        set_field(Config(), "robots.pa.model.x", 1)


def _legacy(cfg: Config) -> dict:
    """A configuration as escortopt 0.1 stored it (before [robots] and [solvers])."""
    d = cfg.to_dict()
    robots = d.pop("robots")
    d.pop("solvers")
    d["dynamics"].update(pa_speed=robots["pa"]["speed"], ea_speed=robots["ea"]["speed"], u_max=robots["pa"]["u_max"])
    d["planner"].update(init_std=0.3, min_std=0.01)
    return d


def test_a_stored_run_of_an_earlier_version_keeps_its_place_under_the_new_key(tmp_path):
    cfg = Config(method="mi-ucb", escorts=3, seed=7)
    new_key = run_key(cfg.to_dict(), "cem", False)
    legacy = {**sweep_helpers.stored("0123456789abcdef"), "config": _legacy(cfg)}
    del legacy["keep_episode"]  # written before the field
    assert Config.from_dict(legacy["config"]) == cfg
    assert current_key(legacy) == new_key
    assert current_key({"key": new_key, "config": cfg.to_dict(), "solver": "cem"}) == new_key
    # a legacy record with its episode kept is a keep_episode run
    assert current_key({**legacy, "episode": {}}) == run_key(cfg.to_dict(), "cem", True)
    store = ResultStore(tmp_path / "results.jsonl")
    store.append(legacy)
    assert set(store.latest()) == {new_key}
    assert store.finished_keys() == {new_key}


def _record(pa, method, escorts, env, collided, reached=None, ttg=40.0, speed=(2.0, 2.0)):
    reached = (not collided) if reached is None else reached
    return {"status": "ok", "tags": {"robots.pa.model": pa, "method": method, "escorts": escorts, "env": env},
            "collided": collided, "reached": reached, "time_to_goal": ttg if reached else None,
            "plan_time_median_s": 0.002, "pa_speed_min": speed[0], "pa_speed_mean": speed[1]}


def test_summary_pairs_bicycle_against_unicycle_on_the_same_environments():
    recs = [_record("unicycle", "se", 1, e, collided=e < 3) for e in range(10)]
    recs += [_record("bicycle", "se", 1, e, collided=e in (0, 5), ttg=38.0, speed=(1.0, 1.9)) for e in range(10)]
    recs += [_record("unicycle", "blind", 0, e, collided=True) for e in range(10)]
    recs += [_record("bicycle", "blind", 0, e, collided=True) for e in range(10)]
    summary, pairs = vehicles.summarise(recs, escorts=(1, 2), methods=("blind", "se"))
    se = {r["pa_model"]: r for r in summary if r["method"] == "se" and r["escorts"] == 1}
    assert se["unicycle"]["failures"] == 3 and se["bicycle"]["failures"] == 2
    assert se["bicycle"]["slowed"] == 10 and se["unicycle"]["slowed"] == 0
    assert se["bicycle"]["time_to_goal_median"] == 38.0
    # blind runs once per environment and is put in every team size
    assert sum(r["method"] == "blind" for r in summary) == 4
    p = next(r for r in pairs if r["method"] == "se" and r["escorts"] == 1)
    assert (p["only_unicycle_failed"], p["only_bicycle_failed"], p["envs"]) == (2, 1, 10)
    assert p["both_reached"] == 6 and p["median_extra_time_s"] == -2.0
    assert "bicycle" in vehicles.format_tables(summary, pairs)


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_vehicles_study_runs_from_the_cli_and_resumes(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "vehicles"
    args = ["study", "vehicles", "--envs", "1", "--skip-open", "--config", str(config), "--out", str(out), "--quiet"]
    assert main(args) == 0
    recs = ResultStore(out / "results.jsonl").records()
    assert len(recs) == 14  # (blind + 2 methods x 3 team sizes) x 2 PA models
    assert {r["tags"]["robots.pa.model"] for r in recs} == {"unicycle", "bicycle"}
    assert {r["config"]["robots"]["pa"]["model"] for r in recs} == {"unicycle", "bicycle"}
    assert (out / "summary.csv").exists() and (out / "vehicles.png").read_bytes()[:4] == b"\x89PNG"
    assert main([*args, "--resume"]) == 0
    assert "14 already done" in capsys.readouterr().out
    assert len(ResultStore(out / "results.jsonl").records()) == 14


def test_rerun_finds_stored_runs_identical_and_a_changed_one_different(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY + "[robots.pa]\nmodel = \"bicycle\"\n")
    out = tmp_path / "fig3"
    assert main(["study", "fig3", "--envs", "1", "--escorts", "1", "--methods", "se", "--config", str(config),
                 "--out", str(out), "--quiet"]) == 0
    store = out / "results.jsonl"
    assert main(["rerun", str(store), "--sample", "1"]) == 0
    assert "1 of 1 re-run records identical" in capsys.readouterr().out
    rec = json.loads(store.read_text().splitlines()[0])
    assert compare(rec, rec) == []
    assert compare(rec, {**rec, "min_clearance": np.nextafter(rec["min_clearance"], 0)}) == ["min_clearance"]
    rec["min_clearance"] += 1e-12  # one stored number off: the re-run says so, exit 1
    store.write_text(json.dumps(rec) + "\n")
    assert main(["rerun", str(store), "--sample", "1"]) == 1
    assert "DIFFERS: min_clearance" in capsys.readouterr().out

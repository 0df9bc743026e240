"""``escortopt study collisions``: a store's collisions repeated bit for bit, the object hit
and its measurement record."""

import pytest

from escortopt import Config
from escortopt.params import Planner, Scenario, Sensor, Solvers, Task
from escortopt.solvers.cem_settings import Cem
from escortopt.studies import collisions
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore
from escortopt.studies.sweep import Study, run_one

BASE = Config(method="se", escorts=1, scenario=Scenario(objects=((30.0, 50.0), (60.0, 30.0)), prior_variance=40.0),
              planner=Planner(rounds=1, horizon=6),
              solvers=Solvers(cem=Cem(samples=30, elites=5, iterations=2)), task=Task(time_limit=20.0))


def _store(path, cfgs):
    store = ResultStore(path / "results.jsonl")
    for i, cfg in enumerate(cfgs):
        spec = Study(name="fig3", base=cfg, envs=1, base_seed=i, plain_seeds=True).runs()[0]
        record = run_one(spec.to_dict())
        del record["config"]["sensor"]["detection_probability"]  # written before the field existed
        store.append(record)
    return store


def test_collisions_are_repeated_checked_and_described(tmp_path, capsys):
    blind_spot = BASE.replace(sensor=Sensor(range=0.1))  # no escort can measure anything
    store = _store(tmp_path, [blind_spot.replace(seed=23), BASE.replace(scenario=Scenario(objects=((30.0, 90.0),)))])
    stored = store.records()
    assert [r["collided"] for r in stored] == [True, False]
    out = tmp_path / "out"
    assert main(["study", "collisions", "--of", str(tmp_path), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "1 of 1 repeated collisions gave every stored outcome field bit for bit" in text
    repeated = [r for r in ResultStore(out / "results.jsonl").records()]
    assert len(repeated) == 1 and repeated[0]["tags"]["of"] == stored[0]["key"] and "episode" in repeated[0]
    row = collisions.facts(repeated[0])
    assert row["object"] == 0 and not row["measured"] and row["measurements"] == 0
    assert row["prior_error_m"] == row["belief_error_m"] > 5  # never measured: the belief is the prior
    summary = collisions.summarise([row])
    assert summary[0]["collisions"] == summary[0]["never_measured"] == 1
    assert (out / "collisions.csv").exists() and "| se | 1 | 1 | 1 |" in text
    assert "With escorts: 1 of 1 collisions hit an object never measured" in text
    assert "against 7.4 m for a typical object" in collisions.escort_totals([row], 40.0)  # sqrt(40 x 2 ln 2)


def test_a_missing_store_is_a_clear_error_before_any_work(tmp_path, capsys):
    assert main(["study", "collisions", "--of", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "no store there" in capsys.readouterr().err


def test_where_filters_stored_runs_by_tag():
    from escortopt.params import ConfigError
    from escortopt.studies.collisions import where

    recs = [{"tags": {"variant": "both", "escorts": 1}}, {"tags": {"variant": "paper", "escorts": 1}},
            {"tags": {"variant": "both", "escorts": 2}}, {"tags": {}}]
    assert where(recs, ["variant=both", "escorts=1"]) == recs[:1]
    assert where(recs, []) == recs
    with pytest.raises(ConfigError, match="TAG=VALUE"):
        where(recs, ["variant"])
    # a name that is not a tag is a record field: the search study's Dec-CEM runs, not its fast team's
    runs = [{"tags": {"escorts": 1}, "solver": "cem"}, {"tags": {"escorts": 1, "team": "fast"}, "solver": "mppi"}]
    assert where(runs, ["escorts=1", "solver=cem"]) == runs[:1]
    # an empty value: the runs without the tag (the search study's Dec-CEM runs beside a lean
    # Dec-CEM team, whose solver is cem too)
    runs.append({"tags": {"escorts": 1, "team": "cem-100x4"}, "solver": "cem"})
    assert where(runs, ["solver=cem"]) == [runs[0], runs[2]]
    assert where(runs, ["team="]) == runs[:1]
    assert where(runs, ["team=cem-100x4"]) == runs[2:]


def test_in_a_moving_world_the_object_hit_is_the_one_where_it_then_was():
    """A moving world's collision is checked against each object's segment over the last
    step: the object hit is the one that moved into the PA's path, not the one nearest where
    the objects started, and the belief's errors are against where the object then was."""
    import numpy as np

    from escortopt.params import Objects

    cfg = Config(method="blind", escorts=0, objects=Objects(motion="cv"),
                 scenario=Scenario(objects=((20.0, 50.0), (60.0, 80.0))))
    pa_state = [[40.0, 50.0, 0.0]]
    record = {
        "config": cfg.to_dict(),
        "episode": {"pa_outcomes": ["collided"], "record": {
            "time": [0.0, 1.0], "states": [[[38.0, 50.0, 0.0]], pa_state], "controls": [[[0.0]], [[0.0]]],
            "true_objects": [[20.0, 50.0], [60.0, 80.0]],  # where they started: object 0 lies behind the PA
            "true_positions": [[[20.0, 50.0], [60.0, 80.0]], [[20.0, 50.0], [41.0, 52.0]]],
            "final_true_positions": [[20.0, 50.0], [41.0, 51.0]],  # object 1 has come across the PA's path
            "object_measurements": [[0, 0], [0, 1]],
            "belief_mean": [[[20.0, 50.0], [60.0, 80.0]], [[20.0, 50.0], [44.0, 56.0]]],
            "belief_var": [[25.0, 25.0], [25.0, 4.0]]}}}
    assert collisions.hit_object(record) == 1
    facts = collisions.object_facts(record, 1)
    assert facts["measured"] and facts["measurements"] == 1
    assert facts["prior_error_m"] == 0.0  # against where it started
    assert facts["belief_error_m"] == pytest.approx(np.hypot(3.0, 4.0))  # against where it was at the last step
    assert facts["belief_std_m"] == 2.0

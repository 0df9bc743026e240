"""``escortopt study pa-failures``: the classification of an IPOPT PA's collisions, on an
episode built to collide for a known reason, and the command on a tiny configuration."""

import json

import numpy as np

from escortopt import Config
from escortopt.params import Planner, Scenario, Sensor, Solvers, Task
from escortopt.solvers.cem_settings import Cem
from escortopt.studies import pa_failures
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore
from escortopt.studies.sweep import run_key, run_one

# an object on the PA's straight line and one far from it (listed first, so the index of
# the object hit matters), escorts that cannot sense anything (range 0.1 m) and a wide
# prior (std 6.3 m): the PA drives into the first on its prior belief
BLIND_SPOT = Config(method="se", escorts=2, seed=7,
                    scenario=Scenario(objects=((70.0, 15.0), (30.0, 50.0)), prior_variance=40.0),
                    sensor=Sensor(range=0.1), planner=Planner(rounds=1, horizon=6),
                    solvers=Solvers(cem=Cem(samples=30, elites=5, iterations=2)),
                    task=Task(time_limit=20.0))


def _record(cfg):
    d = cfg.to_dict()
    spec = {"key": run_key(d, pa_failures.SUBJECT, True), "study": pa_failures.NAME, "tags": {"env": 0, "cell": "x"},
            "config": d, "solver": pa_failures.SUBJECT, "keep_episode": True}
    record = run_one(spec)
    assert record["status"] == "ok" and record["collided"], record.get("error")
    return record


def test_a_collision_with_an_object_the_belief_put_elsewhere_is_other_and_surprised():
    record = _record(BLIND_SPOT)  # this seed's prior mean of the object hit is off by over 2 stds
    f = pa_failures.classify(record)
    assert f["object"] == 1 and f["collision_step"] == record["steps"] - 1
    assert not f["measured"] and not f["solver_failure"]
    prior = np.asarray(record["episode"]["record"]["belief_mean"][0][1])
    assert f["prior_error_m"] == f["belief_error_m"] == np.linalg.norm(prior - [30.0, 50.0])
    assert f["surprised"] and f["belief_error_m"] > pa_failures.SURPRISE * f["belief_std_m"]
    assert not f["symmetric"] and f["min_offset_scaled"] > 1.0
    assert not f["better_basin_any"] and abs(f["max_gain"]) < 1e-9  # IPOPT's plan is the best the search finds
    assert f["cause"] == "other"


def test_the_window_is_the_last_steps_and_each_cause_is_counted_in_its_order(monkeypatch):
    record = _record(BLIND_SPOT)
    last = record["steps"] - 1
    seen = []
    real = pa_failures.best_plan

    def spy(ctx, pa):
        seen.append(ctx.states[pa].copy())
        return real(ctx, pa)

    monkeypatch.setattr(pa_failures, "best_plan", spy)
    pa_failures.classify(record)
    states = record["episode"]["record"]["states"]
    expected = [np.asarray(states[k][0]) for k in range(last - pa_failures.WINDOW + 1, last + 1)]
    assert len(seen) == pa_failures.WINDOW and all(np.array_equal(a, b) for a, b in zip(seen, expected, strict=True))
    # a better plan that clears the object: the previous basin (a worse one would not count)
    clear = np.full((BLIND_SPOT.planner.horizon, 1), 0.6)  # a hard left turn, away from the line
    monkeypatch.setattr(pa_failures, "best_plan", lambda ctx, pa: (clear, 1e6))
    assert pa_failures.classify(record)["cause"] == "stayed in the previous basin"
    monkeypatch.setattr(pa_failures, "best_plan", lambda ctx, pa: (clear, -1e6))
    assert pa_failures.classify(record)["cause"] == "other"
    # a solver failure in the window comes first, one before it does not count
    failed = json.loads(json.dumps(record))
    failed["episode"]["record"]["plan_stats"][last - 1][0]["success"] = False
    f = pa_failures.classify(failed)
    assert f["solver_failure"] and f["cause"] == "solver failure"
    early = json.loads(json.dumps(record))
    early["episode"]["record"]["plan_stats"][last - pa_failures.WINDOW][0]["success"] = False
    assert not pa_failures.classify(early)["solver_failure"]


def test_a_plan_through_the_hit_objects_mean_is_a_symmetric_point():
    record = _record(BLIND_SPOT.replace(seed=0))  # this prior mean lies 0.04 m off the PA's line
    f = pa_failures.classify(record)
    assert f["symmetric"] and f["min_offset_scaled"] < pa_failures.SYMMETRIC_TOL
    assert not f["surprised"] and not f["measured"]
    assert f["cause"] == "symmetric point"


def test_the_command_runs_every_cell_and_writes_its_tables(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text('[planner]\nrounds = 1\nhorizon = 5\n[solvers.cem]\nsamples = 20\nelites = 4\niterations = 1\n'
                      '[task]\ntime_limit = 3.0\n')
    out = tmp_path / "paf"
    assert main(["study", "pa-failures", "--envs", "2", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    recs = ResultStore(out / "results.jsonl").records()
    assert {r["tags"]["cell"] for r in recs} == set(pa_failures.CELLS) and len(recs) == 2 * len(pa_failures.CELLS)
    kept = [r for r in recs if "episode" in r]
    assert {r["tags"]["cell"] for r in kept} == {pa_failures.SUBJECT}  # only the subject keeps its episodes
    restarts = next(r for r in recs if r["tags"]["cell"] == "pa=ipopt+restarts,ea=cem")
    assert restarts["config"]["solvers"]["ipopt"]["restarts"] == 8 and restarts["solver"] == pa_failures.SUBJECT
    text = capsys.readouterr().out
    assert "counted cause" in text and "McNemar" in text
    for name in ("summary.csv", "pairwise.csv", "causes.csv", "spreads.csv"):
        assert (out / name).exists(), name
    assert "spread broadcast after round 1" in text
    json.dumps(pa_failures.cause_counts([]))


def test_broadcast_spreads_are_what_each_pa_solver_sends():
    from escortopt.params import Planner

    rows = {r["pa_solver"]: r for r in pa_failures.broadcast_spreads(Config(planner=Planner(horizon=8)), envs=2)}
    assert set(rows) == set(pa_failures.SPREAD_SOLVERS)
    assert rows["ipopt"]["round_1"] == rows["ipopt"]["round_2"] == Config().planner.min_std  # the floor
    assert rows["mppi"]["round_1"] == Config().solvers.mppi.noise  # its noise, every round
    # a CEM's spread shrinks from round to round, below its initial std
    assert Config().planner.init_std > rows["cem"]["round_1"] > rows["cem"]["round_2"] > rows["ipopt"]["round_1"]

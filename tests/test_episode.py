"""Closed-loop episodes: one short episode per method, outcomes, records, determinism."""

import json
import math

import numpy as np
import pytest

from escortopt import environment, run_episode
from escortopt.params import METHODS, Config, Planner, Robot, Robots, Scenario, Solvers, Task
from escortopt.solvers import DecCEM
from escortopt.solvers.cem_settings import Cem

from .conftest import small_config


@pytest.mark.parametrize("method", METHODS)
def test_one_short_episode_per_method(method):
    escorts = 0 if method == "blind" else 1
    cfg = small_config(method, escorts)
    r = run_episode(cfg, DecCEM())
    assert r.outcome in ("reached", "collided", "timeout")
    n = len(r.times)
    assert n >= 1
    R = 1 + escorts
    assert np.asarray(r.poses).shape == (n, R, 3)
    assert np.asarray(r.controls).shape == (n, R, 1)  # each robot's (nu,) control, unicycle nu = 1
    controls = np.asarray(r.controls)[:, :, 0]
    assert np.abs(controls[:, 0]).max() <= cfg.robots.pa.u_max
    if escorts:
        assert np.abs(controls[:, 1:]).max() <= cfg.robots.ea.u_max
    assert np.asarray(r.belief_var).shape == (n, cfg.scenario.n_objects)
    # the belief only ever sharpens, and only escorts measure
    var = np.asarray(r.belief_var)
    assert (np.diff(var, axis=0) <= 1e-12).all()
    if method == "blind":
        assert sum(r.n_measurements) == 0 and r.information_gain == 0
    d = r.to_dict()
    json.dumps(d, allow_nan=False)  # strict JSON
    assert d["parameters"]["method"] == method


def test_pa_reaches_goal_with_no_objects():
    cfg = Config(method="blind", escorts=0, scenario=Scenario(n_objects=0),
                 planner=Planner(rounds=1, horizon=10), solvers=Solvers(cem=Cem(samples=60, elites=8, iterations=3)))
    r = run_episode(cfg, DecCEM())
    assert r.outcome == "reached"
    assert 38 <= r.time_to_goal <= 45  # 80 m at 2 m/s, less the 5 m goal radius
    assert r.to_dict()["min_clearance"] is None


def test_collision_is_detected_along_the_step_not_only_at_samples():
    # a 6 m step passing 1.5-1.95 m (however it turns) from an object that is more than
    # 3 m from both ends of the step: the samples alone would miss it
    cfg = Config(method="blind", escorts=0, scenario=Scenario(objects=((13.0, 51.5),), prior_variance=1e6),
                 robots=Robots(pa=Robot(speed=6.0)),
                 planner=Planner(rounds=1, horizon=3), solvers=Solvers(cem=Cem(samples=20, elites=4, iterations=1)),
                 task=Task(time_limit=3))
    r = run_episode(cfg, DecCEM())
    assert r.outcome == "collided"
    assert r.min_clearance < cfg.task.collision_radius
    assert len(r.times) == 1
    start, end = np.asarray(r.poses[0][0][:2]), np.asarray(r.final_poses[0][:2])
    assert min(np.linalg.norm(start - (13, 51.5)), np.linalg.norm(end - (13, 51.5))) > 3


def test_timeout_when_time_limit_is_short():
    r = run_episode(small_config("blind", 0, time_limit=5), DecCEM())
    assert r.outcome in ("timeout", "collided")
    assert len(r.times) <= 5


def test_same_seed_same_episode_and_seed_changes_it():
    a = run_episode(small_config("se", 2, seed=3), DecCEM()).to_dict()
    b = run_episode(small_config("se", 2, seed=3), DecCEM()).to_dict()
    c = run_episode(small_config("se", 2, seed=4), DecCEM()).to_dict()
    assert a["record"]["poses"] == b["record"]["poses"]
    assert a["record"]["poses"] != c["record"]["poses"]


def test_environment_does_not_depend_on_method_or_team():
    objs = [environment(small_config(m, 0 if m == "blind" else e, seed=5))[0]
            for m in METHODS for e in (1, 3)]
    for o in objs[1:]:
        np.testing.assert_array_equal(o, objs[0])


@pytest.mark.parametrize("escorts", [1, 3])
def test_any_number_of_escorts(escorts):
    r = run_episode(small_config("mi-ucb", escorts), DecCEM())
    assert np.asarray(r.poses).shape[1] == 1 + escorts
    assert sum(r.n_measurements) > 0


def test_several_principals():
    cfg = small_config("se", 2, scenario=Scenario(n_principals=2))
    r = run_episode(cfg, DecCEM())
    assert len(r.pa_outcomes) == 2
    p0 = np.asarray(r.poses)[0]
    assert p0[0, 1] != p0[1, 1]  # distinct starts
    assert np.asarray(r.poses).shape[1] == 4


def test_escorts_measure_and_information_is_gained():
    r = run_episode(small_config("se", 2, time_limit=12), DecCEM())
    assert r.information_gain > 0
    prior_var = r.config.scenario.prior_variance
    assert math.isclose(r.information_gain, float(np.log(prior_var / np.asarray(r.belief_var[-1])).sum()),
                        rel_tol=1e-9)


def test_every_objects_measurements_are_recorded_and_detection_thins_them():
    from escortopt.params import Sensor

    full = run_episode(small_config("se", 2, time_limit=12), DecCEM())
    counts = np.asarray(full.object_measurements)
    assert counts.shape == (len(full.times), len(full.objects))
    np.testing.assert_array_equal(counts.sum(1), full.n_measurements)
    # an object's variance falls exactly at the steps it is measured (no negative information)
    var = np.asarray(full.belief_var)
    prior = full.config.scenario.prior_variance
    measured = counts.cumsum(0) > 0
    np.testing.assert_array_equal(measured, var < prior)
    record = full.to_dict()["record"]["object_measurements"]
    assert record == counts.tolist()
    thinned = run_episode(small_config("se", 2, time_limit=12, sensor=Sensor(detection_probability=0.3)), DecCEM())
    assert 0 < sum(thinned.n_measurements) < sum(full.n_measurements)


def test_a_moving_record_holds_where_the_last_step_left_the_objects():
    # the step that decides the outcome runs from true_positions[-1] to final_true_positions:
    # the PA's clearance over that step, recomputed from the record, is the collision
    from escortopt.motion import moving_clearance
    from escortopt.params import Objects
    from escortopt.problem import Team
    from escortopt.simulation import step_path as _path

    for seed in range(20):
        cfg = small_config("blind", 0).replace(seed=seed, objects=Objects(motion="cv", v_obj=1.0))
        r = run_episode(cfg, DecCEM())
        if r.outcome == "collided":
            break
    assert r.outcome == "collided"
    rec = r.to_dict()["record"]
    json.dumps(rec, allow_nan=False)
    last, final = np.array(rec["true_positions"][-1]), np.array(rec["final_true_positions"])
    assert final.shape == last.shape == (cfg.scenario.n_objects, 2) and not np.array_equal(final, last)
    assert np.array(rec["final_true_velocity"]).shape == final.shape
    model = Team.from_config(cfg).models[0]
    state, u = np.array(rec["states"][-1][0]), np.array(rec["controls"][-1][0])
    d = moving_clearance(_path(model, state, u), last, final, cfg.dynamics.dt, cfg.task.collision_radius)
    assert d.min() < cfg.task.collision_radius
    static = run_episode(small_config("blind", 0), DecCEM()).to_dict()["record"]
    assert "final_true_positions" not in static

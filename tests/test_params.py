"""Parameter validation: every bad value is rejected before any work, naming the field."""

import math

import pytest

from escortopt.params import Config, ConfigError, Dynamics, Planner, Scenario, Sensor, Task, load_config


@pytest.mark.parametrize("build, field", [
    (lambda: Scenario(prior_variance=-1.0), "scenario.prior_variance"),
    (lambda: Scenario(prior_variance=0.0), "scenario.prior_variance"),
    (lambda: Scenario(start=(math.nan, 50.0)), "scenario.start[0]"),
    (lambda: Scenario(goal=(150.0, 50.0)), "scenario.goal"),
    (lambda: Scenario(objects=((10.0, 10.0), (120.0, 5.0))), "scenario.objects[1]"),
    (lambda: Scenario(objects=((10.0, math.inf),)), "scenario.objects[0][1]"),
    (lambda: Scenario(n_objects=-3), "scenario.n_objects"),
    (lambda: Scenario(object_region=(80.0, 20.0)), "scenario.object_region"),
    (lambda: Scenario(n_principals=0), "scenario.n_principals"),
    (lambda: Dynamics(dt=0.0), "dynamics.dt"),
    (lambda: Dynamics(u_max=-0.1), "dynamics.u_max"),
    (lambda: Dynamics(pa_speed=math.nan), "dynamics.pa_speed"),
    (lambda: Sensor(noise_std=-1.0), "sensor.noise_std"),
    (lambda: Sensor(range=0.0), "sensor.range"),
    (lambda: Task(p_obstacle=1.0), "task.p_obstacle"),
    (lambda: Task(collision_radius=-2.0), "task.collision_radius"),
    (lambda: Task(time_limit=0.0), "task.time_limit"),
    (lambda: Planner(horizon=0), "planner.horizon"),
    (lambda: Planner(horizon=2.5), "planner.horizon"),
    (lambda: Planner(samples=10, elites=20), "planner.elites"),
    (lambda: Planner(estimator="mc"), "planner.estimator"),
    (lambda: Planner(action="best"), "planner.action"),
    (lambda: Planner(warm_start="yes"), "planner.warm_start"),
    (lambda: Config(method="greedy"), "method"),
    (lambda: Config(method="se", escorts=0), "escorts"),
    (lambda: Config(method="blind", escorts=2), "escorts"),
    (lambda: Config(escorts=-1), "escorts"),
    (lambda: Config(seed=-5), "seed"),
])
def test_bad_values_name_the_field_and_range(build, field):
    with pytest.raises(ConfigError) as exc:
        build()
    msg = str(exc.value)
    assert msg.startswith(field), msg
    assert "must" in msg


def test_defaults_are_valid_and_round_trip_through_dict():
    cfg = Config()
    assert Config.from_dict(cfg.to_dict()) == cfg


def test_toml_overrides_any_field(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('method = "mi-ucb"\nescorts = 3\n[planner]\nsamples = 64\nelites = 8\n'
                    '[scenario]\nobjects = [[30.0, 40.0], [50.5, 60.0]]\n[sensor]\nrange = 12.5\n')
    cfg = load_config(path, seed=4)
    assert (cfg.method, cfg.escorts, cfg.seed) == ("mi-ucb", 3, 4)
    assert cfg.planner.samples == 64 and cfg.sensor.range == 12.5
    assert cfg.scenario.objects == ((30.0, 40.0), (50.5, 60.0)) and cfg.scenario.n_objects == 2


def test_unknown_keys_and_bad_files_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nsamplez = 3\n")
    with pytest.raises(ConfigError, match="planner.samplez"):
        load_config(bad)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[planner\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)


def test_blind_defaults_to_no_escorts():
    assert load_config(method="blind").escorts == 0


def test_printed_toml_documents_every_field_and_loads_back(tmp_path):
    from escortopt.params import Planner, Scenario, field_docs, to_toml

    cfg = Config(method="mi-ucb", escorts=3, seed=9, scenario=Scenario(objects=((30.0, 40.0),)),
                 planner=Planner(samples=64, elites=8, warm_start=True))
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg))
    assert load_config(path) == cfg
    for cls in (Config, Scenario, Dynamics, Sensor, Task, Planner):
        docs = field_docs(cls)
        assert all(docs.get(f) for f in cls.__dataclass_fields__), cls

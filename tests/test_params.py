"""Parameter validation: every bad value is rejected before any work, naming the field."""

import dataclasses
import math
import tomllib

import casadi as ca
import pytest

from escortopt.params import (
    Config,
    ConfigError,
    Dynamics,
    Planner,
    Robot,
    Robots,
    Scenario,
    Sensor,
    Solvers,
    Task,
    load_config,
    to_toml,
)
from escortopt.solvers.cem_settings import Cem
from escortopt.solvers.ipopt_settings import Ipopt
from escortopt.solvers.sampler_settings import CmaEs
from escortopt.solvers.scp_settings import Scp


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
    (lambda: Robots(pa=Robot(u_max=-0.1)), "robots.pa.u_max"),
    (lambda: Robots(pa=Robot(speed=math.nan)), "robots.pa.speed"),
    (lambda: Robots(ea=Robot(speed=4.0, u_max=0.0)), "robots.ea.u_max"),
    (lambda: Config(robots=Robots(ea=Robot(speed=-4.0))), "robots.ea.speed"),
    (lambda: Robots(pa=Robot(model="bicycle", delta_max=0.0)), "robots.pa.delta_max"),
    (lambda: Robots(pa=Robot(model="bicycle", delta_max=-0.2)), "robots.pa.delta_max"),
    (lambda: Robots(pa=Robot(model="bicycle", delta_max=1.6)), "robots.pa.delta_max"),
    (lambda: Robots(pa=Robot(model="bicycle", v_max=2.0, v_start=2.5)), "robots.pa.v_start"),
    (lambda: Robots(ea=Robot(model="bicycle", v_max=4.0, v_start=4.0 + 1e-9)), "robots.ea.v_start"),
    (lambda: Robots(ea=Robot(model="bicycle", a_min=0.0)), "robots.ea.a_min"),
    (lambda: Robots(ea=Robot(model="bicycle", a_min=0.5)), "robots.ea.a_min"),
    (lambda: Robots(pa=Robot(model="car")), "robots.pa.model"),
    (lambda: Robots(ea=Robot(model="Bicycle")), "robots.ea.model"),
    (lambda: Robots(pa=Robot(model="casadi")), "robots.pa.step_file"),
    (lambda: Robots(pa=Robot(model="casadi", step_file="")), "robots.pa.step_file"),
    (lambda: Config.from_dict({"robots": {"pa": {"model": "bicycle", "delta_max": 1.5000001}}}), "robots.pa.delta_max"),
    (lambda: Config.from_dict({"robots": {"ea": {"model": "bicycle", "v_start": 5.0}}}), "robots.ea.v_start"),
    (lambda: Sensor(noise_std=-1.0), "sensor.noise_std"),
    (lambda: Sensor(range=0.0), "sensor.range"),
    (lambda: Task(p_obstacle=1.0), "task.p_obstacle"),
    (lambda: Task(collision_radius=-2.0), "task.collision_radius"),
    (lambda: Task(time_limit=0.0), "task.time_limit"),
    (lambda: Planner(horizon=0), "planner.horizon"),
    (lambda: Planner(horizon=2.5), "planner.horizon"),
    (lambda: Cem(samples=10, elites=20), "solvers.cem.elites"),
    (lambda: Planner(estimator="mc"), "planner.estimator"),
    (lambda: Cem(action="best"), "solvers.cem.action"),
    (lambda: Cem(warm_start="yes"), "solvers.cem.warm_start"),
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
    assert cfg.solvers.cem.samples == 64 and cfg.sensor.range == 12.5
    assert cfg.scenario.objects == ((30.0, 40.0), (50.5, 60.0)) and cfg.scenario.n_objects == 2


def test_unknown_keys_and_bad_files_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nsamplez = 3\n")
    with pytest.raises(ConfigError, match=r"planner\.samplez"):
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
                 planner=Planner(), solvers=Solvers(cem=Cem(samples=64, elites=8, warm_start=True)))
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg))
    assert load_config(path) == cfg
    for cls in (Config, Scenario, Dynamics, Sensor, Task, Planner):
        docs = field_docs(cls)
        assert all(docs.get(f.name) for f in dataclasses.fields(cls)), cls


def _casadi_step_file(path):
    """A real step function file: a unicycle with a speed state (x, y, heading, v), controls
    (acceleration, turn rate)."""
    x, u, dt = ca.SX.sym("state", 4), ca.SX.sym("control", 2), ca.SX.sym("dt")
    nxt = ca.vertcat(x[0] + dt * x[3] * ca.cos(x[2]), x[1] + dt * x[3] * ca.sin(x[2]), x[2] + dt * u[1],
                     x[3] + dt * u[0])
    ca.Function("speed_unicycle", [x, u, dt], [nxt]).save(str(path))
    return str(path)


def test_casadi_robot_parameters_are_checked_naming_the_field(tmp_path):
    missing = str(tmp_path / "missing.casadi")
    with pytest.raises(ConfigError) as exc:
        Robots(pa=Robot(model="casadi", step_file=missing, control_lower=(-1.0, -0.5), control_upper=(1.0, 0.5)))
    msg = str(exc.value)
    assert msg.startswith("robots.pa.step_file") and missing in msg, msg
    with pytest.raises(ConfigError, match=r"^robots\.ea\.step_file .* is not a file"):
        Config.from_dict({"robots": {"ea": {"model": "casadi", "step_file": str(tmp_path),  # a directory
                                            "control_lower": [-1.0, -0.5], "control_upper": [1.0, 0.5]}}})
    import os

    os.mkfifo(tmp_path / "fifo")  # CasADi's load would block on it
    for never_ends, kind in ((tmp_path / "fifo", "a FIFO"), ("/dev/zero", "a character device")):
        with pytest.raises(ConfigError, match=rf"^robots\.pa\.step_file .* is not a file \({kind}\)$"):
            Robots(pa=Robot(model="casadi", step_file=str(never_ends), control_lower=(-1.0,), control_upper=(1.0,)))
    step = _casadi_step_file(tmp_path / "step.casadi")
    ok = dict(model="casadi", step_file=step, start_extra=(1.0,))
    assert Robots(pa=Robot(**ok, control_lower=(-1.0, -0.5), control_upper=(1.0, 0.5))).pa.step_file == step
    for lower, upper, field in [((-1.0, 0.5), (1.0, 0.5), "robots.pa.control_lower[1]"),  # equal
                                ((2.0, -0.5), (1.0, 0.5), "robots.pa.control_lower[0]"),  # above
                                ((-1.0,), (1.0, 0.5), "robots.pa.control_lower"),  # lengths differ
                                (None, (1.0, 0.5), "robots.pa.control_lower")]:
        with pytest.raises(ConfigError) as exc:
            Robots(pa=Robot(**ok, control_lower=lower, control_upper=upper))
        msg = str(exc.value)
        assert msg.startswith(field) and "must" in msg, (lower, upper, msg)
    with pytest.raises(ConfigError, match=r"^robots\.ea\.control_lower\[0\] must be below control_upper\[0\]"):
        Config.from_dict({"robots": {"ea": {**ok, "control_lower": [1.0, -0.5], "control_upper": [1.0, 0.5]}}})


LEGACY = {"dynamics": {"pa_speed": 2.0, "ea_speed": 4.0, "dt": 1.0, "u_max": 0.6},
          "planner": {"init_std": 0.3, "min_std": 0.01}}
"""A configuration as written before [robots] existed: the unicycles' speeds and turn-rate
bound in [dynamics], the samplers' standard deviations in rad/s."""


def test_a_legacy_config_is_the_new_default():
    assert Config.from_dict(LEGACY) == Config()
    assert Config.from_dict({"dynamics": {"pa_speed": 2.0, "ea_speed": 4.0, "u_max": 0.6}}) == Config()
    # the stds stay the same in rad/s: 0.3 rad/s of +-0.3 rad/s is the whole half-range
    cfg = Config.from_dict({**LEGACY, "dynamics": {**LEGACY["dynamics"], "u_max": 0.3, "ea_speed": 5.0}})
    assert (cfg.robots.pa.u_max, cfg.robots.ea.u_max, cfg.robots.ea.speed) == (0.3, 0.3, 5.0)
    assert cfg.planner.init_std == pytest.approx(1.0) and cfg.planner.min_std == pytest.approx(0.01 / 0.3)
    assert cfg.robots.pa.model == cfg.robots.ea.model == "unicycle"


def test_a_legacy_toml_file_loads_as_the_new_default(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text("[dynamics]\npa_speed = 2.0\nea_speed = 4.0\ndt = 1.0\nu_max = 0.6\n"
                    "[planner]\ninit_std = 0.3\nmin_std = 0.01\n")
    assert load_config(path) == Config()


@pytest.mark.parametrize("data, fields", [
    ({"dynamics": {"u_max": None}}, ("dynamics.u_max", "robots.pa.u_max")),
    ({"dynamics": {"u_max": 0.0}}, ("dynamics.u_max", "robots.pa.u_max")),
    ({"dynamics": {"u_max": [0.6]}}, ("dynamics.u_max", "robots.pa.u_max")),
    ({"dynamics": {"u_max": True}}, ("dynamics.u_max", "robots.pa.u_max")),
    ({"dynamics": {"pa_speed": None}}, ("dynamics.pa_speed", "robots.pa.speed")),
    ({"dynamics": {"ea_speed": -1.0}}, ("dynamics.ea_speed", "robots.ea.speed")),
    ({"dynamics": {"u_max": 0.6}, "planner": {"init_std": None}}, ("planner.init_std",)),
    ({"dynamics": {"u_max": 0.6}, "planner": {"min_std": "0.01"}}, ("planner.min_std",)),
    ({"dynamics": {"pa_speed": 2.0}, "planner": 5}, ("planner",)),
    ({"dynamics": {"pa_speed": 2.0}, "robots": 5}, ("robots",)),
    ({"dynamics": {"pa_speed": 2.0}, "robots": {"pa": 5}}, ("robots.pa",)),
], ids=["u_max-None", "u_max-0", "u_max-list", "u_max-bool", "pa_speed-None", "ea_speed-negative",
        "init_std-None", "min_std-str", "planner-int", "robots-int", "robots.pa-int"])
def test_bad_values_in_a_legacy_config_name_the_field(data, fields):
    """As for a new configuration: a ConfigError naming the field, never another exception,
    never silently accepted."""
    with pytest.raises(ConfigError) as exc:
        Config.from_dict(data)
    msg = str(exc.value)
    assert msg.split(" ", 1)[0] in fields and "must" in msg, msg


def test_toml_with_a_bicycle_principal_loads(tmp_path):
    from escortopt.problem import Team
    from escortopt.robots import Bicycle, Unicycle

    path = tmp_path / "bike.toml"
    path.write_text('[robots.pa]\nmodel = "bicycle"\n')
    cfg = load_config(path)
    assert cfg.robots.pa == Robot(model="bicycle")
    assert cfg.robots.ea == Robots().ea and cfg.robots.ea.model == "unicycle"
    assert cfg == Config(robots=Robots(pa=Robot(model="bicycle")))
    team = Team.from_config(cfg)
    assert isinstance(team.models[0], Bicycle) and all(isinstance(m, Unicycle) for m in team.models[1:])
    assert team.starts[0].shape == (4,) and team.starts[0][3] == cfg.robots.pa.v_start
    path.write_text('[robots.pa]\nmodel = "bicycle"\ndelta_max = 0.4\nv_max = 3.0\nv_start = 0.0\n'
                    '[robots.ea]\nmodel = "bicycle"\na_min = -5.0\n')
    cfg = load_config(path)
    assert (cfg.robots.pa.delta_max, cfg.robots.pa.v_max, cfg.robots.pa.v_start) == (0.4, 3.0, 0.0)
    # a table overrides the role's own defaults: the escorts' top speed stays 4
    assert (cfg.robots.ea.model, cfg.robots.ea.a_min, cfg.robots.ea.v_max, cfg.robots.ea.v_start) == \
        ("bicycle", -5.0, 4.0, 4.0)


def _round_trip(text: str) -> Config:
    return Config.from_dict(tomllib.loads(text))


def test_printed_config_round_trips_through_tomllib(tmp_path, capsys):
    from escortopt.params import field_docs, to_toml
    from escortopt.studies.cli import main

    assert main(["config"]) == 0
    text = capsys.readouterr().out
    for table in ("[dynamics]", "[robots.pa]", "[robots.ea]", "[solvers.ipopt]", "[solvers.scp]",
                  "[solvers.cma_es]"):
        assert f"\n{table}\n" in text, table
    assert _round_trip(text) == Config()
    assert text.strip() == to_toml().strip()
    # every table and field, changed from its default, comes back
    step = _casadi_step_file(tmp_path / "step.casadi")
    cfg = Config(method="si", escorts=3, seed=11, dynamics=Dynamics(dt=0.5),
                 robots=Robots(pa=Robot(model="bicycle", l_f=0.7, l_r=0.9, delta_max=0.4, a_min=-2.5, a_max=1.5,
                                        v_max=2.5, v_start=1.25),
                               ea=Robot(model="casadi", speed=3.5, u_max=0.7, step_file=step,
                                        control_lower=(-2.0, -0.8), control_upper=(1.0, 0.8), start_extra=(3.0,),
                                        max_speed=4.5, speed_index=3, state_lower=(-1e9, -1e9, -1e9, 0.0),
                                        state_upper=(1e9, 1e9, 1e9, 4.5), substeps=12)),
                 planner=Planner(init_std=0.4, min_std=0.02),
                 solvers=Solvers(cem=Cem(samples=64, elites=8),
                                 ipopt=Ipopt(max_iter=7, centralised_max_iter=9, tol=1e-6, sharpness=3.0,
                                             warm_start=True),
                                 scp=Scp(max_iter=9, sharpness=1.5, model="first", mu=1e-4, rho_init=0.25,
                                         rho_min=1e-4, rho_max=1.5, step_tol=1e-5, pred_tol=1e-8, qp_solver="OSQP"),
                                 cma_es=CmaEs(budget=500, popsize=12, tolfun=1e-8)))
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg))
    assert main(["config", "--config", str(path)]) == 0
    text = capsys.readouterr().out
    assert _round_trip(text) == cfg
    assert _round_trip(text).robots.ea.step_file == step and _round_trip(text).solvers.scp.qp_solver == "OSQP"
    for cls in (Robots, Robot, Ipopt, Scp, CmaEs):
        docs = field_docs(cls)
        assert all(docs.get(f.name) for f in dataclasses.fields(cls)), cls
    assert dataclasses.asdict(cfg) == dataclasses.asdict(_round_trip(text))


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5])
def test_detection_probability_is_checked_with_its_range(bad):
    from escortopt.params import ConfigError, Sensor

    with pytest.raises(ConfigError, match=r"sensor\.detection_probability"):
        Sensor(detection_probability=bad)


@pytest.mark.parametrize(("field", "bad"), [("restarts", -1), ("restarts", 1.5), ("broadcast_std", -0.1)])
def test_ipopt_analysis_options_are_checked_with_their_ranges(field, bad):
    from escortopt.params import ConfigError
    from escortopt.solvers.ipopt_settings import Ipopt

    with pytest.raises(ConfigError, match=rf"solvers\.ipopt\.{field}"):
        Ipopt(**{field: bad})


def test_icem_broadcast_floor_is_checked():
    from escortopt.params import ConfigError
    from escortopt.solvers.sampler_settings import Icem

    with pytest.raises(ConfigError, match=r"solvers\.icem\.broadcast_std"):
        Icem(broadcast_std=-0.5)


@pytest.mark.parametrize("field", ["max_iter", "centralised_max_iter"])
def test_ipopt_iteration_limits_are_at_least_one(field):
    """0 iterations is no solve at all: every step a failure that returns the start point."""
    with pytest.raises(ConfigError, match=rf"^solvers\.ipopt\.{field} must be an integer in \[1, 100000\], got 0$"):
        Ipopt(**{field: 0})
    with pytest.raises(ConfigError, match=rf"^solvers\.ipopt\.{field} must"):
        Config.from_dict({"solvers": {"ipopt": {field: 0}}})
    assert getattr(Ipopt(**{field: 1}), field) == 1


def test_the_team_spreads_are_the_planners_and_keyed_where_they_were():
    """init_std and min_std are [planner] fields; a config that has them in [solvers.cem]
    (where they were) still reads, and a run's plain data, which its key hashes, keeps them
    there."""
    cfg = Config.from_dict({"solvers": {"cem": {"init_std": 0.4, "min_std": 0.02, "samples": 50}}})
    assert (cfg.planner.init_std, cfg.planner.min_std, cfg.solvers.cem.samples) == (0.4, 0.02, 50)
    data = cfg.to_dict()
    assert "init_std" not in data["planner"] and data["solvers"]["cem"]["init_std"] == 0.4
    assert Config.from_dict(data) == cfg
    with pytest.raises(ConfigError, match=r"solvers\.cem\.min_std moved to planner, which sets it too"):
        Config.from_dict({"planner": {"min_std": 0.1}, "solvers": {"cem": {"min_std": 0.2}}})
    with pytest.raises(ConfigError, match=r"^planner\.init_std must be in \(0, 1e\+06\], got -1"):
        Config.from_dict({"solvers": {"cem": {"init_std": -1}}})


def test_cem_settings_in_planner_are_read_as_solvers_cem(tmp_path):
    """Before [solvers.cem] existed, Dec-CEM's settings were in [planner]: such a config (a
    user's file, every stored record) still reads, each field moved unchanged."""
    old = {"planner": {"samples": 64, "elites": 8, "iterations": 3, "init_std": 0.4, "min_std": 0.02,
                       "warm_start": True, "action": "sample", "horizon": 12, "rounds": 1}}
    new = {"planner": {"horizon": 12, "rounds": 1},
           "solvers": {"cem": {"samples": 64, "elites": 8, "iterations": 3, "init_std": 0.4, "min_std": 0.02,
                               "warm_start": True, "action": "sample"}}}
    assert Config.from_dict(old) == Config.from_dict(new)
    assert Config.from_dict(old).to_dict() == Config.from_dict(new).to_dict()
    assert "samples" not in Config().to_dict()["planner"] and Config().to_dict()["solvers"]["cem"]["samples"] == 200
    # a bad value is named where it lives now; the same field in both places is refused
    with pytest.raises(ConfigError, match=r"^solvers\.cem\.elites must"):
        Config.from_dict({"planner": {"samples": 10, "elites": 20}})
    with pytest.raises(ConfigError, match=r"planner\.samples moved to solvers\.cem"):
        Config.from_dict({"planner": {"samples": 10}, "solvers": {"cem": {"samples": 20}}})
    path = tmp_path / "old.toml"
    path.write_text("[planner]\nsamples = 64\nelites = 8\n[solvers.ipopt]\nmax_iter = 7\n")
    cfg = load_config(path)
    assert (cfg.solvers.cem.samples, cfg.solvers.cem.elites, cfg.solvers.ipopt.max_iter) == (64, 8, 7)


def test_a_stored_record_of_before_the_split_reads_and_keeps_its_key():
    """A committed Fig. 4 record (written with Dec-CEM's settings in [planner]) reads as the
    same run and gets the key a new spec of it has."""
    import json
    from pathlib import Path

    from escortopt.studies.store import current_key

    line = (Path(__file__).resolve().parents[1] / "paper_figs/results/fig4/results.jsonl").open().readline()
    record = json.loads(line)
    assert "samples" in record["config"]["planner"]
    cfg = Config.from_dict(record["config"])
    assert cfg.solvers.cem.samples == record["config"]["planner"]["samples"]
    assert cfg.planner.horizon == record["config"]["planner"]["horizon"]
    from escortopt.studies.sweep import run_key

    assert current_key(record) == run_key(cfg.to_dict(), record["solver"], "episode" in record)


# ------------------------------------------------------------------ a user's CasADi robot, read with the config


def _save(fn, path):
    fn.save(str(path))
    return str(path)


def _bad_step_functions():
    """name -> (CasADi Function, the Robot fields besides it, the field the message names)."""
    x, u, dt, p = ca.SX.sym("state", 4), ca.SX.sym("control", 2), ca.SX.sym("dt"), ca.SX.sym("p", 1)
    x3, xr = ca.SX.sym("state", 3), ca.SX.sym("state", 1, 4)
    ok = dict(control_lower=[-1.0, -0.5], control_upper=[1.0, 0.5], start_extra=[1.0])
    return {
        "3 to 2 states": (ca.Function("f", [x3, u, dt], [x3[:2]]), dict(ok, start_extra=[]), "robots.pa.step_file"),
        "two outputs": (ca.Function("f", [x, u, dt], [x, x]), ok, "robots.pa.step_file"),
        "five inputs": (ca.Function("f", [x, u, dt, p, ca.SX.sym("q")], [x]), ok, "robots.pa.step_file"),
        "two inputs": (ca.Function("f", [x, u], [x]), ok, "robots.pa.step_file"),
        "a matrix control": (ca.Function("f", [x, ca.SX.sym("control", 2, 2), dt], [x]), ok, "robots.pa.step_file"),
        "a vector dt": (ca.Function("f", [x, u, ca.SX.sym("dt", 2)], [x]), ok, "robots.pa.step_file"),
        "a row state": (ca.Function("f", [xr, u, dt], [xr]), ok, "robots.pa.step_file"),
        "too few parameters": (ca.Function("f", [x, u, dt, p], [x * p]), ok, "robots.pa.parameters"),
        "too many parameters": (ca.Function("f", [x, u, dt], [x]), dict(ok, parameters=[1.0]), "robots.pa.parameters"),
        "bounds of another control count": (ca.Function("f", [x, ca.SX.sym("control", 3), dt], [x]), ok,
                                            "robots.pa.control_lower"),
        "start_extra of another state": (ca.Function("f", [x, u, dt], [x]), dict(ok, start_extra=[1.0, 2.0]),
                                         "robots.pa.start_extra"),
        "speed_index beyond the state": (ca.Function("f", [x, u, dt], [x]), dict(ok, speed_index=4),
                                         "robots.pa.speed_index"),
        "state_lower of another length": (ca.Function("f", [x, u, dt], [x]), dict(ok, state_lower=[0.0, 0.0]),
                                          "robots.pa.state_lower"),
        "state_upper of another length": (ca.Function("f", [x, u, dt], [x]), dict(ok, state_upper=[9.0] * 5),
                                          "robots.pa.state_upper"),
        "state_lower above state_upper": (ca.Function("f", [x, u, dt], [x]),
                                          dict(ok, state_lower=[-9.0, -9.0, -9.0, 3.0],
                                               state_upper=[9.0, 9.0, 9.0, 2.0]), "robots.pa.state_lower[3]"),
    }


BAD_STEPS = ("3 to 2 states", "two outputs", "five inputs", "two inputs", "a matrix control", "a vector dt",
             "a row state", "too few parameters", "too many parameters", "bounds of another control count",
             "start_extra of another state", "speed_index beyond the state", "state_lower of another length",
             "state_upper of another length", "state_lower above state_upper")


@pytest.mark.parametrize("case", BAD_STEPS)
def test_a_casadi_robot_is_checked_against_its_step_function_when_read(case, tmp_path):
    """A step function of the wrong signature, or fields that do not fit it, are refused when
    the config is read, naming the field (not a traceback from the episode)."""
    fn, fields, name = _bad_step_functions()[case]
    data = {"robots": {"pa": {"model": "casadi", "step_file": _save(fn, tmp_path / "f.casadi"), **fields}}}
    with pytest.raises(ConfigError) as exc:
        Config.from_dict(data)
    msg = str(exc.value)
    assert msg.startswith(name + " ") and "must" in msg and "\n" not in msg, msg


@pytest.mark.parametrize("content", [b"", b"hello, not a function\n", bytes(range(256)) * 4])
def test_a_robot_file_that_is_not_a_casadi_function_is_refused_when_read(content, tmp_path):
    path = tmp_path / "robot.casadi"
    path.write_bytes(content)
    with pytest.raises(ConfigError) as exc:
        Robots(pa=Robot(model="casadi", step_file=str(path), control_lower=(-1.0,), control_upper=(1.0,)))
    msg = str(exc.value)
    assert msg.startswith("robots.pa.step_file ") and str(path) in msg and "\n" not in msg, msg
    assert "casadi.Function.save" in msg


def test_a_bad_casadi_robot_is_a_one_line_error_from_the_command_line(tmp_path, capsys):
    from escortopt.studies.cli import main

    x3, u, dt = ca.SX.sym("state", 3), ca.SX.sym("control", 1), ca.SX.sym("dt")
    step = _save(ca.Function("f", [x3, u, dt], [x3[:2]]), tmp_path / "f.casadi")
    config = tmp_path / "c.toml"
    config.write_text(f'[robots.pa]\nmodel = "casadi"\nstep_file = "{step}"\ncontrol_lower = [-1.0]\n'
                      f'control_upper = [1.0]\n')
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: robots.pa.step_file ") and err.count("\n") == 1, err
    assert not (tmp_path / "out" / "episode.json").exists()
    config.write_text(f'[robots.pa]\nmodel = "casadi"\nstep_file = "{_casadi_step_file(tmp_path / "g.casadi")}"\n'
                      f'control_lower = [-1.0, -0.5]\ncontrol_upper = [1.0, 0.5]\nstart_extra = [1.0]\n'
                      f'speed_index = 7\n')
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: robots.pa.speed_index must be an integer in [0, 3], got 7") and \
        err.count("\n") == 1, err


def test_a_good_casadi_robot_with_parameters_and_bounds_reads(tmp_path):
    x, u, dt, p = ca.SX.sym("state", 4), ca.SX.sym("control", 2), ca.SX.sym("dt"), ca.SX.sym("p", 2)
    step = _save(ca.Function("f", [x, u, dt, p], [x + dt * p[0]]), tmp_path / "f.casadi")
    cfg = Config.from_dict({"robots": {"pa": {
        "model": "casadi", "step_file": step, "control_lower": [-1.0, -0.5], "control_upper": [1.0, 0.5],
        "parameters": [1.0, 2.0], "start_extra": [0.0], "speed_index": 3,
        "state_lower": [-1e9, -1e9, -1e9, 0.0], "state_upper": [1e9, 1e9, 1e9, 0.0]}}})  # equal bounds: a fixed state
    assert cfg.robots.pa.parameters == (1.0, 2.0)


# ------------------------------------------------------------------ the run key of a CasADi robot: its file's content


def test_the_run_key_follows_the_robot_files_content_not_its_path(tmp_path):
    from escortopt.studies.keys import current_key, run_key

    x, u, dt = ca.SX.sym("state", 3), ca.SX.sym("control", 1), ca.SX.sym("dt")
    path = tmp_path / "robot.casadi"
    robot = {"model": "casadi", "step_file": str(path), "control_lower": [-1.0], "control_upper": [1.0]}
    _save(ca.Function("f", [x, u, dt], [x + dt * ca.vertcat(ca.cos(x[2]), ca.sin(x[2]), u)]), path)
    config = Config.from_dict({"robots": {"pa": robot}}).to_dict()
    key = run_key(config, "cem", False)
    assert run_key(config, "cem", False) == key
    record = {"key": key, "config": config, "solver": "cem", "keep_episode": False}
    assert current_key(record) == key
    _save(ca.Function("f", [x, u, dt], [x + 2 * dt * ca.vertcat(ca.cos(x[2]), ca.sin(x[2]), u)]), path)  # edited
    assert run_key(config, "cem", False) != key and current_key(record) != key
    # the same content under another path is the same robot (only the path differs in the config)
    copy = tmp_path / "copy.casadi"
    copy.write_bytes(path.read_bytes())
    moved = Config.from_dict({"robots": {"pa": {**robot, "step_file": str(copy)}}}).to_dict()
    moved_same_path = {**moved, "robots": {**moved["robots"], "pa": {**moved["robots"]["pa"],
                                                                     "step_file": str(path)}}}
    assert run_key(moved, "cem", False) != run_key(config, "cem", False)  # the path is part of the config
    assert run_key(moved_same_path, "cem", False) == run_key(config, "cem", False)


def test_a_committed_record_without_a_robot_file_keeps_its_key():
    """The stored studies' keys are unchanged: a config without a CasADi robot file hashes as it did."""
    import json
    from pathlib import Path

    from escortopt.studies.keys import current_key

    line = (Path(__file__).resolve().parents[1] / "paper_figs/results/fig3/results.jsonl").open().readline()
    record = json.loads(line)
    assert current_key(record) == "c8cb6437a64dfed8"


# ------------------------------------------------------------------ one-offs


@pytest.mark.parametrize("q", [5e-324, 1e-300, 1e-13])
def test_a_tiny_positive_q_is_refused_with_its_range(q, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(f'[objects]\nmotion = "cv"\nq = {q!r}\n')
    with pytest.raises(ConfigError, match=r"^objects\.q must be 0 or in \[1e-12, 100\]"):
        load_config(path)
    from escortopt.params import Objects

    assert Objects(q=0.0).q == 0.0 and Objects(q=1e-12).q == 1e-12


def test_a_deeply_nested_toml_file_is_a_one_line_error(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("a = " + "[" * 10_000 + "]" * 10_000 + "\n")
    with pytest.raises(ConfigError, match=r"^config file .*deep\.toml' is not valid TOML: nested too deeply"):
        load_config(path)
    path.write_text("seed = " + "[" * 200 + "]" * 200 + "\n")  # parses, and the value is shown briefly
    with pytest.raises(ConfigError, match=r"^seed must be an integer") as exc:
        load_config(path)
    assert len(str(exc.value)) < 200


@pytest.mark.parametrize("name, value", [("detection_screen", 40), ("others", '"mean"'), ("others", '"samples"')])
def test_a_config_file_naming_a_retired_cem_setting_is_refused_with_its_tag(tmp_path, name, value):
    path = tmp_path / "c.toml"
    path.write_text(f"[solvers.cem]\n{name} = {value}\n")
    with pytest.raises(ConfigError, match=rf"^solvers\.cem\.{name} is retired \(it made the escorts less safe than "
                                          r"the paper's planner\): re-run it at git tag experiments/escort-screens$"):
        load_config(path)


def test_the_retired_cem_settings_keep_their_one_value_in_the_plain_data_form():
    data = Config().to_dict()
    assert {k: data["solvers"]["cem"][k] for k in ("others", "detection_screen")} == {"others": "samples",
                                                                                       "detection_screen": None}
    assert Config.from_dict(data) == Config()  # a stored config holding them reads as the run it was
    for name, value in (("detection_screen", 20), ("others", "mean")):
        with pytest.raises(ConfigError, match=rf"^solvers\.cem\.{name} is retired .* experiments/escort-screens$"):
            Config.from_dict({"solvers": {"cem": {name: value}}})
    toml = to_toml()
    assert "others = " not in toml and "detection_screen" not in toml


def test_lists_in_messages_are_shown_as_toml_lists(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[scenario]\nobject_region = [80.0, 20.0]\n")
    with pytest.raises(ConfigError, match=r"got \[80\.0, 20\.0\]$"):
        load_config(path)
    path.write_text("[scenario]\nstart = [1.0]\n")
    with pytest.raises(ConfigError, match=r"^scenario\.start must be a list of 2 numbers, got \[1\.0\]$"):
        load_config(path)
    path.write_text("seed = true\n")
    with pytest.raises(ConfigError, match=r"^seed must be an integer, got true$"):
        load_config(path)

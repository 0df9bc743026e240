"""Robustness: any configuration either fails validation or runs a clean episode.

1. Property-based (hypothesis): a configuration drawn over every section (map, objects
   on the start or goal, several PAs, tiny and huge priors, each role's robot model --
   unicycle or kinematic bicycle -- and its parameters, sensor ranges and noise, task
   radii, planner sizes, estimator and backend, method and team size) is
   built directly, from a dict, or from a TOML file.  With no corrupted field it must
   build and a short episode must end in a valid outcome with finite poses and states,
   controls inside each model's bounds and strict-JSON output.  With corrupted fields
   (out of range, wrong type) it must raise ConfigError naming one of them, and nothing
   else.
2. Numerical edge cases: binary entropy at the ends of [0, 1], rewards at variances
   1e-12 and 1e12 on both backends, objects on the start or the path, a start inside
   the goal, zero escorts, zero objects.
3. Regression tests for the crashes found while writing 1 and 2 (extreme magnitudes
   that overflowed or went NaN, wrong types): each configuration must now be rejected
   with a ConfigError naming the field, or run cleanly.

The drawn ranges in 1 are the validated ranges of escortopt.params; the regions beyond
them are pinned by the regression tests in 3.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from escortopt import kernels, methods
from escortopt import params as P
from escortopt import rewards as rw
from escortopt import satisfaction as sat
from escortopt.belief import Belief
from escortopt.params import (
    METHODS,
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
)
from escortopt.problem import Team
from escortopt.simulation import OUTCOMES, run_episode
from escortopt.solvers.cem_settings import ACTIONS, Cem
from escortopt.solvers.team import DecentralisedTeam

SECTIONS = {"scenario": Scenario, "dynamics": Dynamics, "robots": Robots, "sensor": Sensor, "task": Task,
            "planner": Planner}
ROLES = ("pa", "ea")
ESCORT_METHODS = tuple(methods.ESCORT_METHODS)


# ================================================================ shared checks


def run_clean(cfg: Config):
    """Run a short episode and check every property a clean episode must have."""
    result = run_episode(cfg, DecentralisedTeam("cem"))
    n_steps = math.ceil(cfg.task.time_limit / cfg.dynamics.dt - 1e-9)
    R = cfg.scenario.n_principals + cfg.escorts
    assert result.outcome in OUTCOMES
    assert len(result.times) <= n_steps
    assert len(result.pa_outcomes) == cfg.scenario.n_principals
    assert set(result.pa_outcomes) <= set(OUTCOMES)
    if result.outcome == "collided":
        assert "collided" in result.pa_outcomes
    elif result.outcome == "reached":
        assert set(result.pa_outcomes) == {"reached"} and math.isfinite(result.time_to_goal)
    n = len(result.times)
    poses = np.asarray(result.poses, float).reshape(n, R, 3)
    assert np.isfinite(poses).all(), "non-finite pose"
    assert np.isfinite(np.asarray(result.final_poses, float)).all(), "non-finite final pose"
    assert np.isfinite(np.asarray(result.speeds, float).reshape(n, R)).all(), "non-finite speed"
    models = Team.from_config(cfg).models
    assert len(models) == R
    for r, model in enumerate(models):  # each robot's controls (nu,) and states (nx,) of its own model
        controls = np.array([step[r] for step in result.controls], float).reshape(n, model.nu)
        assert np.isfinite(controls).all()
        assert ((controls >= model.lower) & (controls <= model.upper)).all(), f"robot {r}: control beyond its bounds"
        states = np.array([step[r] for step in result.states] + [result.final_states[r]], float)
        assert states.shape == (n + 1, model.nx) and np.isfinite(states).all(), f"robot {r}: non-finite state"
        assert (states >= model.state_lower).all() and (states <= model.state_upper).all(), f"robot {r}: state bounds"
        np.testing.assert_array_equal(states[:n, :3], poses[:, r])
    d = result.to_dict()
    json.dumps(d, allow_nan=False)  # strict JSON: no NaN or infinity anywhere
    assert d["outcome"] == result.outcome and d["steps"] == len(result.times)
    # CEM reports failure only by raising (the team records it and falls back), so on a
    # valid configuration any failure is a swallowed exception
    failures = sorted({s["status"] for step in result.plan_stats for s in step if not s.get("success", True)})
    assert d["solver_failures"] == 0 and not failures, failures
    return result


def field_of(message: str) -> str:
    """The field a ConfigError message starts with: 'scenario.objects[1][0] must ...' -> 'scenario.objects'."""
    return message.split(" ", 1)[0].split("[", 1)[0]


# ================================================================ 1. property-based


def logfloat(lo: float, hi: float, *extra: float):
    """Floats spread over the decades of [lo, hi], plus the listed boundary values."""
    decades = st.floats(math.log10(lo), math.log10(hi)).map(lambda e: min(max(10.0 ** e, lo), hi))
    return st.one_of(st.sampled_from((lo, hi, *extra)), decades)


fraction = st.one_of(st.sampled_from((0.0, 0.5, 1.0)), st.floats(0.0, 1.0))


@st.composite
def valid_specs(draw):
    """A valid configuration as nested plain data {"method", "escorts", "seed", section: {field: value}}.

    Planner sizes and the time limit (at most 3 steps) are small so that an episode takes
    milliseconds.  Left out on purpose (each is a regression test below): sensor.range >=
    1.34e154, sensor.noise_std below 1e-153 or near 1e308, dynamics.dt tiny against
    time_limit, prior_variance below 5.6e-309 or near 1e308, speeds * dt near 1e308,
    init_std and min_std near 1e308, object_radius / reach_scale beyond 1e+-154; and
    map sizes above 1e5, where tiny noise (1e-100) times the coordinates overflows.
    """
    M = draw(logfloat(1e-2, 1e5, 1.0, 100.0))
    start = (draw(fraction) * M, draw(fraction) * M)
    goal = draw(st.one_of(st.just(start), st.tuples(fraction, fraction).map(lambda f: (f[0] * M, f[1] * M))))
    a = draw(st.floats(0.0, 0.9))
    b = draw(st.floats(a + 0.05, 1.0))
    point = st.tuples(fraction, fraction).map(lambda f: (f[0] * M, f[1] * M))
    objects = draw(st.one_of(st.none(), st.lists(st.one_of(st.just(start), st.just(goal), point), max_size=6)))
    scenario = dict(map_size=M, n_objects=draw(st.integers(0, 8)), object_region=(a * M, b * M),
                    objects=None if objects is None else [list(o) for o in objects],
                    start=list(start), goal=list(goal),
                    start_heading=draw(st.one_of(st.floats(-7.0, 7.0), st.sampled_from((0.0, 1e6, -1e6)))),
                    n_principals=(n_pa := draw(st.integers(1, 3))),
                    # the principals' offset starts and goals must stay inside the map
                    principal_spacing=draw(fraction) * 2 * min(start[1], M - start[1], goal[1], M - goal[1])
                    / max(n_pa - 1, 1),
                    prior_variance=draw(logfloat(1e-9, 1e6, 25.0)))
    dt = draw(logfloat(1e-6, 10.0, 1.0))
    dynamics = dict(dt=dt)
    robots = {role: draw(robot_specs(speed)) for role, speed in (("pa", 2.0), ("ea", 4.0))}
    sensor = dict(range=draw(logfloat(1e-6, 1e5, 10.0)), noise_std=draw(logfloat(1e-6, 1e6, 1.0)))
    task = dict(p_obstacle=draw(st.one_of(st.sampled_from((0.0, 0.95, 1 - 2**-53)),
                                          st.floats(0.0, 1.0, exclude_max=True))),
                object_radius=draw(logfloat(1e-3, 1e3, 3.0)), reach_scale=draw(logfloat(1e-3, 1e3, 25.0)),
                collision_radius=draw(logfloat(1e-3, 1e3, 2.0)), goal_radius=draw(logfloat(1e-3, 1e3, 5.0)),
                time_limit=dt * draw(st.sampled_from((0.01, 1.0, 2.0, 3.0))))
    samples = draw(st.integers(2, 16))
    planner = dict(horizon=draw(st.one_of(st.integers(1, 6), st.integers(1, 30))), rounds=draw(st.integers(1, 2)),
                   estimator=draw(st.sampled_from(P.ESTIMATORS)), quadrature_points=draw(st.integers(1, 6)),
                   backend=draw(st.sampled_from(P.BACKENDS)),
                   # fractions of each control's half-range (the defaults 0.5 and 1/60)
                   init_std=draw(logfloat(1e-3, 1.0, 0.3, 0.5)), min_std=draw(logfloat(1e-4, 0.1, 0.01, 0.01 / 0.6)))
    cem = dict(samples=samples, elites=draw(st.integers(2, samples)), iterations=draw(st.integers(1, 3)),
               warm_start=draw(st.booleans()), action=draw(st.sampled_from(ACTIONS)))
    method = draw(st.sampled_from(METHODS))
    escorts = 0 if method == "blind" else draw(st.integers(1, 3))
    return dict(method=method, escorts=escorts, seed=draw(st.integers(0, 2**63 - 1)), scenario=scenario,
                dynamics=dynamics, robots=robots, sensor=sensor, task=task, planner=planner, solvers={"cem": cem})


@st.composite
def robot_specs(draw, speed: float):
    """One role's [robots.*] table: a unicycle or a kinematic bicycle, every field drawn (the
    other model's fields are validated too).  The casadi model needs a file: its fields are
    tested in tests/test_params.py and tests/test_robots.py."""
    v_max = draw(logfloat(1e-3, 1e3, speed))
    return dict(model=draw(st.sampled_from(("unicycle", "bicycle"))), speed=draw(logfloat(1e-3, 1e3, speed)),
                u_max=draw(logfloat(1e-6, 10.0, 0.6)), l_f=draw(logfloat(1e-3, 100.0, 0.8)),
                l_r=draw(logfloat(1e-3, 100.0, 0.8)), delta_max=draw(logfloat(1e-3, 1.5, 0.46)),
                a_min=-draw(logfloat(1e-3, 1e3, 3.0)), a_max=draw(logfloat(1e-3, 1e3, 2.0)), v_max=v_max,
                v_start=draw(fraction) * v_max, substeps=draw(st.integers(1, 10_000)))


NAN, INF = math.nan, math.inf
POSITIVE_BAD = [0, 0.0, -1.0, -1e-300, NAN, INF, -INF, "1.0", None, True, [1.0]]


def bad_values(path: str, spec: dict) -> list:
    """Values of field ``path`` that are invalid whatever the other (valid) fields are."""
    M = spec["scenario"]["map_size"]
    samples = spec["solvers"]["cem"]["samples"]
    method = spec["method"]
    table = {
        "scenario.map_size": POSITIVE_BAD,
        "scenario.n_objects": [-1, 100_001, 2.5, 3.0, "3", None, True],
        "scenario.object_region": [[0.8 * M, 0.2 * M], [0.5 * M, 0.5 * M], [-1.0, 0.5 * M], [0.0, 2 * M + 1],
                                   [NAN, M], [1.0], [1.0, 2.0, 3.0], "ab", None, 5],
        "scenario.objects": [[[2 * M + 1, 0.0]], [[0.0, -1.0]], [[NAN, 0.0]], [[0.0, INF]], [[1.0]],
                             [[1.0, "x"]], [[True, 0.0]], ["ab"], [5], "ab"],
        "scenario.start": [[-1.0, 0.0], [0.0, 2 * M + 1], [NAN, 0.0], [1.0], "xy", None, [[0.0, 0.0]]],
        "scenario.goal": [[2 * M + 1, 0.0], [0.0, -1e-9 - 1e-9 * M], [0.0, INF], [1.0, 2.0, 3.0], None],
        "scenario.start_heading": [NAN, INF, -INF, "0", None, [0.0]],
        "scenario.n_principals": [0, -1, 101, 1.0, "1", None, True],
        "scenario.principal_spacing": [-1.0, 2 * M + 1, NAN, "5", None],
        "scenario.prior_variance": POSITIVE_BAD,
        "dynamics.dt": [0.0, -1.0, 10.000001, 11, NAN, INF, "1", None, True],
        "sensor.range": POSITIVE_BAD,
        "sensor.noise_std": POSITIVE_BAD,
        "task.p_obstacle": [1.0, 1.5, -0.01, -1e-300, NAN, INF, "0.95", None, False],
        "task.object_radius": POSITIVE_BAD,
        "task.reach_scale": POSITIVE_BAD,
        "task.collision_radius": POSITIVE_BAD,
        "task.goal_radius": POSITIVE_BAD,
        "task.time_limit": [0.0, -1.0, 1.0000001e6, NAN, INF, "3", None],
        "planner.horizon": [0, -1, 1001, 2.0, "5", None, True],
        "solvers.cem.samples": [1, 0, -8, 2.5, 8.0, "8", None],
        "solvers.cem.elites": [1, samples + 1, 2.0, "2", None],
        "solvers.cem.iterations": [0, -1, 1.5, None, True],
        "planner.rounds": [0, 10_001, 1.0, None],
        "planner.init_std": POSITIVE_BAD,
        "planner.min_std": POSITIVE_BAD,
        "solvers.cem.warm_start": ["yes", 1, 0, None, "false"],
        "solvers.cem.action": ["best", "MEAN", None, 1],
        "planner.estimator": ["mc", "Closed", None, 0],
        "planner.quadrature_points": [0, 41, 2.0, None],
        "planner.backend": ["cuda", "NUMBA", None, 1],
        "method": ["greedy", "SE", "", None, 1, ["se"]],
        "escorts": [-1, 101, 1.5, None, True, "2", (1 if method == "blind" else 0)],
        "seed": [-1, 2**63, 1.5, None, "0"],
    }
    for role in ROLES:
        v_max = spec["robots"][role]["v_max"]
        table.update({
            f"robots.{role}.model": ["car", "Unicycle", "", None, 1],
            f"robots.{role}.speed": [*POSITIVE_BAD, 1000.5],
            f"robots.{role}.u_max": [0.0, -0.6, 10.5, NAN, INF, "0.6", None],
            f"robots.{role}.l_f": [*POSITIVE_BAD, 100.5],
            f"robots.{role}.l_r": [*POSITIVE_BAD, 100.5],
            f"robots.{role}.delta_max": [0.0, -0.1, 1.5000001, 2.0, NAN, INF, "0.46", None, True],
            f"robots.{role}.a_min": [0.0, -0.0, 1.0, -1000.5, NAN, -INF, "-3", None],
            f"robots.{role}.a_max": [*POSITIVE_BAD, 1000.5],
            f"robots.{role}.v_max": [*POSITIVE_BAD, 1000.5],
            f"robots.{role}.v_start": [-1.0, -1e-300, 1.5 * v_max + 1.0, NAN, INF, "2", None],
            f"robots.{role}.substeps": [0, -1, 10_001, 2.0, "20", None, True],
        })
    return table[path]


BAD_FIELDS = ("scenario.map_size scenario.n_objects scenario.object_region scenario.objects scenario.start "
              "scenario.goal scenario.start_heading scenario.n_principals scenario.principal_spacing "
              "scenario.prior_variance dynamics.dt "
              "sensor.range sensor.noise_std task.p_obstacle task.object_radius task.reach_scale "
              "task.collision_radius task.goal_radius task.time_limit planner.horizon solvers.cem.samples "
              "solvers.cem.elites solvers.cem.iterations planner.rounds planner.init_std planner.min_std "
              "solvers.cem.warm_start solvers.cem.action planner.estimator planner.quadrature_points "
              "planner.backend method escorts seed").split() + [
    f"robots.{role}.{name}" for role in ROLES
    for name in ("model", "speed", "u_max", "l_f", "l_r", "delta_max", "a_min", "a_max", "v_max", "v_start",
                 "substeps")]


@st.composite
def specs(draw):
    """(spec, corrupted fields, how to build): a valid spec with 0, 1 or 2 fields made invalid."""
    spec = draw(valid_specs())
    valid = copy.deepcopy(spec)  # bad values are derived from the valid fields, not corrupted ones
    n_bad = draw(st.sampled_from((0, 0, 0, 1, 1, 2)))  # most examples run an episode
    corrupted = draw(st.lists(st.sampled_from(BAD_FIELDS), min_size=n_bad, max_size=n_bad, unique=True))
    for path in corrupted:
        value = draw(st.sampled_from(bad_values(path, valid)))
        *tables, name = path.split(".")
        table = spec
        for t in tables:  # 'section.field' or 'robots.role.field'
            table = table[t]
        table[name] = value
        if path == "scenario.n_objects":  # given objects override n_objects
            spec["scenario"]["objects"] = None
    return spec, set(corrupted), draw(st.sampled_from(("direct", "dict", "toml")))


def _as_tuples(v):
    return tuple(_as_tuples(x) for x in v) if isinstance(v, list) else v


def build_direct(spec: dict) -> Config:
    """Config(...) from the section dataclasses, the way Python users write it.  A role's
    robot table overrides that role's defaults (the escorts' speed 4), as a file does."""
    sections = {name: cls(**{k: _as_tuples(v) for k, v in spec.get(name, {}).items()})
                for name, cls in SECTIONS.items() if cls is not Robots}
    roles = spec.get("robots", {})
    sections["robots"] = Robots(**{role: dataclasses.replace(getattr(Robots(), role),
                                                             **{k: _as_tuples(v) for k, v in fields.items()})
                                   for role, fields in roles.items()})
    sections["solvers"] = Solvers(**{name: cls(**spec.get("solvers", {}).get(name, {}))
                                     for name, cls in (("cem", Cem),)})
    return Config(method=spec["method"], escorts=spec["escorts"], seed=spec["seed"], **sections)


def _toml(v) -> str | None:
    """A TOML literal for v, or None when TOML has none (None; integers beyond 64 bits)."""
    if v is None:
        return None
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v) if -2**63 <= v < 2**63 else None
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)  # repr gives 'inf', '-inf', '1e-09', ...
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        items = [_toml(x) for x in v]
        return None if None in items else "[" + ", ".join(items) + "]"
    raise TypeError(v)


def toml_text(spec: dict) -> str | None:
    """The spec as a TOML file (None when it cannot be written as TOML). A None field is left
    out only where None is the default (scenario.objects)."""
    lines = []
    for key in ("method", "escorts", "seed"):
        lit = _toml(spec[key])
        if lit is None:
            return None
        lines.append(f"{key} = {lit}")
    tables = [(name, spec.get(name, {})) for name in SECTIONS if name != "robots"]
    tables += [(f"robots.{role}", fields) for role, fields in spec.get("robots", {}).items()]
    tables += [(f"solvers.{name}", fields) for name, fields in spec.get("solvers", {}).items()]
    for name, fields in tables:
        lines.append(f"[{name}]")
        for key, value in fields.items():
            if value is None and (name, key) == ("scenario", "objects"):
                continue
            lit = _toml(value)
            if lit is None:
                return None
            lines.append(f"{key} = {lit}")
    return "\n".join(lines) + "\n"


def build(spec: dict, how: str) -> Config:
    if how == "direct":
        return build_direct(spec)
    text = toml_text(spec) if how == "toml" else None
    if text is None:
        return Config.from_dict(spec)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "config.toml")
        with open(path, "w") as fh:
            fh.write(text)
        return load_config(path)


@pytest.mark.filterwarnings("ignore::escortopt.simulation.ScenarioWarning")  # drawn objects may sit on a start
@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(specs())
def test_any_configuration_is_rejected_by_name_or_runs_a_clean_episode(drawn):
    spec, corrupted, how = drawn
    try:
        cfg = build(spec, how)
    except ConfigError as exc:
        msg = str(exc)
        event(f"rejected ({how})")
        assert corrupted, f"a valid configuration was rejected: {msg}"
        assert field_of(msg) in corrupted, f"message names {field_of(msg)!r}, corrupted {sorted(corrupted)}: {msg}"
        assert " must " in msg, msg
        return
    assert not corrupted, f"invalid {sorted(corrupted)} accepted: {[_get(spec, f) for f in sorted(corrupted)]!r}"
    # the configuration holds what was asked for (no field silently replaced)
    assert cfg.method == spec["method"] and cfg.escorts == spec["escorts"]
    assert cfg.planner.backend == spec["planner"]["backend"]
    for role in ROLES:
        assert dataclasses.asdict(getattr(cfg.robots, role)) == {**dataclasses.asdict(getattr(Robots(), role)),
                                                                 **spec["robots"][role]}, role
    assert cfg.scenario.n_objects == (spec["scenario"]["n_objects"] if spec["scenario"]["objects"] is None
                                      else len(spec["scenario"]["objects"]))
    event(f"robots: {cfg.robots.pa.model} pa, {cfg.robots.ea.model} ea" if cfg.escorts else
          f"robots: {cfg.robots.pa.model} pa")
    event(f"ran ({how}): {run_clean(cfg).outcome}")


def _get(spec, path):
    for name in path.split("."):
        spec = spec[name]
    return spec


def test_the_spec_builders_agree_and_corrupted_fields_are_caught_on_every_path():
    """The three build paths give the same Config; a corrupted field is caught by each."""
    spec = {"method": "si", "escorts": 2, "seed": 7,
            "scenario": {"objects": [[10.0, 50.0], [90.0, 50.0]], "n_principals": 2, "prior_variance": 1e-9},
            "dynamics": {"dt": 0.5}, "robots": {"pa": {"model": "bicycle", "v_max": 3.0, "v_start": 1.0},
                                                "ea": {"speed": 5.0, "u_max": 0.4}},
            "sensor": {"range": 12.5}, "task": {"p_obstacle": 0.0, "time_limit": 1.5},
            "planner": {"horizon": 3, "backend": "numpy"},
            "solvers": {"cem": {"samples": 8, "elites": 2}}}
    configs = [build(spec, how) for how in ("direct", "dict", "toml")]
    assert configs[0] == configs[1] == configs[2]
    assert configs[0].scenario.objects == ((10.0, 50.0), (90.0, 50.0)) and configs[0].task.time_limit == 1.5
    assert configs[0].robots.pa == Robot(model="bicycle", v_max=3.0, v_start=1.0)
    assert configs[0].robots.ea == Robot(speed=5.0, u_max=0.4, v_max=4.0, v_start=4.0)  # the escorts' defaults kept
    spec["solvers"]["cem"]["samples"] = 1
    for how in ("direct", "dict", "toml"):
        with pytest.raises(ConfigError, match=r"^solvers\.cem\.samples must"):
            build(spec, how)


# ================================================================ 2. numerical edge cases


def test_binary_entropy_from_log_at_the_ends_of_the_unit_interval():
    log_p = np.array([0.0, -1e-300, -745.0, -np.inf])
    h = rw.binary_entropy_from_log(log_p)
    assert h.shape == (4,) and np.isfinite(h).all() and (h >= 0).all()
    assert h[0] == 0.0 and h[3] == 0.0  # p = 1 and p = 0 are certain
    # p = 1 - 1e-300: h = q (1 - log q) with q = 1e-300 (lost entirely if 1 - p is formed)
    assert h[1] == pytest.approx(1e-300 * (1 - math.log(1e-300)), rel=1e-12)
    # p = exp(-745) ~ 5e-324 (subnormal): h ~ p (1 - log p), positive and tiny
    assert 0.0 < h[2] < 1e-318
    for lp, ref in zip(log_p, h, strict=True):  # scalars give the same
        assert float(rw.binary_entropy_from_log(lp)) == ref


def _reward_inputs(var: float, K: int = 6, T: int = 12):
    """Three objects on and next to a straight PA path; the escorts' samples pass some of them."""
    mean = np.array([[20.0, 50.0], [30.0, 52.0], [40.0, 47.0]])
    belief = Belief(mean=mean, info=np.full(len(mean), 1.0 / var))
    x = 10.0 + 2.0 * np.arange(1, T + 1)
    pa = np.stack([np.stack([x, np.full(T, 50.0 + dy)], -1) for dy in np.linspace(-1.0, 1.0, K)])  # (K, T, 2)
    pa[0, 4] = mean[0]  # one planned pose exactly on an object mean
    own = np.stack([np.stack([x, np.full(T, 50.0 + dy)], -1) for dy in np.linspace(-30.0, 4.0, K)])
    other = np.zeros((K, len(mean)))
    other[1, 2] = 2.0  # a teammate plans two poses near object 2 in sample 1
    return belief, pa, own, other


@pytest.mark.parametrize("estimator", ["closed", "exact"])
@pytest.mark.parametrize("var", [1e-12, 1e12])
def test_rewards_are_finite_and_backends_agree_at_extreme_variances(var, estimator):
    belief, pa, own, other = _reward_inputs(var)
    goal, p_o, r_o, r_d, points = np.array([90.0, 50.0]), 0.95, 3.0, 25.0, 6
    # PA reward: numpy reference against the compiled kernels
    ref = rw.pa_reward(pa, belief, goal, p_o, r_o, r_d, estimator, points)
    if estimator == "closed":
        got = kernels.pa_reward(pa, belief.mean, belief.variance, goal, p_o, r_o, r_d)
    else:
        Z, logw = sat.gauss_hermite_2d(points)
        got = (kernels.log_avoid_exact_terms(pa[:, None], belief.mean, belief.variance, Z, logw, p_o, r_o)
               [:, 0].sum(-1) + sat.log_reach(pa, goal, r_d))
    assert np.isfinite(ref).all()
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)
    if var == 1e-12:  # the objects are known: moving one pose 1 m onto an object costs exactly this
        moved = pa.copy()
        moved[0, 4] = (20.0, 49.0)

        def known(x):
            return sum(math.log1p(-p_o * math.exp(-0.5 * ((x[0] - m[0]) ** 2 + (x[1] - m[1]) ** 2) / r_o**2))
                       for m in belief.mean) - 0.5 * ((x[0] - 90.0) ** 2 + (x[1] - 50.0) ** 2) / r_d**2
        delta = ref[0] - rw.pa_reward(moved, belief, goal, p_o, r_o, r_d, estimator, points)[0]
        assert delta == pytest.approx(known((20.0, 50.0)) - known((20.0, 49.0)), rel=1e-6)
    # escort rewards: both scorers against the un-optimised reference
    for method in ("si", "se", "mi-ucb"):
        args = (method, belief, pa[:, None], other, rw.EscortModel(10.0, 1.0, p_o, r_o, estimator, points))
        scorer_np, scorer_nb = rw.EscortScorer(*args, backend="numpy"), rw.EscortScorer(*args, backend="numba")
        r_np, r_nb = scorer_np(own), scorer_nb(own)
        r_ref = rw.escort_reward(method, pa[:, None], belief, scorer_np.predicted_info(own), p_o, r_o,
                                 estimator, points)
        assert r_np.shape == (len(own),) and np.isfinite(r_np).all() and np.isfinite(r_nb).all(), method
        np.testing.assert_allclose(r_nb, r_np, rtol=1e-9, atol=1e-12, err_msg=method)
        np.testing.assert_allclose(r_np, r_ref, rtol=1e-9, atol=1e-12, err_msg=method)
        if var == 1e12:  # a measurement of a near-unknown object changes every reward
            assert np.abs(r_np).max() > 1e-3, method


def _short(method="blind", escorts=0, *, planner=None, cem=None, task=None, dynamics=None, robots=None, **scenario):
    return Config(method=method, escorts=escorts,
                  scenario=Scenario(**scenario), dynamics=dynamics or Dynamics(), robots=robots or Robots(),
                  planner=planner or Planner(rounds=1, horizon=4),
                  solvers=Solvers(cem=cem or Cem(samples=12, elites=3, iterations=2)),
                  task=task or Task(time_limit=3.0))


@pytest.mark.parametrize("method, escorts", [("blind", 0), ("se", 1), ("mi-ucb", 2)])
def test_object_exactly_on_the_start_collides_at_the_first_step(method, escorts):
    from escortopt.simulation import ScenarioWarning

    with pytest.warns(ScenarioWarning, match=r"^scenario\.start \(10, 50\) is 0\.00 m from scenario\.objects\[0\]"):
        r = run_clean(_short(method, escorts, objects=((10.0, 50.0), (60.0, 60.0))))
    assert r.outcome == "collided" and r.pa_outcomes == ["collided"]
    assert len(r.times) == 1 and r.min_clearance == 0.0


def _scenario_warnings(cfg):
    """The messages of the warnings one short episode of ``cfg`` gives (the episode is run:
    the warning is the episode's own), each a ScenarioWarning."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_clean(cfg)
    mine = [w for w in caught if "collision_radius" in str(w.message)]
    assert all(w.category.__name__ == "ScenarioWarning" and issubclass(w.category, UserWarning) for w in mine)
    return [str(w.message) for w in mine]


@pytest.mark.parametrize("objects, n_principals, expected", [
    (((10.5, 49.0), (60.0, 60.0)), 1,
     ["scenario.start (10, 50) is 1.12 m from scenario.objects[0] at (10.5, 49), inside task.collision_radius = 2 m: "
      "the PA collides at its first step"]),
    (((60.0, 60.0), (89.0, 51.5)), 1,
     ["scenario.goal (90, 50) is 1.80 m from scenario.objects[1] at (89, 51.5), inside task.collision_radius = 2 m"]),
    (((10.0, 50.0), (90.0, 55.0)), 3,  # PA 1 starts at (10, 50), PA 2 ends at (90, 55)
     ["PA 1's start (10, 50) is 0.00 m from scenario.objects[0] at (10, 50), inside task.collision_radius = 2 m: "
      "the PA collides at its first step",
      "PA 2's goal (90, 55) is 0.00 m from scenario.objects[1] at (90, 55), inside task.collision_radius = 2 m"]),
    (((12.0, 50.0), (90.0, 52.0), (10.0, 53.0)), 1, []),  # 2 m and 3 m away: not inside (the check is d < r)
])
def test_a_start_or_goal_inside_a_true_object_is_warned(objects, n_principals, expected):
    cfg = _short(objects=objects, n_principals=n_principals)
    assert _scenario_warnings(cfg) == expected


def test_a_start_inside_a_random_object_is_warned_too():
    """Objects drawn from the seed over a region that holds the start: the warning names the
    drawn object; the paper's region [20, 80]^2 keeps them 10 m from start and goal."""
    from escortopt.simulation import environment

    def nearest(cfg):
        d = np.linalg.norm(environment(cfg)[0] - (10.0, 50.0), axis=1)
        return int(d.argmin()), float(d.min())

    cfgs = [_short(n_objects=40, object_region=(0.0, 60.0)).replace(seed=s) for s in range(100)]
    inside = next(c for c in cfgs if nearest(c)[1] < 2.0)
    outside = next(c for c in cfgs if nearest(c)[1] > 2.5)
    got = _scenario_warnings(inside)
    assert len(got) == 1 and got[0].startswith(f"scenario.start (10, 50) is {nearest(inside)[1]:.2f} m from true "
                                               f"object {nearest(inside)[0]} at ("), got
    assert _scenario_warnings(outside) == []
    assert _scenario_warnings(_short(n_objects=60)) == []  # the paper's scenario


@pytest.mark.parametrize("x, steps", [(12.0, 1), (13.0, 2)])
def test_object_exactly_on_the_path_collides_on_the_step_that_crosses_it(x, steps):
    """u_max = 1e-10 keeps the PA on the line y = 50 at 2 m per step.  An object at x = 12
    is the end of step 1; one at x = 13 is in the middle of step 2, 1 m from both its end
    points, so only the check along the step (collision radius 0.1 m) finds it."""
    cfg = _short(objects=((x, 50.0),), prior_variance=1e6, robots=Robots(pa=Robot(u_max=1e-10)),
                 task=Task(collision_radius=0.1, time_limit=5.0))
    r = run_clean(cfg)
    assert r.outcome == "collided" and len(r.times) == steps
    assert r.min_clearance < 1e-6
    end = np.asarray(r.final_poses)[0, :2]
    assert end == pytest.approx((10.0 + 2.0 * steps, 50.0), abs=1e-6)
    if steps == 2:  # no sampled pose (start, after step 1, after step 2) is within 1 m of it
        poses = np.vstack([np.asarray(r.poses)[:, 0, :2], end])
        assert (np.linalg.norm(poses - (x, 50.0), axis=1) >= 1.0 - 1e-6).all()


def test_planned_pose_exactly_on_a_known_object_gives_a_finite_reward():
    """The PA's planned poses pass exactly through an object mean known to 1e-12 m^2 with
    P_O = 1 - 2^-53: every avoid factor is tiny but positive, so the log stays finite."""
    p_o = 1 - 2**-53
    belief = Belief(mean=np.array([[14.0, 50.0]]), info=np.array([1e12]))
    P = np.array([[[12.0, 50.0], [14.0, 50.0], [16.0, 50.0]]])
    goal = np.array([90.0, 50.0])
    expected = (sum(math.log1p(-p_o * 9.0 / (9.0 + 1e-12) * math.exp(-0.5 * d2 / (9.0 + 1e-12)))
                    for d2 in (4.0, 0.0, 4.0))
                - 0.5 * sum((x - 90.0) ** 2 for x in (12.0, 14.0, 16.0)) / 25.0**2)
    ref = rw.pa_reward(P, belief, goal, p_o, 3.0, 25.0)
    got = kernels.pa_reward(P, belief.mean, belief.variance, goal, p_o, 3.0, 25.0)
    assert np.isfinite(ref).all() and ref[0] == pytest.approx(expected, rel=1e-12)
    # the kernels' polynomial exp is held to its stated bound, which this ill-conditioned
    # factor (1 - 1.1e-13) amplifies: EXP_REL_ERROR * a / (1 - a) per term
    a = p_o * 9.0 / (9.0 + 1e-12)
    assert np.isfinite(got).all() and abs(got[0] - expected) <= 3 * kernels.EXP_REL_ERROR * a / (1 - a)
    exact = rw.pa_reward(P, belief, goal, p_o, 3.0, 25.0, "exact", 5)  # a node sits exactly on the pose
    assert np.isfinite(exact).all() and exact[0] < -30.0


@pytest.mark.parametrize("n_principals", [1, 3])
@pytest.mark.parametrize("goal", [(10.0, 50.0), (12.0, 53.0)])
def test_start_inside_the_goal_radius_reaches_at_step_1(goal, n_principals):
    r = run_clean(_short(goal=goal, n_objects=0, n_principals=n_principals))
    assert r.outcome == "reached" and r.pa_outcomes == ["reached"] * n_principals
    assert len(r.times) == 1 and r.time_to_goal == 1.0


@pytest.mark.parametrize("method", ESCORT_METHODS)
def test_zero_escorts_with_an_escort_method_is_a_config_error_naming_escorts(method, tmp_path):
    with pytest.raises(ConfigError, match=r"^escorts must be >= 1"):
        Config(method=method, escorts=0)
    with pytest.raises(ConfigError, match=r"^escorts must be >= 1"):
        load_config(method=method, escorts=0)
    path = tmp_path / "c.toml"
    path.write_text(f'method = "{method}"\nescorts = 0\n')
    with pytest.raises(ConfigError, match=r"^escorts must be >= 1"):
        load_config(path)
    assert Config(method=method, escorts=1).escorts == 1  # one escort is fine


@pytest.mark.parametrize("backend", P.BACKENDS)
@pytest.mark.parametrize("estimator", P.ESTIMATORS)
@pytest.mark.parametrize("method", ESCORT_METHODS)
def test_escort_method_with_no_objects_runs_with_zero_escort_rewards(method, estimator, backend):
    planner = Planner(rounds=2, horizon=5, estimator=estimator, backend=backend)
    r = run_clean(_short(method, 2, planner=planner, cem=Cem(samples=10, elites=3, iterations=2), n_objects=0,
                         n_principals=2))
    assert r.outcome in ("timeout", "reached") and len(r.times) >= 1
    assert r.objects.shape == (0, 2) and sum(r.n_measurements) == 0 and r.information_gain == 0.0
    for step in r.plan_stats:
        for robot, st_ in zip(r.to_dict()["roles"], step, strict=True):
            assert st_["success"], st_
            if robot == "ea":
                assert st_["reward"] == 0.0, st_
    # and the scorer itself: zero for any sample, on either backend
    belief = Belief(mean=np.zeros((0, 2)), info=np.zeros(0))
    pa, own = np.ones((4, 2, 5, 2)), np.ones((4, 5, 2))
    model = rw.EscortModel(10.0, 1.0, 0.95, 3.0, estimator, 6)
    scorer = rw.EscortScorer(method, belief, pa, np.zeros((4, 0)), model, backend=backend)
    np.testing.assert_array_equal(scorer(own), np.zeros(4))


# ================================================================ 3. regressions (known bugs)
#
# Each test states what a fixed library should do: reject the value with a ConfigError
# that names the field, or run it cleanly (run_clean).  They fail today, as described.


def _rejected_or_clean(make, fields: tuple[str, ...]):
    try:
        cfg = make()
    except ConfigError as exc:
        assert field_of(str(exc)) in fields, str(exc)
        return
    run_clean(cfg)


NEAR = ((15.0, 52.0), (30.0, 50.0))  # an object within the escorts' 10 m range at the start
TINY = Planner(rounds=1, horizon=3)
TINY_CEM = Solvers(cem=Cem(samples=8, elites=2, iterations=1))


def test_regression_huge_sensor_range_overflows():
    _rejected_or_clean(lambda: Config(method="se", escorts=1, sensor=Sensor(range=1e155), planner=TINY,
                                      solvers=TINY_CEM,
                                      scenario=Scenario(n_objects=0), task=Task(time_limit=2.0)), ("sensor.range",))


def test_regression_tiny_sensor_noise_overflows_the_belief_update():
    _rejected_or_clean(lambda: Config(method="se", escorts=1, sensor=Sensor(noise_std=1e-160), planner=TINY,
                                      solvers=TINY_CEM,
                                      scenario=Scenario(objects=NEAR), task=Task(time_limit=2.0)),
                       ("sensor.noise_std",))


def test_regression_small_sensor_noise_gives_nan_belief():
    _rejected_or_clean(lambda: Config(method="se", escorts=1, sensor=Sensor(noise_std=1e-154), planner=TINY,
                                      solvers=TINY_CEM,
                                      scenario=Scenario(objects=NEAR), task=Task(time_limit=2.0)),
                       ("sensor.noise_std",))


class _Stop(Exception):
    pass


def _stop(step, n_steps):
    raise _Stop


def test_regression_tiny_dt_overflows_the_step_count():
    try:
        cfg = Config(method="blind", escorts=0, dynamics=Dynamics(dt=1e-307), planner=TINY, solvers=TINY_CEM)
    except ConfigError as exc:
        assert field_of(str(exc)) in ("dynamics.dt", "task.time_limit"), str(exc)
        return
    with pytest.raises(_Stop):  # the first step must at least start (then we stop it)
        run_episode(cfg, DecentralisedTeam("cem"), on_step=_stop)


def test_regression_subnormal_prior_variance_gives_nan_information_gain():
    _rejected_or_clean(lambda: Config(method="blind", escorts=0, planner=TINY,
                                      solvers=TINY_CEM, task=Task(time_limit=2.0),
                                      scenario=Scenario(prior_variance=1e-310)), ("scenario.prior_variance",))


def test_regression_huge_speed_gives_infinite_poses():
    _rejected_or_clean(lambda: Config(method="blind", escorts=0, planner=TINY,
                                      solvers=TINY_CEM, task=Task(time_limit=20.0),
                                      dynamics=Dynamics(dt=10.0), robots=Robots(pa=Robot(speed=1e308))),
                       ("robots.pa.speed", "dynamics.dt"))
    # and the bicycle's top speed and acceleration
    _rejected_or_clean(lambda: Config(method="blind", escorts=0, planner=TINY,
                                      solvers=TINY_CEM, task=Task(time_limit=20.0),
                                      dynamics=Dynamics(dt=10.0),
                                      robots=Robots(pa=Robot(model="bicycle", a_max=1e308, v_max=1e308,
                                                             v_start=1e308))),
                       ("robots.pa.a_max", "robots.pa.v_max", "robots.pa.v_start", "dynamics.dt"))


def test_regression_non_iterable_objects_raise_type_error():
    with pytest.raises(ConfigError, match=r"^scenario\.objects"):
        Scenario(objects=5)


def test_regression_non_iterable_objects_from_toml_do_not_name_the_field(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[scenario]\nobjects = 5\n")
    with pytest.raises(ConfigError, match=r"^scenario\.objects"):
        load_config(path)


def test_regression_huge_integer_raises_overflow_error():
    with pytest.raises(ConfigError, match=r"^scenario\.map_size"):
        Scenario(map_size=10**400)


def test_regression_section_of_the_wrong_type_is_accepted():
    _rejected_or_clean(lambda: Config(method="blind", escorts=0, planner=TINY,
                                      solvers=TINY_CEM, task=Task(time_limit=2.0),
                                      scenario={"n_objects": 3}), ("scenario",))


def test_regression_huge_sensor_noise_gives_nan_belief():
    _rejected_or_clean(lambda: Config(method="se", escorts=1, sensor=Sensor(noise_std=1.7e308), planner=TINY,
                                      solvers=TINY_CEM,
                                      scenario=Scenario(objects=NEAR), task=Task(time_limit=2.0)),
                       ("sensor.noise_std",))


def test_regression_huge_prior_variance_overflows_information_gain():
    _rejected_or_clean(lambda: Config(method="se", escorts=1, planner=TINY, solvers=TINY_CEM, task=Task(time_limit=2.0),
                                      scenario=Scenario(objects=NEAR, prior_variance=1e308)),
                       ("scenario.prior_variance",))


def test_regression_huge_cem_std_gives_infinite_final_std():
    _rejected_or_clean(lambda: Config(method="blind", escorts=0, task=Task(time_limit=2.0),
                                      planner=Planner(rounds=1, horizon=3, init_std=1.7e308, min_std=1.7e308),
                                      solvers=Solvers(cem=Cem(samples=8, elites=2, iterations=1))),
                       ("planner.init_std", "planner.min_std"))


def _tiny(backend="numba", estimator="closed"):
    return Planner(rounds=1, horizon=3, backend=backend, estimator=estimator)


@pytest.mark.parametrize("case, make", [
    ("numba closed: -0.5/(r_D*r_D) with r_D*r_D = 0, ZeroDivisionError",
     lambda: dict(task=Task(reach_scale=1e-200, time_limit=2.0), planner=_tiny("numba", "closed"))),
    ("numba exact: 0.5/(r_O*r_O) with r_O*r_O = 0, ZeroDivisionError",
     lambda: dict(task=Task(object_radius=1e-200, time_limit=2.0), planner=_tiny("numba", "exact"))),
    ("numpy: r_obj**2 on a Python float, OverflowError",
     lambda: dict(task=Task(object_radius=1e160, time_limit=2.0), planner=_tiny("numpy", "closed"))),
    ("log_reach: r_goal**2 on a Python float, OverflowError",
     lambda: dict(task=Task(reach_scale=1e160, time_limit=2.0), planner=_tiny("numba", "exact"))),
    ("EscortScorer: noise_std**-2 on a Python float, OverflowError",
     lambda: dict(method="mi-ucb", sensor=Sensor(noise_std=1e-160), task=Task(time_limit=2.0), planner=_tiny())),
], ids=["reach_scale-1e-200", "object_radius-1e-200-exact", "object_radius-1e160-numpy", "reach_scale-1e160",
        "noise_std-1e-160"])
def test_regression_extreme_lengths_make_the_solvers_fail_silently(case, make):
    def build():
        return Config(**{"method": "se", "escorts": 1, "scenario": Scenario(objects=((60.0, 60.0),)),
                         "solvers": TINY_CEM, **make()})
    _rejected_or_clean(build, ("task.reach_scale", "task.object_radius", "sensor.noise_std"))

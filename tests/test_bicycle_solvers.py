"""The bicycle (and a robot given only as a CasADi step) through every solver and team."""

import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from escortopt import Belief, PlanningContext, Team, run_episode
from escortopt.methods import BLIND, METHODS
from escortopt.params import Config, Robot, Solvers
from escortopt.simulation import OUTCOMES
from escortopt.solvers import CentralisedIpopt, DecentralisedTeam, ProcessTeam, make_solver
from escortopt.solvers.cem import GaussianCEM
from escortopt.solvers.cem_settings import Cem

from .conftest import small_config

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "custom_robot.py"


def with_robots(cfg: Config, pa: str = "bicycle", ea: str = "bicycle") -> Config:
    rb = cfg.robots
    return cfg.replace(robots=replace(rb, pa=replace(rb.pa, model=pa), ea=replace(rb.ea, model=ea)))


def _check_record(r, cfg):
    assert r.outcome in OUTCOMES
    n, team = len(r.times), Team.from_config(cfg)
    speeds = np.asarray(r.speeds)
    assert speeds.shape == (n, len(team))
    per_robot = zip(team.models, zip(*r.controls, strict=True), zip(*r.plans, strict=True),
                    zip(*r.states, strict=True), strict=True)
    for m, step_controls, step_plans, states in per_robot:
        assert all(np.shape(u) == (m.nu,) for u in step_controls)
        assert all(np.shape(p) == (cfg.planner.horizon, m.nu) for p in step_plans)
        assert all(np.shape(x) == (m.nx,) for x in states)
        u = np.asarray(step_controls)
        assert np.all(u >= m.lower - 1e-12) and np.all(u <= m.upper + 1e-12)
    if team.models[0].name == "bicycle":
        assert np.all((speeds[:, 0] >= 0) & (speeds[:, 0] <= cfg.robots.pa.v_max))
    d = r.to_dict()
    assert d["robots"][0]["model"] == team.models[0].name and len(d["record"]["speeds"]) == n


@pytest.mark.parametrize("solver", ["cem", "ipopt", "scp", "cem+ipopt", "cma-es", "pa=ipopt,ea=cem",
                                    "pa=cem,ea=scp"])
@pytest.mark.parametrize("escorts", ["bicycle", "unicycle"])
def test_every_solver_runs_a_bicycle_pa(solver, escorts):
    cfg = with_robots(small_config("se", 1, time_limit=4.0), "bicycle", escorts)
    r = run_episode(cfg, DecentralisedTeam(solver))
    _check_record(r, cfg)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_with_bicycles_centralised(method):
    cfg = with_robots(small_config(method, 0 if method == BLIND else 2, time_limit=3.0))
    r = run_episode(cfg, CentralisedIpopt())
    _check_record(r, cfg)
    assert all(s["success"] for step in r.plan_stats for s in step if s["status"] != "inactive")


def test_bicycles_in_separate_processes_give_the_in_process_episode():
    cfg = with_robots(small_config("se", 1, time_limit=3.0))
    a, b = run_episode(cfg, DecentralisedTeam("cem")), run_episode(cfg, ProcessTeam("cem"))
    assert np.array_equal(np.asarray(a.poses), np.asarray(b.poses))
    assert np.array_equal(np.asarray(a.speeds), np.asarray(b.speeds))


def _smooth_bicycle_problem(T=6):
    """A bicycle PA alone with no objects, its goal ahead and to the left beyond its reach
    in the horizon, starting slow:
    a smooth reward (reach term only) whose optimum accelerates and steers.  The top speed
    is out of reach within the horizon: where the speed saturates inside a step the
    sampler's rollout (clipped piecewise) and the gradient solvers' (bounded at the nodes)
    are different models by design."""
    cfg = Config(method="blind", escorts=0, seed=0).replace(
        robots=replace(Config().robots, pa=Robot(model="bicycle", v_start=0.5, v_max=30.0)),
        planner=replace(Config().planner, horizon=T), solvers=Solvers(cem=Cem(samples=2000, elites=100)))
    cfg = cfg.replace(scenario=replace(cfg.scenario, n_objects=0, goal=(60.0, 80.0)))
    team = Team.from_config(cfg)
    ctx = PlanningContext(cfg, team, team.starts, Belief(np.zeros((0, 2)), np.zeros(0)), (True,))
    return cfg, ctx


def test_ipopt_and_cem_agree_on_a_smooth_bicycle_problem():
    cfg, ctx = _smooth_bicycle_problem()
    model, T = ctx.team.models[0], cfg.planner.horizon
    score = ctx.objective(0).condition({})
    cem = GaussianCEM(mean=np.zeros((T, 2)), std=np.repeat(0.5 * model.half_range[None], T, 0), lower=model.lower,
                      upper=model.upper, samples=2000, elites=100, min_std=1e-7, rng=np.random.default_rng(0),
                      scale=model.half_range)
    cem.iterate(score, 120)
    ipopt = make_solver("ipopt", cfg, np.random.default_rng(0))
    ipopt.start(ctx, 0, None)
    ipopt.improve({})
    plan = ipopt.finish()
    assert plan.stats["success"]
    r_ipopt, r_cem = float(score(plan.controls[None])[0]), float(score(cem.mean[None])[0])
    assert abs(r_ipopt - r_cem) < 1e-3 * max(1.0, abs(r_ipopt))
    P_i, P_c = ctx.positions(0, plan.controls[None])[0], ctx.positions(0, cem.mean[None])[0]
    assert np.abs(P_i - P_c).max() < 0.1  # m: the sampler's last few centimetres
    assert np.abs(plan.controls[0] - cem.mean[0]).max() < 0.02  # the first control: acceleration and steering
    # IPOPT kept the speed within [0, v_max] at every node
    X = model.rollout(ctx.states[0], plan.controls[None], cfg.dynamics.dt)[0]
    assert X[:, 3].min() >= -1e-6 and X[:, 3].max() <= model.v_max + 1e-6


def _custom_robot(tmp_path) -> Robot:
    spec = importlib.util.spec_from_file_location("custom_robot", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.robot_config(tmp_path / "speed_unicycle.casadi")


@pytest.mark.parametrize("solver", ["cem", "ipopt", "cem+ipopt"])
def test_a_robot_given_only_as_a_casadi_step_runs_closed_loop(tmp_path, solver):
    cfg = small_config("se", 1, time_limit=4.0)
    cfg = cfg.replace(robots=replace(cfg.robots, pa=_custom_robot(tmp_path)))
    r = run_episode(cfg, DecentralisedTeam({"pa": solver, "ea": "cem"}))
    _check_record(r, cfg)
    assert all(s["success"] for step in r.plan_stats for s in step)
    assert np.all(np.asarray(r.speeds)[:, 0] <= 2.0 + 1e-9)

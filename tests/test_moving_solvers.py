"""Every solver plans on a moving belief (docs/model.md, Moving objects).

The gradient solvers' symbolic rewards (:mod:`escortopt.solvers.symbolic_reward`, the centralised
problem of :mod:`escortopt.solvers.joint`) are the numpy reference objective (``ctx.objective``)
on a motion-aware belief: equal to 1e-9 for the PA, and for the escorts where the smooth
range indicator is saturated (a sharpness of 1000/m and no pose within 0.1 m of a range
edge).  Then a short moving episode with every solver records the tracks.
"""

import casadi as ca
import numpy as np
import pytest

from escortopt import Belief, PlanningContext, Team, environment, run_episode
from escortopt.params import Objects, Planner, Scenario
from escortopt.solvers import CENTRALISED, DecentralisedTeam, ProcessTeam, team_planner
from escortopt.solvers.joint import CentralisedIpopt, joint_reward
from escortopt.solvers.symbolic_reward import (
    parametrised_reward,
    reference_reward,
    reward_key,
    reward_values,
    state_reward,
    vec,
)

from .conftest import small_config

T = 6
SHARP = 1000.0
CV = Objects(motion="cv", v_obj=1.0, q=0.05)


OBJECTS = ((22.0, 48.0), (28.0, 55.0), (33.0, 44.0), (26.0, 38.0))


def moving_context(method="se", escorts=2, seed=3):
    """A motion-aware belief with velocities and correlated C near the escorts' paths."""
    cfg = small_config(method, escorts, seed=seed, objects=CV, scenario=Scenario(objects=OBJECTS))
    cfg = cfg.replace(planner=Planner(horizon=T, rounds=2))
    _, prior = environment(cfg)
    rng = np.random.default_rng(seed)
    N = len(prior.info)
    pp, vv = 1.0 / prior.info, rng.uniform(0.05, 0.3, N)
    C = np.stack([pp, rng.uniform(-0.5, 0.5, N) * np.sqrt(pp * vv), vv], -1)
    belief = Belief(mean=prior.mean, info=1.0 / C[:, 0], velocity=rng.uniform(-1, 1, (N, 2)), C=C)
    assert belief.moving
    team = Team.from_config(cfg)
    states = [x.copy() for x in team.starts]
    for j, r in enumerate(team.escorts):
        states[r] = np.array([15.0, 45.0 + 10.0 * j, 0.2 - 0.4 * j])
    return PlanningContext(cfg, team, tuple(states), belief, (True,) * len(team))


def random_plans(ctx, seed=1):
    """Every robot's plan (mean, std), the first draw from ``seed`` on whose escort poses
    the smooth indicator is saturated (:func:`saturated`)."""
    rng = np.random.default_rng(seed)
    for _ in range(100):
        plans = {r: (rng.uniform(-0.5, 0.5, (T, m.nu)), np.full((T, m.nu), 0.1)) for r, m in enumerate(ctx.team.models)}
        if saturated(ctx, plans):
            return plans
    raise AssertionError("no plan away from every range edge")


def saturated(ctx, plans):
    """Whether no escort pose is within 0.1 m of the range of any object's moving mean."""
    tr = ctx.track(ctx.belief)
    R = ctx.config.sensor.range
    for e in ctx.team.escorts:
        P = ctx.positions(e, plans[e][0][None])[0]  # (T, 2)
        if np.abs(np.linalg.norm(P[:, None, :] - tr.mean, axis=-1) - R).min() < 0.1:
            return False
    return True


def state_value(ctx, robot, p, U):
    """The iLQR form (the reward of the own states) at the rollout of U."""
    sr = state_reward(reward_key(ctx, robot))
    X = np.asarray(ctx.team.models[robot].rollout(ctx.states[robot], U[None], ctx.config.dynamics.dt))[0, 1:].T
    return float(ca.Function("f", [sr.X, sr.p], [sr.expr])(X, p))


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
def test_the_gradient_solvers_reward_is_the_reference_on_a_moving_belief(method):
    ctx = moving_context(method)
    plans = random_plans(ctx)
    for robot in (0, *ctx.team.escorts):
        key = reward_key(ctx, robot)
        assert key.moving
        pr = parametrised_reward(key)
        others = {o: plans[o] for o in plans if o != robot}
        p = pr.pack(reward_values(ctx, robot, others, SHARP))
        U = plans[robot][0]
        ref = reference_reward(ctx, robot, others, U)
        assert pr.value(vec(U), p) == pytest.approx(ref, rel=1e-9, abs=1e-9), robot
        assert state_value(ctx, robot, p, U) == pytest.approx(ref, rel=1e-9, abs=1e-9), robot
        if robot != 0:
            assert abs(ref) > 1e-3  # the escorts look: not vacuous


@pytest.mark.parametrize("method", ["se", "mi-ucb"])
def test_the_centralised_objective_is_the_reference_on_a_moving_belief(method):
    ctx = moving_context(method)
    plans = random_plans(ctx, seed=2)
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    planner.sharpness = SHARP
    key, robots, p = planner.problem(ctx)
    assert key.moving
    jp = joint_reward(key)
    x = np.concatenate([vec(plans[r][0]) for r in robots])
    got = float(ca.Function("f", [jp.x, jp.p], [jp.expr])(x, p))
    e = ctx.team.escorts[0]
    ref = reference_reward(ctx, 0, {}, plans[0][0]) + \
        reference_reward(ctx, e, {o: plans[o] for o in plans if o != e}, plans[e][0])
    assert got == pytest.approx(ref, rel=1e-9, abs=1e-9)


# ---------------------------------------------------------------- every solver's episode

SOLVERS = ["ipopt", "scp", "ilqr", "cem+ipopt", "cem+ilqr", "cem", "icem", "mppi", "predictive-sampling", "cma-es",
           CENTRALISED]


def moving_episode_config(method="se", escorts=1):
    cfg = small_config(method, escorts, time_limit=3.0, objects=CV, scenario=Scenario(n_objects=6))
    return cfg.replace(planner=Planner(horizon=T, rounds=2))


def check_tracks(result, cfg):
    steps = len(result.true_positions)
    assert steps >= 1 and len(result.belief_C) == steps
    N = cfg.scenario.n_objects
    assert all(np.shape(p) == (N, 2) for p in result.true_positions)
    assert all(np.shape(c) == (N, 3) for c in result.belief_C)
    assert not np.allclose(result.true_positions[0], result.true_positions[-1])  # the objects moved
    record = result.to_dict()["record"]
    assert len(record["true_positions"]) == len(record["belief_C"]) == steps


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_runs_a_moving_episode(solver):
    cfg = moving_episode_config()
    assert cfg.moving_belief
    result = run_episode(cfg, team_planner(solver))
    check_tracks(result, cfg)


@pytest.mark.slow
def test_separate_processes_run_a_moving_episode():
    cfg = moving_episode_config()
    planner = ProcessTeam("ipopt")
    try:
        result = run_episode(cfg, planner)
    finally:
        planner.close()
    check_tracks(result, cfg)
    same = run_episode(cfg, DecentralisedTeam("ipopt"))
    np.testing.assert_array_equal(np.asarray(result.belief_C), np.asarray(same.belief_C))


@pytest.mark.parametrize("solver", ["ipopt", "scp", "ilqr"])
def test_a_gradient_pa_dodges_an_object_that_moves_into_its_path(solver):
    """An object 10 m beside the PA's straight line, heading across it at 1 m/s, meets the
    PA (2 m/s) where the line crosses its path at t = 10 s: planned on the moving belief,
    the PA leaves the line; planned on the same belief without its velocity (the static
    snapshot) it does not, and its plan scores lower on the moving reference."""
    H = 12
    cfg = small_config("blind", 0, time_limit=3.0, objects=CV, scenario=Scenario(objects=((30.0, 40.0),)))
    cfg = cfg.replace(planner=Planner(horizon=H, rounds=2))
    team = Team.from_config(cfg)
    moving = Belief(mean=np.array([[30.0, 40.0]]), info=np.array([1.0]), velocity=np.array([[0.0, 1.0]]),
                    C=np.array([[1.0, 0.0, 0.01]]))
    static = Belief(mean=moving.mean, info=moving.info)
    ctx_m = PlanningContext(cfg, team, team.starts, moving, (True,))
    ctx_s = PlanningContext(cfg, team, team.starts, static, (True,))
    plans = {}
    for name, ctx in (("moving", ctx_m), ("static", ctx_s)):
        planner = DecentralisedTeam(solver)
        planner.reset(team, cfg, np.random.SeedSequence(0))
        plans[name] = planner.plan(ctx).controls[0]

    def score(U):
        return reference_reward(ctx_m, 0, {}, U)
    offset = {n: np.abs(ctx_m.positions(0, U[None])[0, :, 1] - 50.0).max() for n, U in plans.items()}
    assert offset["static"] < 1.0 < offset["moving"]
    assert score(plans["moving"]) > score(plans["static"]) + 0.1


def test_a_bicycle_team_runs_a_moving_episode():
    """The moving rewards compose with any robot model's rollout (a bicycle PA and escort)."""
    from escortopt.params import Robot, Robots

    cfg = moving_episode_config().replace(robots=Robots(pa=Robot(model="bicycle"),
                                                        ea=Robot(model="bicycle", speed=4.0)))
    result = run_episode(cfg, team_planner("ipopt"))
    check_tracks(result, cfg)
    assert all(s["success"] for step in result.plan_stats for s in step)

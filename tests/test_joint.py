"""The centralised IPOPT planner (escortopt.solvers.joint): its objective is the sum of the PA and
escort rewards of escortopt.symbolic, a lone PA gets the decentralised IPOPT plan, it
drives an episode, and a failed solve falls back to the shifted plans, recorded.
Horizons are short (T = 8) to keep the CasADi builds quick."""

import dataclasses
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from escortopt import Config, PlanningContext, Team, environment, run_episode, symbolic
from escortopt.params import Planner, Task
from escortopt.solvers import CentralisedIpopt
from escortopt.solvers.ipopt_mpc import IpoptSolver
from escortopt.solvers.joint import JointKey, joint_reward
from escortopt.solvers.symbolic_reward import vec

T = 8


def with_ipopt(cfg, **settings):
    """cfg with [solvers.ipopt] settings changed."""
    return cfg.replace(solvers=cfg.solvers.replace(ipopt=replace(cfg.solvers.ipopt, **settings)))


def context(method="se", escorts=2, seed=3):
    cfg = Config(method=method, escorts=escorts, seed=seed, planner=Planner(horizon=T))
    team = Team.from_config(cfg)
    _, belief = environment(cfg)
    states = [x.copy() for x in team.starts]
    for j, r in enumerate(team.escorts):
        states[r] = np.array([25.0, 40.0 + 20.0 * j, 0.3 - 0.6 * j])
    return PlanningContext(cfg, team, tuple(states), belief, (True,) * len(team))


@pytest.mark.parametrize("method", ["se", "si", "mi-ucb"])
def test_joint_objective_is_the_pa_reward_plus_the_escort_reward(method):
    ctx = context(method)
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    key, robots, p = planner.problem(ctx)
    jp = joint_reward(key)
    f = ca.Function("f", [jp.x, jp.p], [jp.expr])
    # one turn rate per robot (unicycles: nu = 1), so robot j's vec'd (T, 1) plan is column j
    U = np.random.default_rng(1).uniform(-0.5, 0.5, (T, len(robots)))
    got = float(f(U.ravel(order="F"), p))
    cfg, dt, task = ctx.config, ctx.config.dynamics.dt, ctx.config.task
    pa_robot, ea_robot = cfg.robots.pa, cfg.robots.ea
    b = ctx.belief
    pa = float(symbolic.pa_reward(T, len(b.info))(
        x0=ctx.states[0], U=U[:, 0], mean=b.mean.T, variance=b.variance, goal=ctx.team.goals[0],
        speed=pa_robot.speed, dt=dt, u_max=pa_robot.u_max, P_O=task.p_obstacle, r_O=task.object_radius,
        r_D=task.reach_scale)["reward"])
    escorts = dict(x0_E=np.stack(ctx.states[1:], axis=1), U_E=U[:, 1:], mean=b.mean.T, info=b.info,
                   speed=ea_robot.speed, dt=dt, u_max=ea_robot.u_max, R_S=cfg.sensor.range,
                   sigma=cfg.sensor.noise_std, sharpness=2.0)
    if method == "mi-ucb":
        ea = symbolic.mi_ucb_reward(T, len(b.info), 2, "smooth")(**escorts)["reward"]
    else:
        X_A = np.asarray(symbolic.rollout(T)(ctx.states[0], U[:, 0], pa_robot.speed, dt, pa_robot.u_max))[:2, 1:]
        f_ea = symbolic.se_reward if method == "se" else symbolic.si_reward
        ea = f_ea(T, len(b.info), 2, "smooth")(X_A=X_A, P_O=task.p_obstacle, r_O=task.object_radius,
                                                 **escorts)["reward"]
    assert got == pytest.approx(pa + float(ea), rel=1e-12, abs=1e-12)


def test_a_lone_pa_gets_the_decentralised_ipopt_plan():
    ctx = context("blind", escorts=0)
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    plan = planner.plan(ctx)
    solver = IpoptSolver(with_ipopt(ctx.config, max_iter=200), np.random.default_rng(0))
    solver.start(ctx, 0, None)
    solver.improve({})
    alone = solver.finish()
    assert plan.stats[0]["success"] and alone.stats["success"]
    np.testing.assert_allclose(plan.controls[0], alone.controls, atol=1e-6)
    assert plan.stats[0]["reward"] == pytest.approx(alone.reward, rel=1e-9)


def test_joint_plan_beats_the_zero_plan_and_drives_an_episode():
    cfg = Config(method="se", escorts=2, seed=1, planner=Planner(horizon=T), task=Task(time_limit=3.0))
    result = run_episode(cfg, CentralisedIpopt())
    assert len(result.times) == 3
    stats = [s for step in result.plan_stats for s in step]
    assert all(s["solver"] == "centralised-ipopt" and s["success"] and s["time_s"] > 0 for s in stats), stats
    ctx = context("se")
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    key, robots, p = planner.problem(ctx)
    jp = joint_reward(key)
    f = ca.Function("f", [jp.x, jp.p], [jp.expr])
    plan = planner.plan(ctx)
    x = np.concatenate([vec(plan.controls[r]) for r in robots])
    assert plan.stats[0]["reward"] == pytest.approx(float(f(x, p)), rel=1e-12)
    assert plan.stats[0]["reward"] > float(f(np.zeros(T * len(robots)), p))


def test_a_failed_joint_solve_keeps_the_shifted_plans_and_says_so():
    ctx = context("se")
    ctx = dataclasses.replace(ctx, config=with_ipopt(ctx.config, centralised_max_iter=1))  # too few to converge
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    previous = np.random.default_rng(2).uniform(-0.3, 0.3, (3, T))
    planner.previous = [u[:, None].copy() for u in previous]  # each robot's previous plan (T, nu)
    plan = planner.plan(ctx)
    assert all(not s["success"] and s["fallback"] == "previous plan shifted" for s in plan.stats)
    assert all(s["status"] == "Maximum_Iterations_Exceeded" for s in plan.stats)
    controls = np.stack(plan.controls)  # (R, T, nu)
    assert controls.shape == (3, T, 1)
    np.testing.assert_array_equal(controls[:, :-1, 0], previous[:, 1:])
    np.testing.assert_array_equal(np.stack(plan.first)[:, 0], previous[:, 1])


def test_a_principal_that_has_arrived_drops_out():
    ctx = context("se")
    ctx = PlanningContext(ctx.config, ctx.team, ctx.states, ctx.belief, (False, True, True))
    planner = CentralisedIpopt()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    key, robots, _ = planner.problem(ctx)
    assert key.n_principals == 0 and robots == [1, 2]
    plan = planner.plan(ctx)
    assert plan.stats[0]["status"] == "inactive" and np.all(plan.controls[0] == 0)


def test_options_are_checked():
    ctx = context("se")
    for settings, field in (({"centralised_max_iter": -1}, "max_iter"), ({"sharpness": 0.0}, "sharpness")):
        with pytest.raises(ValueError, match=f"solvers.ipopt.*{field}"):
            CentralisedIpopt().reset(ctx.team, with_ipopt(ctx.config, **settings), np.random.SeedSequence(0))
    with pytest.raises(ValueError, match="escort method"):
        joint_reward(JointKey("entropy", T, 3, 1, 1))


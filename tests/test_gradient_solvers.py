"""The gradient solvers (IPOPT MPC, SCP): they improve known rewards, agree with CEM,
report failures honestly and are built once.

Every reward is scored on the numpy reference objective (``ctx.objective(r)``, hard range
indicator), never on the solver's own smooth model.  Horizons are short (T = 8-10) to
keep the CasADi build times low.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from escortopt import Belief, Config, PlanningContext, Team, environment, run_episode, symbolic
from escortopt.methods import ESCORT_METHODS
from escortopt.params import Planner, Scenario, Task
from escortopt.solvers import DecentralisedTeam, make_solver, register
from escortopt.solvers.cem import cem_maximise
from escortopt.solvers.ipopt_mpc import IpoptSolver
from escortopt.solvers.scp import SCPSolver
from escortopt.solvers.symbolic_reward import RewardKey, model_key, parametrised_reward, reward_key, reward_values, vec

T = 10
SOLVER_NAMES = ["ipopt", "scp"]


def pa_context(objects, heading, horizon=T):
    """A lone PA (blind method) at (10, 50) with the given heading, on the objects' prior."""
    cfg = Config(method="blind", escorts=0, seed=0,
                 scenario=Scenario(objects=objects, start_heading=heading), planner=Planner(horizon=horizon))
    _, belief = environment(cfg)
    team = Team.from_config(cfg)
    return PlanningContext(cfg, team, team.starts, belief, (True,)), belief


def pa_reference(ctx, U):
    """The numpy reference PA reward of the plans U (K, T, nu), or of one plan (T, nu)."""
    U = np.asarray(U, dtype=float)
    return ctx.objective(0).condition({})(U[None] if U.ndim == 2 else U)


def with_settings(cfg, solver, **settings):
    """cfg with [solvers.<solver>] settings changed ('ipopt' or 'scp')."""
    return cfg.replace(solvers=cfg.solvers.replace(**{solver: replace(getattr(cfg.solvers, solver), **settings)}))


def plan_alone(name, ctx, robot=0, previous=None, others=None, **settings):
    """One step of solver ``name`` for ``robot``; ``settings`` go to [solvers.<name>]."""
    cls = {"ipopt": IpoptSolver, "scp": SCPSolver}[name]
    solver = cls(with_settings(ctx.config, name, **settings), np.random.default_rng(0))
    solver.start(ctx, robot, previous)
    H = ctx.config.planner.horizon
    others = others or {o: (np.zeros((H, 1)), np.full((H, 1), 0.01)) for o in range(len(ctx.team)) if o != robot}
    solver.improve(others)
    return solver, solver.finish()


# ------------------------------------------------------------- (a) improvement from a poor start

@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_pa_reward_improves_from_a_start_pointing_away_from_the_goal(name):
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi)  # heading -x, goal is at +x
    _solver, plan = plan_alone(name, ctx)
    before, after = pa_reference(ctx, np.zeros((T, 1)))[0], pa_reference(ctx, plan.controls)[0]
    assert plan.stats["success"], plan.stats
    assert plan.controls.shape == (T, 1) and plan.first.shape == (1,)
    assert after > before + 5.0  # turning towards the goal is worth many nats
    assert np.abs(plan.controls).max() <= ctx.config.robots.pa.u_max + 1e-12
    np.testing.assert_array_equal(plan.first, plan.controls[0])
    # the PA reward has no indicator: the solver's reward is the reference reward
    assert plan.reward == pytest.approx(after, rel=1e-9, abs=1e-9)
    assert plan.stats["hard_reward"] == pytest.approx(after, rel=1e-9, abs=1e-9)
    assert plan.stats["iterations"] > 0 and plan.stats["improvement"] > 5.0


def test_scp_escapes_the_saddle_of_a_pa_pointing_exactly_away_from_its_goal():
    # two objects mirrored about the PA's line: turning left or right is worth the same, so
    # the gradient at U = 0 vanishes (to rounding) and only the curvature shows the way out
    cfg = Config(method="blind", escorts=0, scenario=Scenario(start_heading=math.pi), planner=Planner(horizon=T))
    team = Team.from_config(cfg)
    belief = Belief(mean=np.array([[40.0, 60.0], [40.0, 40.0]]), info=np.full(2, 1 / 25))
    ctx = PlanningContext(cfg, team, team.starts, belief, (True,))
    _, plan = plan_alone("scp", ctx)
    assert plan.stats["start_gradient"] < 1e-9
    assert plan.stats["success"] and plan.stats["saddle_escapes"] >= 1
    assert pa_reference(ctx, plan.controls)[0] > pa_reference(ctx, np.zeros((T, 1)))[0] + 5.0
    _, first_order = plan_alone("scp", ctx, model="first")  # no curvature: it stays at the saddle
    assert first_order.stats["success"] and first_order.stats["improvement"] < 1e-9


# ------------------------------------------------------------- (b) IPOPT agrees with CEM

def test_ipopt_and_cem_agree_on_a_smooth_single_robot_problem():
    # one far object: the reward is smooth and unimodal in the turn; heading +y, the PA must
    # turn right towards the goal
    ctx, _ = pa_context(((60.0, 90.0),), heading=math.pi / 2)
    _, plan = plan_alone("ipopt", ctx)
    u_max = ctx.config.robots.pa.u_max
    cem = cem_maximise(lambda U: pa_reference(ctx, U[..., None]), T, np.random.default_rng(0), std=0.3, bound=u_max,
                       samples=400, elites=40, iterations=80, min_std=1e-5)
    r_ipopt, r_cem = pa_reference(ctx, plan.controls)[0], cem.best_reward
    # IPOPT finds the (local = global) optimum; CEM gets within 1e-3 relative of it, never above
    assert r_ipopt >= r_cem - 1e-6 * abs(r_ipopt)
    assert abs(r_ipopt - r_cem) <= 1e-3 * abs(r_ipopt)
    # the applied control agrees; the tail of the horizon barely matters and may differ
    assert abs(plan.first[0] - cem.mean[0]) < 0.02


def test_scp_reaches_the_ipopt_optimum():
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi / 2)
    _, p_ipopt = plan_alone("ipopt", ctx)
    _, p_scp = plan_alone("scp", ctx)
    assert p_scp.stats["success"] and p_scp.stats["accepted"] > 0
    assert p_scp.reward == pytest.approx(p_ipopt.reward, rel=1e-6)


# ------------------------------------------------------------- (c) a forced failure in closed loop

@register("test-ipopt-1-iteration")
class OneIterationIpopt(IpoptSolver):
    """IPOPT that may take one iteration only: it fails on any problem that is not trivial."""

    def __init__(self, config, rng):
        super().__init__(with_settings(config, "ipopt", max_iter=1), rng)


def test_forced_ipopt_failure_is_survived_and_recorded():
    cfg = Config(method="se", escorts=1, seed=0, planner=Planner(horizon=8), task=Task(time_limit=4.0))
    r = run_episode(cfg, DecentralisedTeam({"pa": "test-ipopt-1-iteration", "ea": "ipopt"}))
    assert len(r.times) == 4  # the episode went on to its time limit
    pa_stats = [step[0] for step in r.plan_stats]
    assert all(s["solver"] == "test-ipopt-1-iteration" for s in pa_stats)
    assert all(not s["success"] and s["status"] == "Maximum_Iterations_Exceeded" for s in pa_stats)
    assert all(s["fallback"] == "previous plan shifted" for s in pa_stats)
    assert all(step[1]["success"] and step[1]["solver"] == "ipopt" for step in r.plan_stats)
    # the fallback is the shifted previous plan: zeros here, since there never was a plan
    assert np.all(np.asarray(r.controls)[:, 0] == 0.0)
    assert r.to_dict()["solver_failures"] == len(r.times)


@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_gradient_solvers_drive_a_short_episode(name):
    cfg = Config(method="mi-ucb", escorts=2, seed=1, planner=Planner(horizon=8), task=Task(time_limit=3.0))
    r = run_episode(cfg, DecentralisedTeam(name))
    assert len(r.times) == 3
    stats = [s for step in r.plan_stats for s in step]
    assert all(s["solver"] == name and s["success"] for s in stats), stats
    assert all(np.isfinite(s["hard_reward"]) and s["time_s"] > 0 for s in stats)


# ------------------------------------------------------------- (d) escorts

def escort_context(method, objects=((22.0, 51.0),), escort_state=(10.0, 38.0, 0.0)):
    """One PA flying +x along y = 50 and one escort (heading +x, 12 m below the PA's path)."""
    cfg = Config(method=method, escorts=1, seed=0, scenario=Scenario(objects=objects),
                 planner=Planner(horizon=T))
    team = Team.from_config(cfg)
    states = (np.array([10.0, 50.0, 0.0]), np.array(escort_state, float))
    belief = Belief(mean=np.array(objects, float), info=np.full(len(objects), 1 / 25))
    return PlanningContext(cfg, team, states, belief, (True, True))


@pytest.mark.parametrize("method", ["se", "mi-ucb"])
def test_escort_ipopt_improves_the_hard_reward_over_the_zero_plan(method):
    # the object is 1 m off the PA's path, which it reaches at t = 6 s; flying straight the
    # escort passes it at 13 m, out of range (10 m): the zero plan measures nothing, and only
    # the smooth indicator sees the object
    ctx = escort_context(method)
    others = {0: (np.zeros((T, 1)), np.full((T, 1), 0.01))}
    objective = ctx.objective(1).condition({o: others[o][0][None] for o in ctx.objective(1).others})
    zero = objective(np.zeros((1, T, 1)))[0]
    solver, plan = plan_alone("ipopt", ctx, robot=1, others=others)
    assert zero == 0.0  # no measurement predicted, no reward
    assert plan.stats["success"] and plan.stats["iterations"] > 0
    assert plan.stats["hard_reward"] == pytest.approx(objective(plan.controls[None])[0], rel=1e-12)
    assert plan.stats["hard_reward"] > zero + 0.1
    assert plan.reward > solver.problem.value(np.zeros(T), solver.p)


def test_escort_reward_sums_over_the_active_principals_only():
    cfg = Config(method="se", escorts=2, scenario=Scenario(n_principals=2), planner=Planner(horizon=T))
    team = Team.from_config(cfg)
    _, belief = environment(cfg)
    for active, A in (((True, True, True, True), 2), ((False, True, True, True), 1)):
        ctx = PlanningContext(cfg, team, team.starts, belief, active)
        assert reward_key(ctx, 2) == RewardKey("se", T, 20, n_escorts=2, n_principals=A,
                                               model_key=model_key(team.models[2]))
        others = {o: (np.full((T, 1), 0.1 * o), np.full((T, 1), 0.01)) for o in range(4) if o != 2}
        _, plan = plan_alone("ipopt", ctx, robot=2, others=others)
        assert plan.stats["success"]
        # the solver's reward is the whole symbolic SE reward, summed over the active PAs, each
        # flying its broadcast plan from its own state
        se = symbolic.se_reward(T, 20, 2, "smooth")
        dt, pa_robot, ea_robot = cfg.dynamics.dt, cfg.robots.pa, cfg.robots.ea
        total = 0.0
        for pa in (0, 1)[2 - A:]:
            X_A = symbolic.rollout(T)(ctx.states[pa], others[pa][0][:, 0], pa_robot.speed, dt, pa_robot.u_max)[:2, 1:]
            total += float(se(X_A=X_A, x0_E=np.stack(ctx.states[2:], axis=1),
                              U_E=np.stack([plan.controls[:, 0], others[3][0][:, 0]], axis=1),
                              mean=belief.mean.T, info=belief.info, speed=ea_robot.speed, dt=dt, u_max=ea_robot.u_max,
                              R_S=cfg.sensor.range, sigma=cfg.sensor.noise_std, P_O=cfg.task.p_obstacle,
                              r_O=cfg.task.object_radius, sharpness=2.0)["reward"])
        assert plan.reward == pytest.approx(total, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_escort_far_from_every_object_reports_its_start_point_honestly(name):
    ctx = escort_context("se", objects=((35.0, 95.0),), escort_state=(10.0, 10.0, 0.0))
    _, plan = plan_alone(name, ctx, robot=1)
    assert plan.stats["success"]  # converged: nothing to gain
    assert plan.stats["start_gradient"] < 1e-100 and plan.stats["improvement"] == 0.0
    np.testing.assert_array_equal(plan.controls, np.zeros((T, 1)))


@pytest.mark.parametrize("method", ESCORT_METHODS)
def test_escort_with_a_far_object_still_solves(method):
    # poses ~90 m from an object mean: the smooth indicator's derivative must stay finite there
    # (1 / (1 + exp(-x)) overflowed to inf / inf = NaN and IPOPT stopped with
    # Invalid_Number_Detected; escortopt.symbolic writes the logistic with tanh)
    ctx = escort_context(method, objects=((22.0, 51.0), (98.0, 95.0)))
    solver, plan = plan_alone("ipopt", ctx, robot=1)
    _, grad = solver.problem.gradient(vec(plan.controls), solver.p)
    assert np.all(np.isfinite(np.asarray(grad)))
    assert np.all(np.isfinite(np.asarray(solver.problem.hessian(vec(plan.controls), solver.p))))
    assert plan.stats["success"], plan.stats
    assert plan.stats["improvement"] > 0


# ------------------------------------------------------------- (e) built once

def test_scp_subproblem_is_dpp_and_compiled_once(monkeypatch):
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi)
    solver = SCPSolver(ctx.config, np.random.default_rng(0))
    solver.start(ctx, 0, None)  # the subproblem is built for the robot's model (its size) here
    problem = solver.problem
    assert problem.is_dpp()
    chains = []
    original = problem._construct_chain  # cvxpy compiles (builds its solving chain) here
    monkeypatch.setattr(problem, "_construct_chain", lambda *a, **k: chains.append(1) or original(*a, **k))
    previous = None
    for _ in range(3):  # three receding-horizon steps, many SCP iterations each
        solver.start(ctx, 0, previous)
        solver.improve({})
        plan = solver.finish()
        previous = plan.controls
    assert solver.problem is problem
    assert solver.qp_solves > 1 and len(chains) == 1
    param_prog = problem._cache.param_prog
    solver.start(ctx, 0, None)
    solver.improve({})
    assert problem._cache.param_prog is param_prog  # the compiled program was re-used


def test_ipopt_nlpsol_is_built_once_per_problem_size():
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi)
    a, _ = plan_alone("ipopt", ctx)
    b, _ = plan_alone("ipopt", ctx)
    a.start(ctx, 0, np.full((T, 1), 0.1))
    assert a.nlpsol is b.nlpsol
    other, _ = pa_context(((25.0, 55.0),), heading=math.pi)  # N = 1: another size
    c, _ = plan_alone("ipopt", other)
    assert c.nlpsol is not a.nlpsol
    assert reward_key(ctx, 0) == RewardKey("pa", T, 2, model_key=model_key(ctx.team.models[0]))


class _RecordingSolver:
    """A solver's shared nlpsol, recording the start point x0 of each call."""

    def __init__(self, nlpsol):
        self.nlpsol, self.x0 = nlpsol, []

    def __call__(self, **args):
        self.x0.append(np.asarray(args["x0"], dtype=float).copy())
        return self.nlpsol(**args)

    def stats(self):
        return self.nlpsol.stats()


def test_warm_start_is_the_shifted_previous_plan():
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi)
    previous = np.linspace(-0.5, 0.5, T)[:, None]
    for before, start in ((None, np.zeros((T, 1))), (previous, np.append(previous[1:, 0], 0.0)[:, None])):
        solver = IpoptSolver(ctx.config, np.random.default_rng(0))
        solver.start(ctx, 0, before)
        np.testing.assert_array_equal(solver.U_start, start)
        solver.nlpsol = spy = _RecordingSolver(solver.nlpsol)
        solver.improve({})
        assert len(spy.x0) == 1
        np.testing.assert_array_equal(spy.x0[0], vec(start))  # IPOPT's x0 was the shift


def test_solvers_are_registered_and_options_checked():
    cfg = Config(method="blind", escorts=0)
    assert isinstance(make_solver("ipopt", cfg, np.random.default_rng(0)), IpoptSolver)
    assert isinstance(make_solver("scp", cfg, np.random.default_rng(0)), SCPSolver)
    with pytest.raises(ValueError, match=r"solvers\.ipopt\.sharpness"):
        IpoptSolver(with_settings(cfg, "ipopt", sharpness=0.0), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"solvers\.scp\.model"):
        SCPSolver(with_settings(cfg, "scp", model="third"), np.random.default_rng(0))
    # the parameters are laid out as documented
    ctx, belief = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=0.0)
    pr = parametrised_reward(reward_key(ctx, 0))
    p = pr.pack(reward_values(ctx, 0, {}, 2.0))
    assert [name for name, _ in pr.layout] == ["x0", "mean", "variance", "goal", "dt", "model", "P_O", "r_O", "r_D"]
    assert p.shape == (pr.n_params,) == (3 + 4 + 2 + 2 + 1 + 2 + 3,)
    np.testing.assert_array_equal(p[3:7], belief.mean.T.ravel(order="F"))
    np.testing.assert_array_equal(p[12:14], [cfg.robots.pa.speed, cfg.robots.pa.u_max])  # the unicycle's model block


def test_ipopt_restarts_leave_the_basin_of_the_previous_plan():
    # an object on the PA's line with two more above it: passing below is the better basin,
    # but a previous plan turning up (left) warm-starts IPOPT in the upper one
    cfg = Config(method="blind", escorts=0, planner=Planner(horizon=T))
    team = Team.from_config(cfg)
    belief = Belief(mean=np.array([[20.0, 50.0], [22.0, 56.0]]), info=np.full(2, 1 / 0.5))
    ctx = PlanningContext(cfg, team, team.starts, belief, (True,))
    previous = np.full((T, 1), 0.3)
    _, warm = plan_alone("ipopt", ctx, previous=previous)
    _, restarted = plan_alone("ipopt", ctx, previous=previous, restarts=8)
    assert warm.stats["success"] and restarted.stats["success"]
    assert warm.stats["solves"] == 1 and restarted.stats["solves"] == 9
    assert restarted.stats["iterations"] > warm.stats["iterations"]  # summed over the nine solves
    assert warm.first[0] > 0.5 and restarted.first[0] < -0.5  # up against down
    assert pa_reference(ctx, restarted.controls)[0] > pa_reference(ctx, warm.controls)[0] + 2.0
    # without a better basin the restarts change nothing: the warm start's optimum is kept
    _, again = plan_alone("ipopt", ctx, previous=restarted.controls, restarts=8)
    np.testing.assert_allclose(again.controls, restarted.controls, atol=1e-6)

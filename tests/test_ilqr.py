"""Control-limited iLQR / DDP (escortopt.solvers.ilqr): the core against Riccati, a box QP and a
finite-difference Newton step; the robot solver against IPOPT's optimum; closed loop from
the command line; bad settings refused.

The core is tested on problems built from plain callables (:class:`CallableProblem`),
independently of the escort problem.  Horizons are short (T = 6-10) to keep CasADi's
build times low.
"""

import itertools
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from escortopt import Belief, Config, PlanningContext, Team, run_episode
from escortopt.params import ConfigError, Planner, Task, load_config
from escortopt.solvers import DecentralisedTeam, make_solver, register
from escortopt.solvers import ilqr as ilqr_module
from escortopt.solvers.ilqr import CallableProblem, IlqrSolver, built_functions, ilqr
from escortopt.solvers.ilqr import problem as ilqr_problem
from escortopt.solvers.ilqr.settings import Ilqr
from escortopt.studies.cli import main
from tests.oracles.ilqr import backward_pass, box_qp, reduced_gradient

from .test_bicycle_solvers import _smooth_bicycle_problem
from .test_gradient_solvers import T, escort_context, pa_context, plan_alone, with_settings

EXACT = Ilqr(mu_init=0.0, tol=1e-12, max_iter=1)  # one unregularised iteration


# ------------------------------------------------------------- linear-quadratic problems


def lq_problem(seed=0, T=6, nx=3, nu=2, lower=-np.inf, upper=np.inf):
    """x_{t+1} = A x + B u + c, J = sum_t 1/2 x'Qx + q'x + 1/2 u'Ru + x_T'Q_f x_T / 2, and its
    batch form x = Phi x0 + G U + h (for the reference solution)."""
    rng = np.random.default_rng(seed)
    A = np.eye(nx) + 0.3 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    c = 0.1 * rng.standard_normal(nx)
    M = rng.standard_normal((nx, nx))
    Q, R, q = M @ M.T + 0.1 * np.eye(nx), np.diag(rng.uniform(0.5, 2.0, nu)), rng.standard_normal(nx)
    x0 = rng.standard_normal(nx)

    def cost(X, U):
        return float(sum(0.5 * x @ Q @ x + q @ x for x in X) + sum(0.5 * u @ R @ u for u in U))

    def quadratic(X, U):
        return (X @ Q + q, np.repeat(Q[None], T + 1, 0), U @ R, np.repeat(R[None], T, 0), np.zeros((T, nu, nx)))

    problem = CallableProblem(x0, lambda x, u, t: A @ x + B @ u + c, lambda x, u, t: (A, B), cost, quadratic,
                              np.full((T, nu), lower), np.full((T, nu), upper),
                              second=lambda x, u, t: np.zeros((nx, nx + nu, nx + nu)))
    # the batch form: X_t = A^t x0 + sum_s<t A^(t-1-s) (B u_s + c)
    G, h = np.zeros((T + 1, nx, T * nu)), np.zeros((T + 1, nx))
    for t in range(1, T + 1):
        G[t] = A @ G[t - 1]
        G[t][:, (t - 1) * nu:t * nu] += B
        h[t] = A @ h[t - 1] + c
    Phi = np.array([np.linalg.matrix_power(A, t) for t in range(T + 1)])
    free = np.array([P @ x0 for P in Phi]) + h  # the states with U = 0
    H = sum(G[t].T @ Q @ G[t] for t in range(T + 1)) + np.kron(np.eye(T), R)
    g = sum(G[t].T @ (Q @ free[t] + q) for t in range(T + 1))
    return problem, H, g


def test_one_iteration_on_a_linear_quadratic_problem_is_the_riccati_solution():
    problem, H, g = lq_problem()
    U_star = np.linalg.solve(H, -g).reshape(6, 2)
    for ddp in (False, True):
        result = ilqr(problem, np.zeros((6, 2)), replace(EXACT, ddp=ddp))
        assert result.iterations == 1 and result.accepted == 1
        np.testing.assert_allclose(result.U, U_star, atol=1e-9, rtol=0)
    # and from any start: the quadratic model is exact
    result = ilqr(problem, np.random.default_rng(1).standard_normal((6, 2)), EXACT)
    np.testing.assert_allclose(result.U, U_star, atol=1e-9, rtol=0)
    # a second iteration finds it converged
    again = ilqr(problem, result.U, Ilqr(mu_init=0.0, tol=1e-9))
    assert again.converged and again.iterations == 0


def test_the_box_limits_hold_and_the_box_constrained_optimum_is_reached():
    problem, H, g = lq_problem(lower=-0.035, upper=0.02)
    result = ilqr(problem, np.zeros((6, 2)), Ilqr(tol=1e-10))
    assert result.converged, result.status
    U = result.U.ravel()
    assert U.min() >= -0.035 and U.max() <= 0.02
    assert np.sum((U <= -0.035) | (U >= 0.02)) >= 2  # the box is active: the unconstrained optimum lies outside it
    # the KKT conditions of the batch QP: the gradient vanishes on the free controls and points
    # outwards on the clamped ones
    grad = H @ U + g
    free = (U > -0.035) & (U < 0.02)
    assert np.abs(grad[free]).max() < 1e-8
    assert np.all(grad[U <= -0.035] >= -1e-8) and np.all(grad[U >= 0.02] <= 1e-8)


def test_box_qp_zeroes_the_clamped_rows_and_solves_the_free_ones():
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    g = np.array([-4.0, 1.0])  # unconstrained optimum (2.29, -2.14): x0 hits the upper bound 1
    qp = box_qp(H, g, np.array([-5.0, -5.0]), np.array([1.0, 5.0]))
    assert qp is not None
    np.testing.assert_allclose(qp.x, [1.0, -(1.0 + 0.5) / 1.0], atol=1e-12)
    np.testing.assert_array_equal(qp.free, [False, True])
    assert box_qp(-H, g, np.full(2, -1.0), np.full(2, 1.0)) is None  # not positive definite on the free set


# ------------------------------------------------------------- the compiled twins against the numpy reference


def _random_model(rng, T, nx, nu, ddp, definite=True):
    """Random derivatives (a positive definite cost curvature unless ``definite`` is False)."""
    def spd(n, lead=()):
        M = rng.standard_normal((*lead, n, n))
        return M @ np.swapaxes(M, -1, -2) + 0.1 * np.eye(n)
    f2 = None
    if ddp:
        S = rng.standard_normal((T, nx, nx + nu, nx + nu))
        f2 = 0.02 * (S + np.swapaxes(S, -1, -2))
    luu = spd(nu, (T,)) if definite else -spd(nu, (T,))
    return ilqr_module.Derivatives(np.eye(nx) + 0.3 * rng.standard_normal((T, nx, nx)),
                                   rng.standard_normal((T, nx, nu)), rng.standard_normal((T + 1, nx)),
                                   spd(nx, (T + 1,)), rng.standard_normal((T, nu)), luu,
                                   0.1 * rng.standard_normal((T, nu, nx)), f2)


@pytest.mark.parametrize("nu, ddp, bound, mu", [(1, True, 0.3, 0.0), (1, False, np.inf, 0.5), (2, True, 0.3, 0.0),
                                                (2, False, 0.2, 1e-3), (3, True, 0.25, 0.1), (3, True, np.inf, 0.0)])
def test_the_compiled_backward_pass_equals_the_numpy_reference(nu, ddp, bound, mu):
    rng = np.random.default_rng(nu * 10 + ddp)
    T, nx = 8, 3
    clamped = solved = 0
    for trial in range(5):
        d = _random_model(rng, T, nx, nu, ddp)
        U = rng.uniform(-0.1, 0.1, (T, nu))
        X = rng.standard_normal((T + 1, nx))
        lower, upper = np.full((T, nu), -bound), np.full((T, nu), bound)
        k_warm = rng.uniform(-0.2, 0.2, (T, nu)) if trial % 2 else np.zeros((T, nu))
        ref = backward_pass(d, X, U, lower, upper, mu, k_warm)
        got = ilqr_module.backward_pass_compiled(d, X, U, lower, upper, mu, k_warm)
        assert (got is None) == (ref is None)
        if ref is None or got is None:
            continue
        solved += 1
        np.testing.assert_allclose(got.k, ref.k, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got.K, ref.K, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got.dV, ref.dV, rtol=1e-10, atol=1e-12)
        clamped += int(np.sum(np.isclose(U + ref.k, lower) | np.isclose(U + ref.k, upper)))
        np.testing.assert_allclose(ilqr_module.reduced_gradient_compiled(d), reduced_gradient(d),
                                   rtol=1e-12, atol=1e-12)
    assert solved >= 3
    assert (clamped > 0) == np.isfinite(bound)  # the box QP's clamped path is exercised where there is a box
    # not positive definite on a free set: both fail
    d = _random_model(rng, T, nx, nu, ddp, definite=False)
    U, X = np.zeros((T, nu)), np.zeros((T + 1, nx))
    lower, upper = np.full((T, nu), -bound), np.full((T, nu), bound)
    assert backward_pass(d, X, U, lower, upper, 0.0, np.zeros((T, nu))) is None
    assert ilqr_module.backward_pass_compiled(d, X, U, lower, upper, 0.0, np.zeros((T, nu))) is None


@pytest.mark.parametrize("n", [2, 3, 5])
def test_the_compiled_box_qp_equals_the_numpy_reference(n):
    from escortopt.solvers.ilqr import kernels

    rng = np.random.default_rng(n)
    for _ in range(30):
        M = rng.standard_normal((n, n))
        H, g = M @ M.T + 0.05 * np.eye(n), 3 * rng.standard_normal(n)
        lower, upper = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
        x0 = rng.uniform(-1, 1, n)
        ref = box_qp(H, g, lower, upper, x0)
        x, free, L, idx = np.empty(n), np.empty(n, bool), np.zeros((n, n)), np.empty(n, np.int64)
        m = kernels.box_qp(H, g, lower, upper, x0, x, free, L, idx)
        assert ref is not None and m >= 0
        np.testing.assert_allclose(x, ref.x, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(free, ref.free)
        assert m == free.sum()
        if ref.chol is not None:
            np.testing.assert_allclose(L[:m, :m], ref.chol, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------- a nonlinear toy: the step against Newton's


def toy_problem(T=5):
    """A unicycle at speed 1 with one control (turn rate), cost sum |p_t - goal|^2 / 2 + r u^2 / 2."""
    goal, r, dt = np.array([3.0, 2.0]), 0.3, 0.5

    def step(x, u, t):
        return np.array([x[0] + dt * math.cos(x[2]), x[1] + dt * math.sin(x[2]), x[2] + dt * u[0]])

    def jac(x, u, t):
        fx = np.array([[1, 0, -dt * math.sin(x[2])], [0, 1, dt * math.cos(x[2])], [0, 0, 1]])
        return fx, np.array([[0.0], [0.0], [dt]])

    def second(x, u, t):
        f2 = np.zeros((3, 4, 4))
        f2[0, 2, 2], f2[1, 2, 2] = -dt * math.cos(x[2]), -dt * math.sin(x[2])
        return f2

    P = np.diag([1.0, 1.0, 0.0])

    def cost(X, U):
        return float(0.5 * np.sum((X[:, :2] - goal) ** 2) + 0.5 * r * np.sum(U**2))

    def quadratic(X, U):
        lx = np.zeros_like(X)
        lx[:, :2] = X[:, :2] - goal
        return lx, np.repeat(P[None], T + 1, 0), r * U, np.full((T, 1, 1), r), np.zeros((T, 1, 3))

    return CallableProblem(np.array([0.0, 0.0, 0.1]), step, jac, cost, quadratic, np.full((T, 1), -np.inf),
                           np.full((T, 1), np.inf), second=second)


def _linear_step(d, k, K):
    """The control step of the backward pass's policy propagated through the linearised dynamics."""
    T, nu = k.shape
    dx, dU = np.zeros(d.fx.shape[1]), np.zeros((T, nu))
    for t in range(T):
        dU[t] = k[t] + K[t] @ dx
        dx = d.fx[t] @ dx + d.fu[t] @ dU[t]
    return dU


def test_the_backward_pass_step_is_the_finite_difference_newton_step():
    problem, T = toy_problem(), 5
    U = np.linspace(-0.4, 0.6, T)[:, None]
    X, _, _ = problem.forward(np.zeros((T + 1, 0)), U, np.zeros_like(U), np.zeros((T, 1, 0)), 0.0)

    def J(Uflat):
        return problem.forward(np.zeros((T + 1, 0)), Uflat.reshape(T, 1), np.zeros((T, 1)), np.zeros((T, 1, 0)),
                               0.0)[2]

    def rollout(Uflat):
        return problem.forward(np.zeros((T + 1, 0)), Uflat.reshape(T, 1), np.zeros((T, 1)), np.zeros((T, 1, 0)),
                               0.0)[0]

    u, h, n = U.ravel(), 1e-4, T
    E = np.eye(n) * h
    grad = np.array([(J(u + E[i]) - J(u - E[i])) / (2 * h) for i in range(n)])
    hess = np.array([[(J(u + E[i] + E[j]) - J(u + E[i] - E[j]) - J(u - E[i] + E[j]) + J(u - E[i] - E[j]))
                      / (4 * h * h) for j in range(n)] for i in range(n)])
    # Gauss-Newton: the states' Jacobian in U by finite differences, the cost's curvature in them
    G = np.array([(rollout(u + E[i]) - rollout(u - E[i])) / (2 * h) for i in range(n)])  # (n, T+1, 3)
    hess_gn = np.einsum("itk,kl,jtl->ij", G[..., :2], np.eye(2), G[..., :2]) + 0.3 * np.eye(n)
    for ddp, H in ((True, hess), (False, hess_gn)):
        d = problem.derivatives(X, U, ddp)
        bp = backward_pass(d, X, U, problem.lower, problem.upper, 0.0, np.zeros((T, 1)))
        assert bp is not None
        step = _linear_step(d, bp.k, bp.K).ravel()
        newton = np.linalg.solve(H, -grad)
        np.testing.assert_allclose(step, newton, rtol=1e-5, atol=1e-7)
    # and the two differ on this problem: the dynamics' curvature matters
    assert np.abs(np.linalg.solve(hess, grad) - np.linalg.solve(hess_gn, grad)).max() > 1e-3


def test_ddp_converges_on_the_toy_and_every_accepted_step_lowers_the_cost():
    problem = toy_problem()
    trace = []
    result = ilqr(problem, np.zeros((5, 1)), Ilqr(tol=1e-10), trace=trace)
    assert result.converged and result.iterations < 20
    costs = [t[0] for t in trace if t[3] > 0] + [result.cost]
    assert all(b < a for a, b in itertools.pairwise(costs))


# ------------------------------------------------------------- the robot solver against IPOPT


def plan_ilqr(ctx, robot=0, previous=None, others=None, **settings):
    solver = IlqrSolver(with_settings(ctx.config, "ilqr", **settings), np.random.default_rng(0))
    solver.start(ctx, robot, previous)
    H = ctx.config.planner.horizon
    others = others or {o: (np.zeros((H, 1)), np.full((H, 1), 0.01)) for o in range(len(ctx.team)) if o != robot}
    solver.improve(others)
    return solver, solver.finish()


@pytest.mark.parametrize("objects", [((25.0, 55.0), (30.0, 42.0)), ((60.0, 90.0),)])
def test_ilqr_reaches_the_ipopt_optimum_of_a_smooth_pa_problem(objects):
    ctx, _ = pa_context(objects, heading=math.pi / 2)
    _, p_ipopt = plan_alone("ipopt", ctx)
    _solver, plan = plan_ilqr(ctx)
    assert plan.stats["success"] and plan.stats["converged"], plan.stats
    assert plan.stats["iterations"] > 0 and plan.stats["improvement"] > 0
    assert plan.reward == pytest.approx(p_ipopt.reward, rel=1e-8)
    np.testing.assert_allclose(plan.controls, p_ipopt.controls, atol=1e-3)
    assert np.abs(plan.controls).max() <= ctx.config.robots.pa.u_max
    # the reported reward is the symbolic one IPOPT maximises (no indicator: the reference's)
    assert plan.stats["hard_reward"] == pytest.approx(plan.reward, rel=1e-9)


def test_a_warm_restart_from_the_optimum_converges_at_once_and_the_warm_start_is_the_shift():
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi / 2)
    solver, plan = plan_ilqr(ctx)
    solver.start(ctx, 0, plan.controls)
    np.testing.assert_array_equal(solver.U_start, np.vstack([plan.controls[1:], [[0.0]]]))
    solver.set_initial_guess(plan.controls)
    solver.improve({})
    again = solver.finish()
    assert again.stats["success"] and again.stats["iterations"] <= 1
    assert solver.built is built_functions(solver.key)  # one set of Functions per problem structure


def test_ilqr_reaches_the_ipopt_optimum_of_a_smooth_bicycle_problem():
    cfg, ctx = _smooth_bicycle_problem()
    ipopt = make_solver("ipopt", cfg, np.random.default_rng(0))
    ipopt.start(ctx, 0, None)
    ipopt.improve({})
    p_ipopt = ipopt.finish()
    _, plan = plan_ilqr(ctx)
    assert plan.stats["success"], plan.stats
    assert plan.reward == pytest.approx(p_ipopt.reward, rel=1e-8)
    np.testing.assert_allclose(plan.controls, p_ipopt.controls, atol=1e-3)


def test_the_bicycle_speed_bound_is_kept_by_the_augmented_lagrangian():
    # the goal is far: the PA accelerates into its top speed, where IPOPT's node constraint is active
    cfg, ctx = _smooth_bicycle_problem()
    cfg = cfg.replace(robots=replace(cfg.robots, pa=replace(cfg.robots.pa, v_max=1.5)))
    team = Team.from_config(cfg)
    ctx = PlanningContext(cfg, team, team.starts, Belief(np.zeros((0, 2)), np.zeros(0)), (True,))
    ipopt = make_solver("ipopt", cfg, np.random.default_rng(0))
    ipopt.start(ctx, 0, None)
    ipopt.improve({})
    p_ipopt = ipopt.finish()
    _solver, plan = plan_ilqr(ctx)
    assert plan.stats["success"] and plan.stats["al_updates"] >= 1, plan.stats
    X = team.models[0].rollout(ctx.states[0], plan.controls[None], cfg.dynamics.dt)[0]
    assert X[:, 3].max() == pytest.approx(1.5, abs=1e-5)  # the bound is active and kept
    assert plan.stats["max_violation"] <= cfg.solvers.ilqr.constraint_tol
    assert plan.reward == pytest.approx(p_ipopt.reward, rel=1e-6)


@pytest.mark.parametrize("method", ["se", "si"])
def test_ilqr_reaches_the_ipopt_optimum_of_an_escort(method):
    ctx = escort_context(method, objects=((22.0, 51.0), (30.0, 45.0)))
    others = {0: (np.zeros((T, 1)), np.full((T, 1), 0.01))}
    _, p_ipopt = plan_alone("ipopt", ctx, robot=1, others=others)
    _, plan = plan_ilqr(ctx, robot=1, others=others)
    assert plan.stats["success"], plan.stats
    # SE has nearby KKT points (the smooth indicator is flat between them): iLQR stops at
    # IPOPT's or at one 3e-5 (relative) below it, which one depending on rounding in its path
    assert plan.reward == pytest.approx(p_ipopt.reward, rel=1e-6 if method == "si" else 1e-4)


def test_an_escort_far_from_every_object_converges_at_its_start():
    ctx = escort_context("se", objects=((35.0, 95.0),), escort_state=(10.0, 10.0, 0.0))
    _, plan = plan_ilqr(ctx, robot=1)
    assert plan.stats["success"] and plan.stats["iterations"] == 0
    assert plan.stats["start_gradient"] < 1e-100 and plan.stats["improvement"] == 0.0


# ------------------------------------------------------------- failures, closed loop, settings


@register("test-ilqr-1-iteration")
class OneIterationIlqr(IlqrSolver):
    """iLQR that may take one iteration only: it fails on any problem that is not trivial."""

    def __init__(self, config, rng):
        super().__init__(with_settings(config, "ilqr", max_iter=1), rng)


def test_a_forced_ilqr_failure_is_survived_and_recorded():
    cfg = Config(method="se", escorts=1, seed=0, planner=Planner(horizon=8), task=Task(time_limit=3.0))
    r = run_episode(cfg, DecentralisedTeam({"pa": "test-ilqr-1-iteration", "ea": "cem"}))
    assert len(r.times) == 3
    pa_stats = [step[0] for step in r.plan_stats]
    assert all(not s["success"] and s["status"] == "max_iter" for s in pa_stats)
    assert all(s["iterations"] == cfg.planner.rounds for s in pa_stats)  # one per round
    assert all(s["fallback"] == "previous plan shifted" for s in pa_stats)


def test_ilqr_drives_a_short_episode_for_every_role():
    cfg = Config(method="se", escorts=1, seed=1, planner=Planner(horizon=8), task=Task(time_limit=3.0))
    r = run_episode(cfg, DecentralisedTeam("ilqr"))
    stats = [s for step in r.plan_stats for s in step]
    assert all(s["solver"] == "ilqr" and np.isfinite(s["hard_reward"]) for s in stats)
    assert all(s["success"] for s in stats), [s["status"] for s in stats]
    json.dumps(r.to_dict())  # the statistics are JSON-able


TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 4.0\n')


@pytest.mark.parametrize("solver, pa_model, processes", [("ilqr", "unicycle", False),
                                                          ("pa=ilqr,ea=cem", "bicycle", False),
                                                          ("pa=ilqr,ea=cem", "unicycle", True)])
def test_escortopt_run_with_ilqr(tmp_path, solver, pa_model, processes):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY + f'[robots.pa]\nmodel = "{pa_model}"\n')
    out = tmp_path / "o"
    args = ["run", "--config", str(config), "--out", str(out), "--quiet", "--escorts", "1", "--solver", solver]
    assert main(args + (["--decentralised", "processes"] if processes else [])) == 0
    data = json.loads((out / "episode.json").read_text())
    names = [s["solver"] for s in data["record"]["plan_stats"][0]]
    assert names == (["ilqr", "ilqr"] if solver == "ilqr" else ["ilqr", "cem"])
    assert data["robots"][0]["model"] == pa_model


@pytest.mark.parametrize("field, value, message", [
    ("tol", 0, "solvers.ilqr.tol must be in (0, 1], got 0"),
    ("max_iter", 0, "solvers.ilqr.max_iter must be an integer in [1, 100000], got 0"),
    ("mu_factor", 1.0, "solvers.ilqr.mu_factor must be in (1, 1000], got 1.0"),
    ("ddp", "yes", "solvers.ilqr.ddp must be true or false, got 'yes'"),
    ("armijo", 1, "solvers.ilqr.armijo must be in [0, 1), got 1"),
])
def test_bad_ilqr_settings_give_one_clear_line(tmp_path, capsys, field, value, message):
    config = tmp_path / "bad.toml"
    config.write_text(f"[solvers.ilqr]\n{field} = {json.dumps(value)}\n")
    with pytest.raises(ConfigError, match=r"^" + message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]") + "$"):
        load_config(config)
    assert main(["run", "--config", str(config), "--solver", "ilqr", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o").exists()


def test_the_functions_are_built_once_per_problem_structure(monkeypatch):
    builds = []
    original = ilqr_problem._build
    monkeypatch.setattr(ilqr_problem, "_build", lambda key: builds.append(key) or original(key))
    monkeypatch.setattr(ilqr_problem, "_BUILT", ilqr_problem.BoundedCache())
    ctx, _ = pa_context(((25.0, 55.0), (30.0, 42.0)), heading=math.pi / 2)
    solver = IlqrSolver(ctx.config, np.random.default_rng(0))
    previous = None
    for _ in range(3):
        solver.start(ctx, 0, previous)
        solver.improve({})
        previous = solver.finish().controls
    assert len(builds) == 1


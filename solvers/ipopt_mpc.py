"""IPOPT model-predictive control of one robot, built from :mod:`escortopt.symbolic`.

Decision variable: the robot's own controls ``U`` (T, nu), vec'd, bounded to its model's
box by the NLP's ``lbx``/``ubx``; the model's state bounds at the nodes (the bicycle's
speed) are the NLP's constraints ``g``.  Objective: ``-reward(U, p)``
(:mod:`escortopt.solvers.symbolic_reward`; the only place the reward is negated), where ``p``
holds the state, the belief and, for an escort, the teammates' broadcast plans.  The
``nlpsol`` is an expanded SX graph with IPOPT's exact Hessian; it is built once per
problem size (role/method, T, N, number of escorts, number of active PAs, estimator) and
cached in this module, so every step and every round only re-solves with new numbers.

Per step: ``start`` warm-starts from the previous plan shifted by one step (zero if
there is none), and the bound multipliers likewise (IPOPT uses them only when its
``warm_start_init_point`` option is set: ``solvers.ipopt.warm_start``); each ``improve``
round re-solves with the round's messages, warm-started
from the last solution (a round whose parameters equal those of the last successful
solve is skipped: it would return its start point); ``finish`` returns the plan.

Settings: ``[solvers.ipopt]`` of the config (``max_iter``, ``tol``, ``sharpness`` of the
escorts' smooth range indicator, ``warm_start`` for IPOPT's own warm start); reaching
``max_iter`` is a failure (``success`` False, status ``Maximum_Iterations_Exceeded``),
and the team then applies the previous plan shifted.  With ``restarts`` > 0 every solve
also starts from that many of Dec-CEM's first-iteration samples (the best of
``solvers.cem.samples`` on the reference objective) and keeps the best successful optimum;
``broadcast_std`` widens the std broadcast with the plan.  ``ipopt_options``
(constructor) adds raw IPOPT options.  :meth:`IpoptSolver.set_initial_guess` starts the next round from a
given plan (the cem+ipopt hybrid's polish).

Statistics (``finish().stats``): ``success`` and ``status`` (IPOPT's return status) of the
last solve, ``iterations`` (summed over the step's solves), ``solves``, ``solve_time_s``,
``improvement`` (reward reached minus reward at the start point), ``start_gradient``
(inf-norm of the reward's gradient at the start point) and ``hard_reward`` (the numpy
reference objective with the hard indicator, on which solvers are scored).  An escort with
no object mean near any of its planned poses has a zero gradient (the smooth indicator is
~0 there): IPOPT then returns the start point, successfully, after the few iterations its
barrier parameter needs, with ``improvement`` 0 and ``start_gradient`` ~0.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from escortopt.params import Config
from escortopt.problem import PlanningContext
from escortopt.sampling import clipped_gaussian

from .base import Distribution, PlanStats, RobotPlan, RobotSolver, register, shifted
from .symbolic_reward import (
    BoundedCache,
    ParametrisedReward,
    parametrised_reward,
    reference_reward,
    reward_key,
    reward_values,
    unvec,
    vec,
)

_NLPSOLS: BoundedCache = BoundedCache()
"""Built IPOPT solvers by (RewardKey, options); shared by every IpoptSolver."""


def ipopt_solver(problem: ParametrisedReward, options: tuple[tuple[str, Any], ...]) -> ca.Function:
    """The cached ``nlpsol`` minimising -reward over the vec'd controls U (T*nu,) with
    parameters p (n_p,), subject to the model's node constraints.

    options: IPOPT options as sorted (name, value) pairs (hashable).
    """
    def build() -> ca.Function:
        nlp = {"x": problem.U, "p": problem.p, "f": -problem.expr}  # maximise the reward
        if problem.g.numel():
            nlp["g"] = problem.g
        opts: dict[str, Any] = {"expand": True, "print_time": False, "error_on_fail": False, "ipopt": dict(options)}
        return ca.nlpsol(f"ipopt_{problem.key.method.replace('-', '_')}", "ipopt", nlp, opts)
    return _NLPSOLS.get_or_build((problem.key, options), build)


@register("ipopt")
class IpoptSolver(RobotSolver):
    """One robot's IPOPT MPC; see the module docstring.  It broadcasts its plan (T, nu)
    with the std ``max(solvers.ipopt.broadcast_std, planner.min_std)`` x half-range (by
    default the floor ``planner.min_std``)."""

    def __init__(self, config: Config, rng: np.random.Generator, *, ipopt_options: dict[str, Any] | None = None):
        super().__init__(config, rng)
        settings = config.solvers.ipopt
        self.sharpness = float(settings.sharpness)
        opts = settings.options()
        opts.update(ipopt_options or {})
        self.options = tuple(sorted(opts.items()))
        self.horizon = config.planner.horizon
        self.restarts = int(settings.restarts)
        self.broadcast_std = max(float(settings.broadcast_std), config.planner.min_std)
        self.multipliers: np.ndarray | None = None  # of the bounds at the last solution (T*nu,)
        self.guess: np.ndarray | None = None

    def set_initial_guess(self, U: np.ndarray, multipliers: np.ndarray | None = None) -> None:
        """Start the next ``improve`` from U (T, nu) instead of the shifted previous plan,
        with the bound multipliers (T*nu,) if given (read with ``warm_start``)."""
        self.guess = np.asarray(U, dtype=float)
        self.guess_multipliers = None if multipliers is None else np.asarray(multipliers, dtype=float)

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.robot = ctx, robot
        self.model = model = ctx.team.models[robot]
        self.key = reward_key(ctx, robot)
        self.problem: ParametrisedReward = parametrised_reward(self.key)
        self.nlpsol = ipopt_solver(self.problem, self.options)
        self.U = model.clip(shifted(previous, self.horizon, model))
        self.U_start = self.U.copy()
        # the bound multipliers shifted like the plan (IPOPT reads them only with its
        # warm_start_init_point option)
        self.lam = _shift_multipliers(self.multipliers if previous is not None else None, self.horizon, model.nu)
        self.others: dict | None = None
        self.p: np.ndarray | None = None
        self.solved_p: np.ndarray | None = None  # parameters of the last successful solve
        self.iterations = self.solves = 0
        self.solve_time = 0.0
        self.status, self.success = "not solved", False

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        if self.guess is not None:
            self.U = self.model.clip(self.guess).reshape(self.horizon, self.model.nu)
            self.U_start = self.U.copy()
            if self.guess_multipliers is not None:
                self.lam = self.guess_multipliers.copy()
            self.guess, self.solved_p = None, None
        self.others = others
        self.p = p = self.problem.pack(reward_values(self.ctx, self.robot, others, self.sharpness))
        if not (self.solved_p is not None and np.array_equal(p, self.solved_p)):
            self._solve(p)
        std = np.repeat((self.broadcast_std * self.model.half_range)[None], self.horizon, axis=0)
        return self.U.copy(), std

    def _solve(self, p: np.ndarray) -> None:
        t0 = time.perf_counter()
        U, lam, status, success = self._solve_from(self.U, self.lam, p)
        if self.restarts:
            best = self.problem.value(vec(U), p) if success and np.all(np.isfinite(U)) else -np.inf
            for start in self._restart_points():
                U2, lam2, status2, success2 = self._solve_from(start, np.zeros_like(self.lam), p)
                value = self.problem.value(vec(U2), p) if success2 and np.all(np.isfinite(U2)) else -np.inf
                if value > best:
                    U, lam, status, success, best = U2, lam2, status2, success2, value
        self.solve_time += time.perf_counter() - t0
        self.status, self.success = status, success
        if np.all(np.isfinite(U)):
            self.U = self.model.clip(unvec(U, self.model.nu))
            self.lam = self.multipliers = lam
        else:  # keep the last finite plan
            self.status, self.success = f"non-finite solution ({self.status})", False
        self.solved_p = p.copy() if self.success else None

    def _solve_from(self, U: np.ndarray, lam: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, str, bool]:
        """One IPOPT solve from controls U (T, nu) and bound multipliers lam: the vec'd
        solution, its multipliers, IPOPT's status and success."""
        pr = self.problem
        args: dict[str, Any] = dict(x0=vec(U), lam_x0=lam, p=p, lbx=pr.lower, ubx=pr.upper)
        if pr.g.numel():
            args.update(lbg=pr.lbg, ubg=pr.ubg)
        sol = self.nlpsol(**args)
        st = self.nlpsol.stats()  # the shared solver's stats of THIS call: read them now
        self.solves += 1
        self.iterations += int(st.get("iter_count", 0))
        return (np.asarray(sol["x"], dtype=float).ravel(), np.asarray(sol["lam_x"], dtype=float).ravel(),
                str(st.get("return_status", "unknown")), bool(st.get("success", False)))

    def _restart_points(self) -> list[np.ndarray]:
        """The ``restarts`` best of solvers.cem.samples draws from Dec-CEM's first distribution
        N(neutral, planner.init_std x half-range), on the reference objective (teammates at
        their broadcast means)."""
        m, cem = self.model, self.config.solvers.cem
        mean = np.broadcast_to(m.neutral, (self.horizon, m.nu))
        std = np.broadcast_to(self.config.planner.init_std * m.half_range, (self.horizon, m.nu))
        S = clipped_gaussian(self.rng, mean, std, cem.samples, m.lower, m.upper)
        objective = self.ctx.objective(self.robot)
        others = self.others or {}
        fixed = {o: np.asarray(others[o][0], float)[None] for o in objective.others}
        R = np.asarray(objective.condition(fixed)(S), dtype=float)
        order = np.argsort(-np.where(np.isfinite(R), R, -np.inf), kind="stable")[: self.restarts]
        return [S[i] for i in order]

    def finish(self) -> RobotPlan:
        if self.p is None or self.others is None:
            raise RuntimeError("finish() before any improve() round")
        reward = self.problem.value(vec(self.U), self.p)
        start_reward, start_gradient = self.problem.gradient(vec(self.U_start), self.p)
        hard = reference_reward(self.ctx, self.robot, self.others, self.U)
        stats = PlanStats(self.success, self.status, self.iterations, {
                 "solves": self.solves, "solve_time_s": self.solve_time,
                 "improvement": reward - float(start_reward),
                 "start_gradient": float(np.abs(np.asarray(start_gradient)).max(initial=0.0)),
                 "hard_reward": hard})
        return RobotPlan(controls=self.U.copy(), first=self.U[0].copy(), reward=reward, stats=stats)


def _shift_multipliers(lam: np.ndarray | None, horizon: int, nu: int) -> np.ndarray:
    """Bound multipliers (T*nu,) of the last solution advanced by one step, zero-padded."""
    if lam is None:
        return np.zeros(horizon * nu)
    L = unvec(lam, nu)
    return vec(np.concatenate([L[1:], np.zeros((1, nu))]))

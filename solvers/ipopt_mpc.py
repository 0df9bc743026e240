"""IPOPT model-predictive control of one robot, built from :mod:`escortopt.symbolic`.

Decision variable: the robot's own turn rates ``U`` (T,), bounded to ``[-u_max, u_max]``
by the NLP's ``lbx``/``ubx``.  Objective: ``-reward(U, p)``
(:mod:`solvers.symbolic_reward`; the only place the reward is negated), where ``p``
holds the state, the belief and, for an escort, the teammates' broadcast plans.  The
``nlpsol`` is an expanded SX graph with IPOPT's exact Hessian; it is built once per
problem size (role/method, T, N, number of escorts, number of active PAs, estimator) and
cached in this module, so every step and every round only re-solves with new numbers.

Per step: ``start`` warm-starts from the previous plan shifted by one step (zero if
there is none), and the bound multipliers likewise (IPOPT uses them only when its
``warm_start_init_point`` option is set, e.g. by ``studies.bench.WARM_IPOPT``); each ``improve`` round re-solves with the round's messages, warm-started
from the last solution (a round whose parameters equal those of the last successful
solve is skipped: it would return its start point); ``finish`` returns the plan.

Constructor options (resolved once, at construction):

* ``max_iter`` (100) -- IPOPT iteration limit per solve; reaching it is a failure
  (``success`` False, status ``Maximum_Iterations_Exceeded``), and the team then applies
  the previous plan shifted.
* ``sharpness`` (2.0, 1/m) -- the escorts' smooth range indicator
  ``logistic(sharpness * (R_S^2 - d^2) / (2 R_S))`` (about ``logistic(sharpness * (R_S -
  d))``): 2/m rises from 0.12 to 0.88 between 11 m and 9 m.  Larger is closer to the hard
  indicator but has a gradient only within a few metres of the range edge.
* ``tol`` (1e-8) -- IPOPT's convergence tolerance (its default).
* ``ipopt_options`` -- further IPOPT options (a dict), e.g. ``{"mu_strategy": "adaptive"}``.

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

from .base import Distribution, RobotPlan, RobotSolver, register, shifted
from .symbolic_reward import (ParametrisedReward, RewardKey, parametrised_reward, reference_reward, reward_key,
                              reward_values)

_NLPSOLS: dict[tuple, ca.Function] = {}
"""Built IPOPT solvers by (RewardKey, options); shared by every IpoptSolver."""


def ipopt_solver(key: RewardKey, options: tuple[tuple[str, Any], ...]) -> ca.Function:
    """The cached ``nlpsol`` minimising -reward over U (T,) with parameters p (n_p,).

    options: IPOPT options as sorted (name, value) pairs (hashable).
    """
    cache_key = (key, options)
    if cache_key not in _NLPSOLS:
        problem = parametrised_reward(key)
        nlp = {"x": problem.U, "p": problem.p, "f": -problem.expr}  # maximise the reward
        opts = {"expand": True, "print_time": False, "error_on_fail": False, "ipopt": dict(options)}
        _NLPSOLS[cache_key] = ca.nlpsol(f"ipopt_{key.method.replace('-', '_')}", "ipopt", nlp, opts)
    return _NLPSOLS[cache_key]


@register("ipopt")
class IpoptSolver(RobotSolver):
    """One robot's IPOPT MPC; see the module docstring for the options."""

    def __init__(self, config: Config, rng: np.random.Generator, *, max_iter: int = 100, sharpness: float = 2.0,
                 tol: float = 1e-8, ipopt_options: dict[str, Any] | None = None):
        super().__init__(config, rng)
        if not (isinstance(max_iter, int) and max_iter >= 0):
            raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
        if not sharpness > 0:
            raise ValueError(f"sharpness must be > 0, got {sharpness!r}")
        self.sharpness = float(sharpness)
        opts = {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": float(tol),
                # iterates stay inside the box, where the rollout's own clip to u_max is inactive
                "bound_relax_factor": 0.0}
        opts.update(ipopt_options or {})
        self.options = tuple(sorted(opts.items()))
        self.horizon = config.planner.horizon
        self.u_max = config.dynamics.u_max
        self.multipliers: np.ndarray | None = None  # of the bounds at the last solution

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.robot = ctx, robot
        self.key = reward_key(ctx, robot)
        self.problem: ParametrisedReward = parametrised_reward(self.key)
        self.nlpsol = ipopt_solver(self.key, self.options)
        self.U = np.clip(shifted(previous, self.horizon), -self.u_max, self.u_max)
        self.U_start = self.U.copy()
        # the bound multipliers shifted like the plan (IPOPT reads them only with its
        # warm_start_init_point option)
        self.lam = shifted(self.multipliers if previous is not None else None, self.horizon)
        self.others: dict | None = None
        self.p: np.ndarray | None = None
        self.solved_p: np.ndarray | None = None  # parameters of the last successful solve
        self.iterations = self.solves = 0
        self.solve_time = 0.0
        self.status, self.success = "not solved", False

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        self.others = others
        self.p = self.problem.pack(reward_values(self.ctx, self.robot, others, self.sharpness))
        if not (self.solved_p is not None and np.array_equal(self.p, self.solved_p)):
            self._solve()
        return self.U.copy(), np.full(self.horizon, self.config.planner.min_std)

    def _solve(self) -> None:
        t0 = time.perf_counter()
        sol = self.nlpsol(x0=self.U, lam_x0=self.lam, p=self.p, lbx=-self.u_max, ubx=self.u_max)
        self.solve_time += time.perf_counter() - t0
        st = self.nlpsol.stats()  # the shared solver's stats of THIS call: read them now
        self.solves += 1
        self.iterations += int(st.get("iter_count", 0))
        self.status, self.success = str(st.get("return_status", "unknown")), bool(st.get("success", False))
        U = np.asarray(sol["x"], dtype=float).ravel()
        if np.all(np.isfinite(U)):
            self.U = np.clip(U, -self.u_max, self.u_max)
            self.lam = self.multipliers = np.asarray(sol["lam_x"], dtype=float).ravel()
        else:  # keep the last finite plan
            self.status, self.success = f"non-finite solution ({self.status})", False
        self.solved_p = self.p.copy() if self.success else None

    def finish(self) -> RobotPlan:
        if self.p is None:
            raise RuntimeError("finish() before any improve() round")
        reward = self.problem.value(self.U, self.p)
        start_reward, start_gradient = self.problem.gradient(self.U_start, self.p)
        hard = reference_reward(self.ctx, self.robot, self.others, self.U)
        stats = {"success": self.success, "status": self.status, "iterations": self.iterations,
                 "solves": self.solves, "solve_time_s": self.solve_time,
                 "improvement": reward - float(start_reward),
                 "start_gradient": float(np.abs(np.asarray(start_gradient)).max(initial=0.0)),
                 "hard_reward": hard}
        return RobotPlan(controls=self.U.copy(), first=float(self.U[0]), reward=reward, stats=stats)

"""The ``"ilqr"`` :class:`~escortopt.solvers.base.RobotSolver`: one robot's control-limited iLQR MPC on
its reward (:class:`~escortopt.solvers.ilqr.problem.RewardProblem`, solved by
:func:`~escortopt.solvers.ilqr.algorithm.ilqr`).

The solver (``@register("ilqr")``) follows :class:`~escortopt.solvers.scp.SCPSolver`'s protocol:
``start`` warm-starts from the previous plan shifted by one step (the neutral plan when
there is none); each ``improve`` round runs from where the last one stopped with that
round's messages (a round whose parameters equal those of the last converged round is
skipped); it broadcasts its plan with the std ``max(solvers.ilqr.broadcast_std,
planner.min_std)`` x half-range.  Statistics: ``success``, ``status``, ``iterations``
(summed over the rounds), ``accepted`` steps, ``mu`` (the final regularisation),
``converged``, ``al_updates``, ``max_violation``, ``solve_time_s``, and as IPOPT's:
``improvement``, ``start_gradient``, ``hard_reward``.  Settings: ``[solvers.ilqr]``.
"""

from __future__ import annotations

import time

import numpy as np

from escortopt.params import Config
from escortopt.problem import PlanningContext

from ..base import Distribution, PlanStats, RobotPlan, RobotSolver, register, shifted
from ..symbolic_reward import reference_reward, reward_key, reward_values
from .algorithm import ilqr
from .problem import Evaluators, RewardProblem, built_functions, evaluators


@register("ilqr")
class IlqrSolver(RobotSolver):
    """One robot's control-limited iLQR MPC; see the module docstring."""

    def __init__(self, config: Config, rng: np.random.Generator):
        super().__init__(config, rng)
        self.settings = config.solvers.ilqr
        self.T = config.planner.horizon
        self.sharpness = float(self.settings.sharpness)
        self.broadcast_std = max(float(self.settings.broadcast_std), config.planner.min_std)
        self.multipliers: np.ndarray | None = None  # of the state bounds at the last solution (2 nb, T)
        self.guess: np.ndarray | None = None
        self.evaluators: Evaluators | None = None  # this solver's buffers of the Functions it uses

    def set_initial_guess(self, U: np.ndarray) -> None:
        """Start the next ``improve`` from U (T, nu) instead of the shifted previous plan."""
        self.guess = np.asarray(U, dtype=float)

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.robot = ctx, robot
        self.model = model = ctx.team.models[robot]
        self.key = reward_key(ctx, robot)
        self.built = built_functions(self.key)
        if self.evaluators is None or self.evaluators.built is not self.built:
            self.evaluators = evaluators(self.built)
        self.U = model.clip(shifted(previous, self.T, model))
        self.U_start = self.U.copy()
        nb = len(self.built.bounded)
        lam = self.multipliers if previous is not None and self.multipliers is not None else None
        self.lam = np.zeros((2 * nb, self.T)) if lam is None else np.concatenate([lam[:, 1:], lam[:, -1:]], axis=1)
        self.k_warm: np.ndarray | None = None
        self.others: dict | None = None
        self.p: np.ndarray | None = None
        self.converged_p: np.ndarray | None = None
        self.iterations = self.accepted = self.al_updates = 0
        self.solve_time, self.mu, self.violation = 0.0, float(self.settings.mu_init), 0.0
        self.start_gradient: float | None = None
        self.status, self.success = "not solved", False

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        if self.guess is not None:
            self.U = self.model.clip(self.guess).reshape(self.T, self.model.nu)
            self.U_start = self.U.copy()
            self.guess, self.converged_p, self.k_warm = None, None, None
        self.others = others
        self.p = p = self.built.reward.pack(reward_values(self.ctx, self.robot, others, self.sharpness))
        if not (self.converged_p is not None and np.array_equal(p, self.converged_p)):
            t0 = time.perf_counter()
            try:
                self._solve(p)
            except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:  # a CasADi evaluation error
                self.status, self.success = f"failed: {exc}", False
            self.solve_time += time.perf_counter() - t0
            self.converged_p = p.copy() if self.success else None
        std = np.repeat((self.broadcast_std * self.model.half_range)[None], self.T, axis=0)
        return self.U.copy(), std

    def _solve(self, p: np.ndarray) -> None:
        st, m = self.settings, self.model
        budget = st.max_iter
        U, k = self.U, self.k_warm
        while True:
            assert self.evaluators is not None
            problem = RewardProblem(self.evaluators, p, self.lam, st.state_penalty, m.lower, m.upper, m.half_range)
            result = ilqr(problem, U, st, max_iter=budget, k_warm=k)
            if self.start_gradient is None:
                self.start_gradient = result.start_gradient
            self.iterations += result.iterations
            self.accepted += result.accepted
            budget -= result.iterations
            self.mu, self.status, self.success = result.mu, result.status, result.converged
            if np.all(np.isfinite(result.U)):
                U, k = result.U, result.k
                self.U, self.k_warm = m.clip(U), k
            c = problem.violation(result.X)
            self.violation = float(np.max(c, initial=0.0))
            if not result.converged or self.violation <= st.constraint_tol:
                break
            if budget <= 0:
                self.status, self.success = "max_iter (state bounds violated)", False
                break
            self.lam = np.maximum(0.0, self.lam + st.state_penalty * c)
            self.multipliers = self.lam
            self.al_updates += 1
        self.multipliers = self.lam

    def finish(self) -> RobotPlan:
        if self.p is None or self.others is None:
            raise RuntimeError("finish() before any improve() round")
        reward = self._reward(self.U)
        start_reward = self._reward(self.U_start)
        hard = reference_reward(self.ctx, self.robot, self.others, self.U)
        stats = PlanStats(self.success, self.status, self.iterations, {
            "accepted": self.accepted, "mu": self.mu, "converged": self.success, "al_updates": self.al_updates,
            "max_violation": self.violation, "solve_time_s": self.solve_time,
            "improvement": reward - start_reward,
            "start_gradient": float(self.start_gradient) if self.start_gradient is not None else float("nan"),
            "hard_reward": hard})
        return RobotPlan(controls=self.U.copy(), first=self.U[0].copy(), reward=reward, stats=stats)

    def _reward(self, U: np.ndarray) -> float:
        """The smooth reward (the one iLQR maximises, without the bounds' term) of U (T, nu)."""
        assert self.p is not None and self.evaluators is not None
        X, _, _ = RewardProblem(self.evaluators, self.p, np.zeros_like(self.lam), 1.0, self.model.lower,
                                self.model.upper, self.model.half_range).forward(
            np.zeros((self.T + 1, 0)), U, np.zeros_like(U), np.zeros((self.T, self.model.nu, 0)), 0.0)
        return float(self.built.reward_of(X[1:].T, self.p))

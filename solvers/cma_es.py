"""CMA-ES (the ``cma`` package) as a peer of the other solvers, on the same reward.

Each round runs ``cma.CMAEvolutionStrategy`` on the robot's numpy objective with the
teammates at their broadcast means (as the gradient solvers see them), with the same
evaluation budget as one round of CEM (``samples x iterations``, or
``solvers.cma_es.budget``), bounded to the control box, warm-started from the shifted
previous plan and continuing from the best plan across rounds.  The population size is
``cma``'s default (4 + 3 ln(T nu)) or ``solvers.cma_es.popsize``.
"""

from __future__ import annotations

import warnings

import numpy as np

from escortopt.problem import PlanningContext

from .base import Distribution, PlanStats, RobotPlan, RobotSolver, register, shifted


@register("cma-es")
class CMAESSolver(RobotSolver):
    """One robot's plan by CMA-ES over its vec'd (T, nu) controls; deterministic teammates
    (their broadcast means).  It broadcasts its best plan with CMA-ES's step size as std."""

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.ctx, self.model = ctx, ctx.team.models[robot]
        self.objective = ctx.objective(robot)
        p = self.config.planner
        self.shape = (p.horizon, self.model.nu)
        self.x = self.model.clip(shifted(previous, p.horizon, self.model)).ravel()
        self.best = -np.inf
        self.evaluations = self.iterations = 0
        self.status = "not run"

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        import cma

        p, cem, settings, model = self.config.planner, self.config.solvers.cem, self.config.solvers.cma_es, self.model
        score = self.objective.condition({o: np.asarray(others[o][0], float)[None] for o in self.objective.others})
        lower, upper = np.tile(model.lower, p.horizon), np.tile(model.upper, p.horizon)
        scale = np.tile(model.half_range, p.horizon)
        opts = {"bounds": [lower.tolist(), upper.tolist()], "verbose": -9, "tolfun": settings.tolfun,
                "maxfevals": settings.budget or cem.samples * cem.iterations,
                "seed": int(self.rng.integers(1, 2**31 - 1))}
        if settings.popsize is not None:
            opts["popsize"] = settings.popsize
        if model.nu > 1 or np.any(scale != scale[0]):
            opts["CMA_stds"] = (scale / scale.max()).tolist()  # each control in its own units
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            es = cma.CMAEvolutionStrategy(self.x, p.init_std * float(scale.max()), opts)
            while not es.stop():
                X = np.asarray(es.ask())
                R = score(X.reshape((len(X), *self.shape)))
                R = np.where(np.isfinite(R), R, -np.inf)
                es.tell(list(X), list(-R))  # cma minimises: the one place the reward is negated
                self.iterations += 1
                k = int(np.argmax(R))
                if R[k] > self.best:
                    self.best, self.x = float(R[k]), X[k].copy()
        self.evaluations += es.countevals
        self.status = ",".join(es.stop())
        std = np.maximum(float(es.sigma) * np.ones(self.shape), p.min_std * model.half_range)
        return self.x.reshape(self.shape).copy(), std

    def finish(self) -> RobotPlan:
        U = self.x.reshape(self.shape)
        return RobotPlan(controls=U.copy(), first=U[0].copy(), reward=self.best,
                         stats=PlanStats(bool(np.isfinite(self.best)), self.status, self.iterations,
                                         {"evaluations": self.evaluations}))

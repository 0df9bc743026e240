"""CMA-ES (the ``cma`` package) as a peer of the other solvers, on the same reward.

Each round runs ``cma.CMAEvolutionStrategy`` on the robot's numpy objective with the
teammates at their broadcast means (as the gradient solvers see them), with the same
evaluation budget as one round of CEM (``samples x iterations``), bounded to the control
box, warm-started from the shifted previous plan and continuing from the best plan across
rounds.  The population size is ``cma``'s default (4 + 3 ln T).
"""

from __future__ import annotations

import warnings

import numpy as np

from escortopt.problem import PlanningContext

from .base import Distribution, RobotPlan, RobotSolver, register, shifted


@register("cma-es")
class CMAESSolver(RobotSolver):
    """One robot's plan by CMA-ES; deterministic teammates (their broadcast means)."""

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        self.objective = ctx.objective(robot)
        p = self.config.planner
        self.x = np.clip(shifted(previous, p.horizon), -self.config.dynamics.u_max, self.config.dynamics.u_max)
        self.best = -np.inf
        self.evaluations = self.iterations = 0
        self.status = "not run"

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        import cma

        p, u_max = self.config.planner, self.config.dynamics.u_max
        score = self.objective.condition({o: np.asarray(others[o][0], float)[None] for o in self.objective.others})
        opts = {"bounds": [-u_max, u_max], "maxfevals": p.samples * p.iterations, "verbose": -9,
                "seed": int(self.rng.integers(1, 2**31 - 1)), "tolfun": 1e-10}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            es = cma.CMAEvolutionStrategy(self.x, p.init_std, opts)
            while not es.stop():
                X = np.asarray(es.ask())
                R = score(X)
                R = np.where(np.isfinite(R), R, -np.inf)
                es.tell(list(X), list(-R))  # cma minimises: the one place the reward is negated
                self.iterations += 1
                k = int(np.argmax(R))
                if R[k] > self.best:
                    self.best, self.x = float(R[k]), X[k].copy()
        self.evaluations += es.countevals
        self.status = ",".join(es.stop())
        return self.x.copy(), np.full(p.horizon, max(float(es.sigma), p.min_std))

    def finish(self) -> RobotPlan:
        return RobotPlan(controls=self.x.copy(), first=float(self.x[0]), reward=self.best,
                         stats={"success": bool(np.isfinite(self.best)), "status": self.status,
                                "iterations": self.iterations, "evaluations": self.evaluations})

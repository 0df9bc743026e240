"""The cross-entropy method over one robot's control sequence.

A diagonal Gaussian ``N(mean, diag(std^2))`` over the T turn rates (drawn with the
compiled ziggurat of :mod:`escortopt.sampling`).  One iteration:
sample K sequences (clipped to the control bound), score them with a batched objective
``f(U: (K, T)) -> (K,)`` (maximised), keep the best ``elites`` (non-finite scores rank
last and are counted), refit mean and std.  Stops early when the mean std falls below
``min_std``, which is also the std's floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numba import njit

from escortopt.problem import PlanningContext
from escortopt.sampling import clipped_gaussian

from .base import Distribution, RobotPlan, RobotSolver, register, shifted


@dataclass
class GaussianCEM:
    """One robot's control distribution and the CEM iteration that refines it."""

    mean: np.ndarray  # (T,)
    std: np.ndarray  # (T,)
    bound: float
    samples: int
    elites: int
    min_std: float
    rng: np.random.Generator
    iterations: int = 0
    nonfinite: int = 0
    best_reward: float = -np.inf
    best_U: np.ndarray | None = None
    history: list[float] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        return float(self.std.mean()) < self.min_std

    def sample(self, n: int | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
        """(n, T) clipped samples from the current distribution."""
        rng = self.rng if rng is None else rng
        n = self.samples if n is None else n
        return clipped_gaussian(rng, self.mean, self.std, n, self.bound)

    def iterate(self, objective: Callable[[np.ndarray], np.ndarray], n_iter: int,
                callback: Callable[[np.ndarray, np.ndarray, int], None] | None = None) -> None:
        """Run up to ``n_iter`` iterations (fewer if converged)."""
        for _ in range(n_iter):
            if self.converged:
                break
            U = self.sample()
            R = np.asarray(objective(U), dtype=float)
            bad = ~np.isfinite(R)
            if bad.any():
                self.nonfinite += int(bad.sum())
                R = np.where(bad, -np.inf, R)
            elite = np.argpartition(-R, self.elites - 1)[: self.elites]
            self.mean, self.std = _moments(U, elite, 0.5 * self.min_std)
            top = int(elite[np.argmax(R[elite])])
            if R[top] > self.best_reward:
                self.best_reward, self.best_U = float(R[top]), U[top].copy()
            self.history.append(float(R[elite].mean()))
            self.iterations += 1
            if callback is not None:
                callback(U, R, self.iterations)


@njit(cache=True)
def _moments(U, rows, floor):
    """Mean and standard deviation (floored) over the given rows of U (K, T), per column."""
    T = U.shape[1]
    mean, std = np.zeros(T), np.zeros(T)
    for r in rows:
        for t in range(T):
            mean[t] += U[r, t]
    mean /= len(rows)
    for r in rows:
        for t in range(T):
            d = U[r, t] - mean[t]
            std[t] += d * d
    for t in range(T):
        std[t] = max(np.sqrt(std[t] / len(rows)), floor)
    return mean, std


def cem_maximise(objective: Callable[[np.ndarray], np.ndarray], dim: int, rng: np.random.Generator, *,
                 mean=None, std: float = 1.0, bound: float = np.inf, samples: int = 200,
                 elites: int = 20, iterations: int = 50, min_std: float = 1e-6) -> GaussianCEM:
    """Maximise a batched objective over R^dim with CEM; returns the final state."""
    cem = GaussianCEM(mean=np.zeros(dim) if mean is None else np.asarray(mean, float).copy(),
                      std=np.full(dim, float(std)), bound=bound, samples=samples, elites=elites,
                      min_std=min_std, rng=rng)
    cem.iterate(objective, iterations)
    return cem


@register("cem")
class CEMSolver(RobotSolver):
    """One robot's share of Dec-CEM: a :class:`GaussianCEM` scored against joint samples
    drawn from the teammates' broadcast distributions (once per round)."""

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        p = self.config.planner
        self.objective = ctx.objective(robot)
        mean = shifted(previous, p.horizon) if p.warm_start else np.zeros(p.horizon)
        self.cem = GaussianCEM(mean=mean, std=np.full(p.horizon, p.init_std), bound=self.config.dynamics.u_max,
                               samples=p.samples, elites=p.elites, min_std=p.min_std, rng=self.rng)

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        p, u_max = self.config.planner, self.config.dynamics.u_max
        others_U = {}
        for o in self.objective.others:
            mean, std = others[o]
            others_U[o] = clipped_gaussian(self.rng, mean, std, p.samples, u_max)
        self.cem.iterate(self.objective.condition(others_U), p.iterations)
        return self.cem.mean.copy(), self.cem.std.copy()

    def finish(self) -> RobotPlan:
        cem = self.cem
        first = cem.sample(1)[0, 0] if self.config.planner.action == "sample" else cem.mean[0]
        return RobotPlan(controls=cem.mean.copy(), first=float(first), reward=cem.best_reward,
                         stats={"success": True, "status": "converged" if cem.converged else "iterations",
                                "iterations": cem.iterations, "nonfinite": cem.nonfinite,
                                "final_std": float(cem.std.mean())})

"""The cross-entropy method over one robot's control sequence.

A diagonal Gaussian ``N(mean, diag(std^2))`` over the robot's T x nu controls (drawn
with the compiled ziggurat of :mod:`escortopt.sampling`).  One iteration: sample K
sequences (clipped to the control bounds), score them with a batched objective
``f(U: (K, T, nu)) -> (K,)`` (maximised), keep the best ``elites`` (non-finite scores rank
last and are counted), refit mean and std.  Stops early when the mean std, in units of
each control's half-range, falls below ``min_std``; half of that floors the std.

Its compiled moments are cached by numba beside this file, under the module's name
``escortopt.solvers.cem`` (a cache made under another name is not valid here).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from escortopt.problem import PlanningContext
from escortopt.sampling import clipped_gaussian

from .base import Distribution, PlanStats, RobotPlan, RobotSolver, default_distribution, register, shifted


@dataclass
class GaussianCEM:
    """One robot's control distribution and the CEM iteration that refines it.

    mean, std: (T, nu) (any shape: a sample has the mean's shape); ``lower`` / ``upper``
    bound every sample (broadcast to the mean's shape); ``scale`` is each entry's unit for
    ``min_std`` (the controls' half-ranges: the mean of std / scale is compared with it,
    and min_std x scale / 2 floors the std)."""

    mean: np.ndarray
    std: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    samples: int
    elites: int
    min_std: float
    rng: np.random.Generator
    scale: np.ndarray | float = 1.0
    iterations: int = 0
    nonfinite: int = 0
    best_reward: float = -np.inf
    best_U: np.ndarray | None = None

    @property
    def converged(self) -> bool:
        # (std / scale).mean() as numpy's mean takes it (the sum, then / size), without its wrappers
        ratio = self.std / self.scale
        return float(np.add.reduce(ratio, axis=None) / ratio.size) < self.min_std

    def sample(self, n: int | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
        """(n, *mean.shape) clipped samples from the current distribution."""
        rng = self.rng if rng is None else rng
        n = self.samples if n is None else n
        return clipped_gaussian(rng, self.mean, self.std, n, self.lower, self.upper)

    def iterate(self, objective: Callable[[np.ndarray], np.ndarray], n_iter: int,
                callback: Callable[[np.ndarray, np.ndarray, int], None] | None = None) -> None:
        """Run up to ``n_iter`` iterations (fewer if converged)."""
        shape = self.mean.shape
        floor = np.ascontiguousarray(np.broadcast_to(0.5 * (self.min_std * np.asarray(self.scale, float)), shape),
                                     dtype=float).reshape(-1)
        for _ in range(n_iter):
            if self.converged:
                break
            U = self.sample()
            R = self._scores(objective, U)
            elite = np.argpartition(-R, self.elites - 1)[: self.elites]
            mean, std = _moments(U.reshape(len(U), -1), elite, floor)
            self.mean, self.std = mean.reshape(shape), std.reshape(shape)
            top = int(elite[np.argmax(R[elite])])
            if R[top] > self.best_reward:
                self.best_reward, self.best_U = float(R[top]), U[top].copy()
            self.iterations += 1
            if callback is not None:
                callback(U, R, self.iterations)

    def _scores(self, objective: Callable[[np.ndarray], np.ndarray], U: np.ndarray) -> np.ndarray:
        """objective(U) as floats, the non-finite ones counted and ranked last (-inf)."""
        R = np.asarray(objective(U), dtype=float)
        bad = ~np.isfinite(R)
        if bad.any():
            self.nonfinite += int(bad.sum())
            R = np.where(bad, -np.inf, R)
        return R


@njit(cache=True)
def _moments(U, rows, floor):
    """Mean and standard deviation (floored per column) over the given rows of U (K, D)."""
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
        std[t] = max(np.sqrt(std[t] / len(rows)), floor[t])
    return mean, std


def cem_maximise(objective: Callable[[np.ndarray], np.ndarray], dim: int, rng: np.random.Generator, *,
                 mean=None, std: float = 1.0, bound: float = np.inf, samples: int = 200,
                 elites: int = 20, iterations: int = 50, min_std: float = 1e-6) -> GaussianCEM:
    """Maximise a batched objective over R^dim (samples (K, dim)) with CEM; returns the final state."""
    cem = GaussianCEM(mean=np.zeros(dim) if mean is None else np.asarray(mean, float).copy(),
                      std=np.full(dim, float(std)), lower=np.full(dim, -bound), upper=np.full(dim, bound),
                      samples=samples, elites=elites, min_std=min_std, rng=rng)
    cem.iterate(objective, iterations)
    return cem


@register("cem")
class CEMSolver(RobotSolver):
    """One robot's share of Dec-CEM: a :class:`GaussianCEM` over its (T, nu) controls,
    scored against joint samples drawn from the teammates' broadcast distributions (once
    per round).  It broadcasts its Gaussian (mean and std, (T, nu))."""

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        p, T = self.config.solvers.cem, self.config.planner.horizon
        self.ctx = ctx
        self.model = model = ctx.team.models[robot]
        self.objective = ctx.objective(robot)
        mean, _ = default_distribution(model, self.config)
        if p.warm_start:
            mean = shifted(previous, T, model)
        std = np.repeat((self.config.planner.init_std * model.half_range)[None], T, axis=0)
        escort = robot in ctx.team.escorts
        samples, elites = p.budget(escort)
        self.cem = GaussianCEM(mean=mean, std=std, lower=model.lower, upper=model.upper, samples=samples,
                               elites=elites, min_std=self.config.planner.min_std, rng=self.rng, scale=model.half_range)

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        p, models = self.config.solvers.cem, self.ctx.team.models
        others_U = {}
        for o in self.objective.others:  # (as many joint samples as the own: its budget)
            mean, std = others[o]
            others_U[o] = clipped_gaussian(self.rng, mean, std, self.cem.samples, models[o].lower, models[o].upper)
        self.cem.iterate(self.objective.condition(others_U), p.iterations)
        return self.cem.mean.copy(), self.cem.std.copy()

    def finish(self) -> RobotPlan:
        cem = self.cem
        first = cem.sample(1)[0, 0] if self.config.solvers.cem.action == "sample" else cem.mean[0]
        return RobotPlan(controls=cem.mean.copy(), first=np.array(first, dtype=float), reward=cem.best_reward,
                         stats=PlanStats(True, "converged" if cem.converged else "iterations", cem.iterations,
                                         {"nonfinite": cem.nonfinite,
                                          "final_std": float((cem.std / cem.scale).mean())}))

"""Three sampling planners as peers of Dec-CEM: iCEM, MPPI and predictive sampling.

Each is a :class:`~escortopt.solvers.base.RobotSolver` for one robot, usable per role, in the
decentralised team and in a process of its own, and scores its samples exactly as Dec-CEM
does (:class:`RoundObjective`): once per communication round it draws joint samples of
the teammates' controls from their broadcast distributions, and its own sample k is
scored against joint sample k by the robot's batched objective (the compiled kernels on
the ``numba`` backend).  A non-finite reward ranks last (it is taken as -inf, and
counted); a step in which no sample had a finite reward reports failure, so the team
applies the previous plan shifted.  Every standard deviation is a fraction of each
control's half-range, every sample is clipped to the robot's control bounds, and the
settings are ``[solvers.icem]``, ``[solvers.mppi]`` and ``[solvers.predictive_sampling]``.

* ``icem`` -- Pinneri et al. 2020, "Sample-efficient Cross-Entropy Method for Real-time
  Planning" (as martius-lab/iCEM's ``icem/controllers/icem.py``): colored noise, a
  population that decays by gamma per iteration, elites kept and shifted, the mean among
  the last iteration's samples, momentum, and the best sample executed.
* ``mppi`` -- Williams et al. 2017, information-theoretic MPC (as pytorch_mppi): weights
  exp(-(S - min S) / lambda) with the control cost lambda U^T Sigma^-1 eps in S.
* ``predictive-sampling`` -- MuJoCo MPC's default planner: the nominal plan and noisy
  copies of it, keep the best.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from escortopt.params import Config
from escortopt.problem import Objective, PlanningContext
from escortopt.robots import RobotModel
from escortopt.sampling import clipped_colored_gaussian, clipped_gaussian

from .base import Distribution, PlanStats, RobotPlan, RobotSolver, register, shifted


class RoundObjective:
    """Robot's objective for one communication round, as Dec-CEM scores it.

    ``n`` joint samples of the teammates the reward depends on are drawn once from their
    broadcast distributions ``others`` (clipped to their models' bounds); a batch U
    (k, T, nu), k <= n, is scored against the first k of them, own sample i against joint
    sample i.  Returns rewards (k,) with every non-finite one replaced by -inf (and
    counted in ``nonfinite``); ``evaluations`` counts the scored samples."""

    def __init__(self, objective: Objective, others: dict[int, Distribution], models: tuple[RobotModel, ...],
                 n: int, rng: np.random.Generator):
        self.objective, self.n = objective, n
        self.joint = {o: clipped_gaussian(rng, others[o][0], others[o][1], n, models[o].lower, models[o].upper)
                      for o in objective.others}
        self.scorers: dict[int, Callable[[np.ndarray], np.ndarray]] = {}
        self.evaluations = self.nonfinite = 0

    def __call__(self, U: np.ndarray) -> np.ndarray:
        k = len(U)
        if k > self.n:
            raise ValueError(f"{k} samples against {self.n} joint samples of the teammates")
        if k not in self.scorers:
            larger = [m for m in self.scorers if m > k and hasattr(self.scorers[m], "first")]
            if larger:  # the same reward, derived from a scorer against more of the joint samples
                self.scorers[k] = self.scorers[min(larger)].first(k)  # type: ignore[attr-defined]
            else:
                self.scorers[k] = self.objective.condition({o: J[:k] for o, J in self.joint.items()})
        R = np.asarray(self.scorers[k](U), dtype=float)
        finite = np.isfinite(R)
        if not finite.all():
            bad = ~finite
            self.nonfinite += int(bad.sum())
            R = np.where(bad, -np.inf, R)
        self.evaluations += k
        return R


class _Sampler(RobotSolver):
    """What the three samplers share: the robot, its objective, and the counters."""

    def _begin(self, ctx: PlanningContext, robot: int) -> None:
        self.ctx, self.robot = ctx, robot
        self.model = ctx.team.models[robot]
        self.objective = ctx.objective(robot)
        self.horizon = self.config.planner.horizon
        self.iterations = self.evaluations = self.nonfinite = 0

    def _round(self, others: dict[int, Distribution], n: int) -> RoundObjective:
        return RoundObjective(self.objective, others, self.ctx.team.models, n, self.rng)

    def _count(self, f: RoundObjective) -> None:
        self.evaluations += f.evaluations
        self.nonfinite += f.nonfinite

    def _stats(self, reward: float, **details) -> PlanStats:
        ok = bool(np.isfinite(reward))
        return PlanStats(ok, "iterations" if ok else "no finite reward", self.iterations,
                         {"evaluations": self.evaluations, "nonfinite": self.nonfinite, **details})


def _kept(fraction: float, elites: int) -> int:
    """How many of ``elites`` the fraction keeps (iCEM's int(elites x xi))."""
    return math.floor(fraction * elites + 1e-9)


@register("icem")
class ICEMSolver(_Sampler):
    """iCEM over one robot's (T, nu) controls (``[solvers.icem]``).

    A diagonal Gaussian whose samples are colored noise (power spectrum 1/f^beta along the
    horizon, each control separately).  Per iteration: ``samples`` fresh samples in a
    step's first iteration, then the previous population divided by ``decay`` (at least 2
    x elites; the decay runs on over the step's rounds); in the step's first iteration the
    best ``keep_fraction`` of the previous step's final elites, advanced by one step with a
    fresh last control, join the samples; in every later iteration the best
    ``keep_fraction`` of the last iteration's elites do (re-scored: the teammates' joint
    samples change with the round); the mean replaces the first sample in every round's
    last iteration.  The mean and std are refitted to the ``elites`` best with momentum
    (new = (1 - alpha) fit + alpha old).  Each step starts from the previous step's final
    mean shifted by one step (padded with the neutral control) and ``init_std``.  The plan
    is the best sample of the last iteration (``action = "best"``) or the mean.

    It broadcasts its Gaussian: the mean and the std (T, nu); its teammates sample it as
    white noise (the colour is not sent)."""

    def __init__(self, config: Config, rng: np.random.Generator):
        super().__init__(config, rng)
        self.last_mean: np.ndarray | None = None
        """The previous step's final mean (shifted into the next step)."""
        self.elites: np.ndarray | None = None
        """The last iteration's elites (E, T, nu), best first."""

    def sample(self, n: int) -> np.ndarray:
        """n clipped colored-noise samples (n, T, nu) of the current Gaussian."""
        return clipped_colored_gaussian(self.rng, self.mean, self.std, n, self.model.lower, self.model.upper,
                                        self.config.solvers.icem.beta)

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        s = self.config.solvers.icem
        self._begin(ctx, robot)
        model = self.model
        self.mean = model.clip(shifted(self.last_mean if self.last_mean is not None else previous,
                                       self.horizon, model))
        self.std = np.repeat((s.init_std * model.half_range)[None], self.horizon, axis=0)
        keep = _kept(s.keep_fraction, s.elites)
        self.shifted_elites: np.ndarray | None = None
        if s.shift_elites and keep > 0 and self.elites is not None:
            tail = self.sample(keep)[:, -1:]  # a fresh last control from the new step's distribution
            self.shifted_elites = np.concatenate([self.elites[:keep, 1:], tail], axis=1)
        self.elites = None
        self.population: int | None = None  # the last iteration's fresh samples
        self.best: np.ndarray | None = None
        self.best_reward = -np.inf

    def populations(self, iterations: int) -> list[int]:
        """The fresh samples of the next ``iterations`` iterations (the decay)."""
        s, n, sizes = self.config.solvers.icem, self.population, []
        for _ in range(iterations):
            n = s.samples if n is None else max(2 * s.elites, int(n / s.decay))
            sizes.append(n)
        return sizes

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        s = self.config.solvers.icem
        keep = _kept(s.keep_fraction, s.elites)
        sizes = self.populations(s.iterations)
        f = self._round(others, max(sizes) + keep)
        for j, n in enumerate(sizes):
            U = self.sample(n)
            if s.add_mean and j == len(sizes) - 1:
                U[0] = self.mean
            extra = self.shifted_elites if self.iterations == 0 else (
                self.elites[:keep] if s.keep_elites and self.elites is not None else None)
            if extra is not None and len(extra):
                U = np.concatenate([U, extra])
            R = f(U)
            order = np.argsort(-R, kind="stable")
            self.elites = U[order[: s.elites]]
            self.mean = (1 - s.momentum) * self.elites.mean(axis=0) + s.momentum * self.mean
            self.std = (1 - s.momentum) * self.elites.std(axis=0) + s.momentum * self.std
            self.best, self.best_reward = U[order[0]].copy(), float(R[order[0]])
            self.population = n
            self.iterations += 1
        self._count(f)
        return self.mean.copy(), np.maximum(self.std, s.broadcast_std * self.model.half_range)

    def finish(self) -> RobotPlan:
        s = self.config.solvers.icem
        U = self.best if s.action == "best" and self.best is not None else self.mean
        self.last_mean = self.mean.copy()
        return RobotPlan(controls=U.copy(), first=U[0].copy(), reward=self.best_reward,
                         stats=self._stats(self.best_reward, population=self.population,
                                           final_std=float((self.std / self.model.half_range).mean())))


@register("mppi")
class MPPISolver(_Sampler):
    """MPPI over one robot's (T, nu) controls (``[solvers.mppi]``).

    Per iteration: K perturbed plans V_k = clip(U + eps_k), eps_k ~ N(0, Sigma) with Sigma
    = diag((noise x half-range)^2), the clipped perturbation eps_k = V_k - U; the cost S_k
    = -reward(V_k) + c lambda sum_t (U_t - neutral)^T Sigma^-1 eps_kt (c: ``control_cost``,
    1 as pytorch_mppi, whose passive control is zero where ours is the neutral one), the
    weights w_k proportional to exp(-(S_k - min S) / lambda) (a non-finite reward weighs
    0), and U += sum_k w_k eps_k (a convex combination of the clipped samples: inside the
    bounds).  With c = 1 the plan tends to the mean of N(neutral, Sigma) reweighted by
    exp(reward / lambda), not to the reward's optimum: the control cost pulls it towards
    the neutral control, the more so the larger lambda / noise^2.  A step starts from
    the previous plan shifted by one step (padded with the neutral control); the plan is
    U and its first control is applied.  The reward reported is U's own, scored against
    the round's first joint sample.

    It broadcasts its plan as the mean and its noise as the std, N(U, Sigma)."""

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        s = self.config.solvers.mppi
        self._begin(ctx, robot)
        self.U = self.model.clip(shifted(previous, self.horizon, self.model))
        self.sigma = np.repeat((s.noise * self.model.half_range)[None], self.horizon, axis=0)
        self.neutral = self.model.neutral
        self.reward = -np.inf
        self.effective = float("nan")

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        s, lam = self.config.solvers.mppi, self.config.solvers.mppi.temperature
        f = self._round(others, s.samples)
        inv_var = 1.0 / self.sigma**2
        for _ in range(s.iterations):
            V = clipped_gaussian(self.rng, self.U, self.sigma, s.samples, self.model.lower, self.model.upper)
            eps = V - self.U
            S = -f(V)
            if s.control_cost:
                S = S + s.control_cost * lam * np.einsum("ktn,tn->k", eps, (self.U - self.neutral) * inv_var)
            w = mppi_weights(S, lam)
            if w is not None:
                # sum_k w_k eps_k: np.tensordot(w, eps, axes=1)'s own reshapes and dot, without its checks
                step = np.dot(w.reshape(1, -1), eps.reshape(len(w), -1)).reshape(eps.shape[1:])
                self.U = self.model.clip(self.U + step)
                self.effective = float(1.0 / np.sum(w**2))
            self.iterations += 1
        self.reward = float(f(self.U[None])[0])
        self._count(f)
        return self.U.copy(), self.sigma.copy()

    def finish(self) -> RobotPlan:
        return RobotPlan(controls=self.U.copy(), first=self.U[0].copy(), reward=self.reward,
                         stats=self._stats(self.reward, effective_samples=self.effective))


def mppi_weights(S: np.ndarray, temperature: float) -> np.ndarray | None:
    """MPPI's weights exp(-(S - min S) / lambda), normalised; a non-finite cost weighs 0;
    None when no cost is finite."""
    ok = np.isfinite(S)
    if ok.all():  # (the usual case: the same numbers, without the masks)
        w = np.exp(-(S - S.min()) / temperature)
        return w / w.sum()
    if not ok.any():
        return None
    w = np.where(ok, np.exp(-(np.where(ok, S, 0.0) - S[ok].min()) / temperature), 0.0)
    return w / w.sum()


@register("predictive-sampling")
class PredictiveSamplingSolver(_Sampler):
    """Predictive sampling over one robot's (T, nu) controls (``[solvers.predictive_sampling]``).

    Per iteration: the nominal plan and ``samples - 1`` copies with Gaussian noise (std
    ``noise`` x half-range on every control of every step, clipped) are scored and the
    best becomes the nominal (the nominal wins ties; it is re-scored each iteration, so in
    a new round against the new joint samples).  A step starts from the previous plan
    shifted by one step (padded with the neutral control); the plan is the nominal.  The
    cheapest baseline: no distribution is fitted.

    It broadcasts its nominal plan as the mean and its noise as the std."""

    def start(self, ctx: PlanningContext, robot: int, previous: np.ndarray | None) -> None:
        s = self.config.solvers.predictive_sampling
        self._begin(ctx, robot)
        self.nominal = self.model.clip(shifted(previous, self.horizon, self.model))
        self.std = np.repeat((s.noise * self.model.half_range)[None], self.horizon, axis=0)
        self.reward = -np.inf
        self.improvements = 0

    def improve(self, others: dict[int, Distribution]) -> Distribution:
        s = self.config.solvers.predictive_sampling
        f = self._round(others, s.samples)
        for _ in range(s.iterations):
            copies = clipped_gaussian(self.rng, self.nominal, self.std, s.samples - 1, self.model.lower,
                                      self.model.upper)
            C = np.concatenate([self.nominal[None], copies])
            R = f(C)
            k = int(np.argmax(R))  # the first best: the nominal on a tie
            self.improvements += k != 0
            self.nominal, self.reward = C[k].copy(), float(R[k])
            self.iterations += 1
        self._count(f)
        return self.nominal.copy(), self.std.copy()

    def finish(self) -> RobotPlan:
        return RobotPlan(controls=self.nominal.copy(), first=self.nominal[0].copy(), reward=self.reward,
                         stats=self._stats(self.reward, improvements=self.improvements))

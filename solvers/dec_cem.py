"""Decentralised CEM (paper Alg. 1 and 2, SPEC section 3).

Every robot runs its own :class:`~solvers.cem.GaussianCEM` over its own controls.  The
robots are coupled only through the product-distribution approximation: a robot scores
its samples against joint samples drawn from the OTHER robots' latest distributions, which
it knows only from messages on the :class:`~escortopt.comms.Channel`.

Per replanning step:

1. each robot initialises its distribution: ``N(0, init_std^2)`` (the paper), or the
   shifted previous mean with std ``init_std`` when ``planner.warm_start``;
2. for each of ``planner.rounds`` rounds, every robot reads what the channel has
   delivered (in the first round of a step: the others' final distributions of the
   previous step, shifted by one step), draws K joint samples of the others it depends
   on (once per round: the distributions they come from do not change within a round),
   runs ``planner.iterations`` CEM iterations (early stop on variance) and broadcasts
   its refined distribution.  All robots of a round plan on the same delivered
   snapshot, so the order in which this process visits them does not matter;
3. each robot applies the first control of its elite mean (``action = 'mean'``) or of a
   sample (``'sample'``, the paper).

A robot that has received nothing from another uses ``N(0, init_std^2)`` for it; the
tail of a shifted message is padded with the same default.
"""

from __future__ import annotations

import time

import numpy as np

from escortopt.comms import Channel
from escortopt.params import Config
from escortopt.problem import PlanningContext, Team
from escortopt.simulation import TeamPlan

from .cem import GaussianCEM


class DecCEM:
    """Team planner: one CEM per robot, exchanging distributions through a channel."""

    def __init__(self, channel_factory=Channel):
        self.channel_factory = channel_factory
        self.team: Team | None = None

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence) -> None:
        self.team, self.config = team, config
        self.rngs = [np.random.default_rng(s) for s in seed.spawn(len(team))]
        T = config.planner.horizon
        self.previous = np.zeros((len(team), T))
        self.channel = self.channel_factory(len(team))
        self.step = 0

    def _distribution_from(self, message, now: int) -> tuple[np.ndarray, np.ndarray]:
        """Another robot's distribution from its latest message, aligned to step ``now``.

        A message sent ``k`` steps ago is shifted by ``k`` (its first controls are in the
        past), the tail padded with the default ``N(0, init_std^2)``.
        """
        p = self.config.planner
        mean, std = np.zeros(p.horizon), np.full(p.horizon, p.init_std)
        if message is not None:
            sent, m, s = message
            k = now - sent
            if k < p.horizon:
                mean[: p.horizon - k], std[: p.horizon - k] = m[k:], s[k:]
        return mean, std

    def plan(self, ctx: PlanningContext) -> TeamPlan:
        cfg, p = self.config, self.config.planner
        R, T = len(self.team), p.horizon
        now = self.step
        self.step += 1
        elapsed = np.zeros(R)
        cems = []
        for r in range(R):
            t0 = time.perf_counter()
            mean = np.append(self.previous[r, 1:], 0.0) if p.warm_start else np.zeros(T)
            cems.append(GaussianCEM(mean=mean, std=np.full(T, p.init_std), bound=cfg.dynamics.u_max,
                                    samples=p.samples, elites=p.elites, min_std=p.min_std,
                                    rng=self.rngs[r]))
            elapsed[r] += time.perf_counter() - t0
        objectives = [ctx.objective(r) if ctx.active[r] else None for r in range(R)]

        for _ in range(p.rounds):
            inbox = [self.channel.receive(r) for r in range(R)]  # one snapshot per round
            for r in range(R):
                if objectives[r] is None:
                    continue
                t0 = time.perf_counter()
                obj, rng = objectives[r], self.rngs[r]
                others_U = {}
                for o in obj.others:
                    mean, std = self._distribution_from(inbox[r].get(o), now)
                    U = mean + std * rng.standard_normal((p.samples, T))
                    others_U[o] = np.clip(U, -cfg.dynamics.u_max, cfg.dynamics.u_max, out=U)
                cems[r].iterate(obj.condition(others_U), p.iterations)
                self.channel.broadcast(r, (now, cems[r].mean.copy(), cems[r].std.copy()))
                elapsed[r] += time.perf_counter() - t0
            self.channel.end_round()

        controls = np.array([c.mean for c in cems])
        if p.action == "sample":
            first = np.array([c.sample(1)[0, 0] for c in cems])
        else:
            first = controls[:, 0].copy()
        for r in range(R):
            if not ctx.active[r]:
                controls[r] = 0.0
                first[r] = 0.0
        self.previous = controls
        stats = [{"solver": "dec-cem", "success": True, "time_s": float(elapsed[r]),
                  "iterations": cems[r].iterations, "reward": cems[r].best_reward,
                  "nonfinite": cems[r].nonfinite, "final_std": float(cems[r].std.mean())}
                 for r in range(R)]
        return TeamPlan(controls=controls, first=first, stats=stats)

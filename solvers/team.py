"""The decentralised team planner: any solver per robot, coupled only through messages.

Per replanning step (paper Alg. 1, with a :class:`~solvers.base.RobotSolver` per robot):

1. every robot's solver starts the step (CEM: ``N(0, init_std^2)``, or the shifted previous
   mean when ``planner.warm_start``; gradient solvers warm-start from the shifted plan);
2. for each of ``planner.rounds`` rounds, every robot reads what the channel has
   delivered -- in the first round of a step, the teammates' final distributions of the
   previous step, shifted by one step -- improves its plan (``improve``) and broadcasts
   the result.  All robots of a round plan on the same delivered snapshot, so the order in
   which this process visits them does not matter;
3. every robot applies the first control of its plan.

A teammate not heard from yet is taken as ``N(0, init_std^2)``; the tail of a shifted
message is padded with the same default.  A solver that raises, reports
``success = False`` or returns non-finite controls does not stop the episode: that robot
applies its previous plan shifted by one step and the step's statistics record the
failure (``success``, ``status``, ``fallback``).
"""

from __future__ import annotations

import time
from typing import Mapping

import numpy as np

from escortopt.comms import Channel
from escortopt.params import Config
from escortopt.problem import PlanningContext, Team
from escortopt.simulation import TeamPlan

from .base import Distribution, make_solver, shifted


class DecentralisedTeam:
    """Team planner (a :class:`escortopt.TeamPlanner`).

    solvers: one solver name for every robot (``"cem"``) or one per role
    (``{"pa": "ipopt", "ea": "cem"}``); channel_factory builds the channel from the number
    of robots.
    """

    def __init__(self, solvers: str | Mapping[str, str] = "cem", channel_factory=Channel):
        self.solvers = solvers
        self.channel_factory = channel_factory
        self.team: Team | None = None

    def solver_name(self, role: str) -> str:
        return self.solvers if isinstance(self.solvers, str) else self.solvers[role]

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence, channel: Channel | None = None) -> None:
        """A new episode; ``channel`` is the episode's (else one from channel_factory)."""
        self.team, self.config = team, config
        rngs = [np.random.default_rng(s) for s in seed.spawn(len(team))]
        self.robots = [make_solver(self.solver_name(role), config, rng) for role, rng in zip(team.roles, rngs)]
        self.previous: list[np.ndarray | None] = [None] * len(team)
        self.channel = channel if channel is not None else self.channel_factory(len(team))
        self.step = 0

    def _distribution_from(self, message, now: int) -> Distribution:
        """A teammate's distribution from its latest message, aligned to step ``now``."""
        p = self.config.planner
        mean, std = np.zeros(p.horizon), np.full(p.horizon, p.init_std)
        if message is not None:
            sent, m, s = message
            k = now - sent
            if k < p.horizon:
                mean[: p.horizon - k], std[: p.horizon - k] = m[k:], s[k:]
        return mean, std

    def plan(self, ctx: PlanningContext) -> TeamPlan:
        p = self.config.planner
        R, T = len(self.team), p.horizon
        now = self.step
        self.step += 1
        elapsed = np.zeros(R)
        errors: list[str | None] = [None] * R

        def timed(r, fn, *args):
            t0 = time.perf_counter()
            try:
                return fn(*args)
            except Exception as exc:  # a failing solver is data, not a crash
                errors[r] = f"{type(exc).__name__}: {exc}"
                return None
            finally:
                elapsed[r] += time.perf_counter() - t0

        active = [r for r in range(R) if ctx.active[r]]
        for r in active:
            timed(r, self.robots[r].start, ctx, r, self.previous[r])
        for _ in range(p.rounds):
            inbox = [self.channel.receive(r) for r in range(R)]  # one snapshot per round
            for r in active:
                if errors[r] is not None:
                    continue
                others = {o: self._distribution_from(inbox[r].get(o), now) for o in range(R) if o != r}
                dist = timed(r, self.robots[r].improve, others)
                if dist is not None:
                    self.channel.broadcast(r, (now, np.asarray(dist[0], float).copy(),
                                               np.asarray(dist[1], float).copy()))
            self.channel.end_round()

        controls, first, stats = np.zeros((R, T)), np.zeros(R), []
        for r in range(R):
            name = self.robots[r].name
            if r not in active:
                stats.append({"solver": name, "success": True, "status": "inactive", "iterations": 0,
                              "time_s": 0.0, "reward": None})
                continue
            plan = timed(r, self.robots[r].finish) if errors[r] is None else None
            ok = (plan is not None and bool(plan.stats.get("success", False))
                  and np.all(np.isfinite(plan.controls)) and np.isfinite(plan.first))
            if ok:
                controls[r], first[r] = plan.controls, plan.first
                st = {"solver": name, **plan.stats, "reward": _finite_or_none(plan.reward)}
            else:
                controls[r] = shifted(self.previous[r], T)
                first[r] = controls[r, 0]
                status = errors[r] or (plan.stats.get("status", "failed") if plan is not None else "failed")
                if plan is not None and plan.stats.get("success", False):
                    status = "non-finite controls"
                st = {"solver": name, **(plan.stats if plan is not None else {}), "success": False,
                      "status": status, "fallback": "previous plan shifted",
                      "reward": _finite_or_none(plan.reward) if plan is not None else None}
                st.setdefault("iterations", 0)
            st["time_s"] = float(elapsed[r])
            stats.append(st)
            self.previous[r] = controls[r].copy()
        return TeamPlan(controls=controls, first=first, stats=stats)


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None

"""The decentralised team planner: any solver per robot, coupled only through messages.

Per replanning step (paper Alg. 1, with a :class:`~escortopt.solvers.base.RobotSolver` per robot):

1. every robot's solver starts the step (CEM: ``N(0, init_std^2)``, or the shifted previous
   mean when ``solvers.cem.warm_start``; gradient solvers warm-start from the shifted plan);
2. for each of ``planner.rounds`` rounds, every robot reads what the channel has
   delivered -- in the first round of a step, the teammates' final distributions of the
   previous step, shifted by one step -- improves its plan (``improve``) and broadcasts
   the result.  All robots of a round plan on the same delivered snapshot, so the order in
   which this process visits them does not matter;
3. every robot applies the first control of its plan.

A teammate not heard from yet is taken as ``N(neutral, (init_std x half-range)^2)`` of its
model (:func:`~escortopt.solvers.base.default_distribution`); the tail of a shifted message is
padded with the same default.  A solver that raises, reports
``success = False`` or returns non-finite controls does not stop the episode: that robot
applies its previous plan shifted by one step and the step's statistics record the
failure (``success``, ``status``, ``fallback``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from escortopt.comms import Channel
from escortopt.params import Config
from escortopt.problem import PlanningContext, Team
from escortopt.simulation import TeamPlan

from .base import Distribution, RobotSolver, default_distribution, make_solver, parse_solver_spec, shifted


class RobotAgent:
    """One robot's side of the team: its solver, its previous plan, what it makes of its
    messages, and its failure handling.  It sees only its own planning context (with its
    own belief) and the messages the channel delivered to it; the team planner moves the
    messages.  The same agent runs in this process (:class:`DecentralisedTeam`) or in a
    process of its own (:class:`escortopt.solvers.processes.ProcessTeam`).
    """

    def __init__(self, robot: int, solver: RobotSolver, config: Config):
        self.robot, self.solver, self.config = robot, solver, config
        self.models = Team.from_config(config).models
        self.previous: np.ndarray | None = None
        self._defaults: dict[int, Distribution] = {}

    def _timed(self, fn, *args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        except Exception as exc:  # a failing solver is data, not a crash
            if self.error is None:
                self.error = f"{type(exc).__name__}: {exc}"
            return None
        finally:
            self.elapsed += time.perf_counter() - t0

    def distribution_from(self, sender: int, message, now: int) -> Distribution:
        """A teammate's distribution from its latest message, aligned to step ``now``."""
        p = self.config.planner
        if sender not in self._defaults:  # (the same for every message: made once)
            self._defaults[sender] = default_distribution(self.models[sender], self.config)
        mean, std = (a.copy() for a in self._defaults[sender])
        if message is not None:
            sent, m, s = message
            k = now - sent
            if k < p.horizon:
                mean[: p.horizon - k], std[: p.horizon - k] = m[k:], s[k:]
        return mean, std

    def start(self, ctx: PlanningContext, now: int) -> None:
        self.now, self.elapsed, self.error = now, 0.0, None
        self._timed(self.solver.start, ctx, self.robot, self.previous)

    def improve(self, inbox: dict[int, Any], n_robots: int) -> tuple | None:
        """One round: returns the message to broadcast, or None after a failure."""
        if self.error is not None:
            return None
        others = {o: self.distribution_from(o, inbox.get(o), self.now) for o in range(n_robots) if o != self.robot}
        dist = self._timed(self.solver.improve, others)
        if dist is None:
            return None
        return (self.now, np.asarray(dist[0], float).copy(), np.asarray(dist[1], float).copy())

    def finish(self) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """The step's plan (T, nu), the control (nu,) to apply, and the statistics; a failed
        or non-finite plan becomes the previous plan shifted, recorded as a failure."""
        T, name, model = self.config.planner.horizon, self.solver.name, self.models[self.robot]
        plan = self._timed(self.solver.finish) if self.error is None else None
        ok = (plan is not None and bool(plan.stats.success)
              and np.all(np.isfinite(plan.controls)) and np.all(np.isfinite(plan.first)))
        if ok and plan is not None:
            controls = np.asarray(plan.controls, float).reshape(T, model.nu)
            first = np.asarray(plan.first, float).reshape(model.nu)
            st = {"solver": name, **plan.stats.to_dict(), "reward": _finite_or_none(plan.reward)}
        else:
            controls = shifted(self.previous, T, model)
            first = controls[0].copy()
            status = self.error or (plan.stats.status if plan is not None else "failed")
            if plan is not None and plan.stats.success:
                status = "non-finite controls"
            st = {"solver": name, **(plan.stats.to_dict() if plan is not None else {"iterations": 0}),
                  "success": False, "status": status, "fallback": "previous plan shifted",
                  "reward": _finite_or_none(plan.reward) if plan is not None else None}
        st["time_s"] = float(self.elapsed)
        self.previous = controls.copy()
        return controls, first, st


class DecentralisedTeam:
    """Team planner (a :class:`escortopt.TeamPlanner`) with every agent in this process.

    solvers: one solver name for every robot (``"cem"``) or one per role
    (``{"pa": "ipopt", "ea": "cem"}`` or ``"pa=ipopt,ea=cem"``); channel_factory builds a
    channel from the number of robots when ``reset`` is not given the episode's.
    """

    def __init__(self, solvers: str | Mapping[str, str] = "cem", channel_factory=Channel):
        if isinstance(solvers, str) and "=" in solvers:
            solvers = parse_solver_spec(solvers)
        self.solvers = solvers
        self.channel_factory = channel_factory
        self.team: Team | None = None

    def solver_name(self, role: str) -> str:
        return self.solvers if isinstance(self.solvers, str) else self.solvers[role]

    def reset(self, team: Team, config: Config, seed: np.random.SeedSequence, channel: Channel | None = None) -> None:
        """A new episode; ``channel`` is the episode's (else one from channel_factory)."""
        self.team, self.config = team, config
        self.channel = channel if channel is not None else self.channel_factory(len(team))
        self.step = 0
        self._start_agents([self.solver_name(role) for role in team.roles], seed.spawn(len(team)))

    def _start_agents(self, names: list[str], seeds: list[np.random.SeedSequence]) -> None:
        self.agents = [RobotAgent(r, make_solver(name, self.config, np.random.default_rng(sd)), self.config)
                       for r, (name, sd) in enumerate(zip(names, seeds, strict=True))]
        self.names = names

    def _call(self, method: str, args: dict[int, tuple]) -> dict[int, Any]:
        """Call ``method`` on the agents in ``args`` (one after the other, here)."""
        return {r: getattr(self.agents[r], method)(*a) for r, a in args.items()}

    def close(self) -> None:
        """Nothing to release for in-process agents."""

    def plan(self, ctx: PlanningContext) -> TeamPlan:
        if self.team is None:
            raise RuntimeError("plan() before reset()")
        R, T = len(self.team), self.config.planner.horizon
        models = self.team.models
        now = self.step
        self.step += 1
        active = [r for r in range(R) if ctx.active[r]]
        # each agent sees its own belief only
        own = {r: dataclasses.replace(ctx, belief=ctx.belief_of(r), beliefs=None) for r in active}
        self._call("start", {r: (own[r], now) for r in active})
        for _ in range(self.config.planner.rounds):
            inbox = {r: self.channel.receive(r) for r in active}  # one snapshot per round
            sent = self._call("improve", {r: (inbox[r], R) for r in active})
            for r in active:
                if sent[r] is not None:
                    self.channel.broadcast(r, sent[r])
            self.channel.end_round()
        done = self._call("finish", {r: () for r in active})
        controls = [shifted(None, T, m) for m in models]
        first = [c[0].copy() for c in controls]
        stats = []
        for r in range(R):
            if r in done:
                controls[r], first[r], st = done[r]
            else:
                st = {"solver": self.names[r], "success": True, "status": "inactive", "iterations": 0,
                      "time_s": 0.0, "reward": None}
            stats.append(st)
        return TeamPlan(controls=controls, first=first, stats=stats)


def _finite_or_none(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None

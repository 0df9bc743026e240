"""Robots as separate processes: every robot's agent in a process of its own.

:class:`ProcessTeam` is :class:`~escortopt.solvers.team.DecentralisedTeam` with each
:class:`~escortopt.solvers.team.RobotAgent` living in its own (spawned) process.  The processes
share no state: each gets its planning context (the team's poses and its OWN belief), and
the messages the channel delivered to it, through its queue, and answers with the message
it broadcasts or its plan.  The channel -- delays, losses -- stays in the parent, so the
two teams differ only in where the agents run: with the same seeds they give the same
episode, and the agents of one round plan at the same time on different cores.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
from typing import Any

import numpy as np

from escortopt.params import Config

from .team import DecentralisedTeam, RobotAgent

REPLY_TIMEOUT_S = 600.0
"""How long the parent waits for one robot's answer before declaring its process dead."""


def _agent_process(robot: int, solver: str, config: dict, seed: np.random.SeedSequence, inbox, outbox) -> None:
    """The loop of one robot's process: run the agent's methods on request."""
    import os

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from .base import make_solver

    cfg = Config.from_dict(config)
    agent = RobotAgent(robot, make_solver(solver, cfg, np.random.default_rng(seed)), cfg)
    while True:
        request = inbox.get()
        if request is None:
            return
        method, args = request
        try:
            outbox.put(("ok", getattr(agent, method)(*args)))
        except BaseException as exc:  # reported to the parent, which decides
            outbox.put(("error", f"{type(exc).__name__}: {exc}"))


class ProcessTeam(DecentralisedTeam):
    """Team planner with one process per robot (``escortopt run --decentralised processes``)."""

    def _start_agents(self, names: list[str], seeds: list[np.random.SeedSequence]) -> None:
        self.close()
        ctx = mp.get_context("spawn")
        self.names = names
        self.queues = [(ctx.Queue(), ctx.Queue()) for _ in names]
        self.procs = [ctx.Process(target=_agent_process, args=(r, name, self.config.to_dict(), sd, q_in, q_out),
                                  name=f"escortopt-robot-{r}", daemon=True)
                      for r, (name, sd, (q_in, q_out)) in enumerate(zip(names, seeds, self.queues, strict=True))]
        for p in self.procs:
            p.start()

    def _call(self, method: str, args: dict[int, tuple]) -> dict[int, Any]:
        """Send every request first (the robots work at the same time), then gather."""
        for r, a in args.items():
            self.queues[r][0].put((method, a))
        out = {}
        for r in args:
            try:
                status, value = self.queues[r][1].get(timeout=REPLY_TIMEOUT_S)
            except queue.Empty:
                raise RuntimeError(f"robot {r}'s process did not answer {method!r} within {REPLY_TIMEOUT_S} s "
                                   f"(alive: {self.procs[r].is_alive()})") from None
            if status != "ok":
                raise RuntimeError(f"robot {r}'s process failed in {method!r}: {value}")
            out[r] = value
        return out

    def close(self) -> None:
        """Stop the robots' processes."""
        for (q_in, _), p in zip(getattr(self, "queues", []), getattr(self, "procs", []), strict=True):
            if p.is_alive():
                q_in.put(None)
        for p in getattr(self, "procs", []):
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
        self.procs, self.queues = [], []

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass

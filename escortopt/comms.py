"""The communication channel between robots: the single place where message timing,
delay and loss are modelled.

Robots never read each other's state; they :meth:`~Channel.broadcast` a message and
:meth:`~Channel.receive` (latest distribution per sender) or :meth:`~Channel.collect`
(every measurement batch) what has been delivered to them.  Time on the channel is
counted in *exchanges*: :meth:`~Channel.end_round` ends one (a planning round, or the
measurement exchange at the start of a step).  A message sent during exchange ``n`` is
delivered at the end of exchange ``n + delay``, separately to each other robot, and is
lost for that robot with probability ``loss`` -- and, beyond the comms range, with the
further probability ``1 - exp(-(d - range) / range_scale)`` for the sender-receiver
distance ``d`` at sending time.  In a blackout nothing is delivered.  The default
(:class:`~escortopt.params.Comms` ()) is synchronous and lossless.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .params import Comms

PLAN, MEASUREMENT = "plan", "meas"
"""Message kinds: planner distributions (latest per sender kept) and measurement batches
(every one kept until collected)."""


class Channel:
    """Broadcast channel among ``n_robots`` robots with the fault model ``comms``."""

    def __init__(self, n_robots: int, comms: Comms | None = None, rng: np.random.Generator | None = None):
        self.n_robots = n_robots
        self.comms = Comms() if comms is None else comms
        self.rng = np.random.default_rng(0) if rng is None else rng
        self.positions = np.zeros((n_robots, 2))
        self.exchange = 0
        self._in_flight: list[tuple[int, int, str, Any, np.ndarray]] = []  # (due, sender, kind, msg, receivers)
        self._latest: list[dict[int, Any]] = [{} for _ in range(n_robots)]
        self._queued: list[list[tuple[int, Any]]] = [[] for _ in range(n_robots)]
        self.sent = self.delivered = self.lost = 0

    def set_positions(self, positions: np.ndarray) -> None:
        """The robots' positions (R, 2), for the distance-dependent loss."""
        self.positions = np.asarray(positions, dtype=float).reshape(self.n_robots, 2).copy()

    def _receivers(self, sender: int) -> np.ndarray:
        """Who will get a message from ``sender`` (losses are drawn when it is sent)."""
        c = self.comms
        others = np.array([r for r in range(self.n_robots) if r != sender], dtype=int)
        if c.blackout:
            return others[:0]
        if c.loss == 0.0 and c.range is None:  # the default: no draw, so no randomness used
            return others
        d = np.linalg.norm(self.positions[others] - self.positions[sender], axis=1)
        return others[self.rng.random(len(others)) < keep_probability(d, c)]

    def broadcast(self, sender: int, message: Any, kind: str = PLAN) -> None:
        """Send ``message`` from ``sender`` to every other robot."""
        receivers = self._receivers(sender)
        self.sent += self.n_robots - 1
        self.lost += self.n_robots - 1 - len(receivers)
        self._in_flight.append((self.exchange + self.comms.delay, sender, kind, message, receivers))

    def end_round(self) -> None:
        """End the current exchange: deliver every message now due."""
        due = [m for m in self._in_flight if m[0] <= self.exchange]
        self._in_flight = [m for m in self._in_flight if m[0] > self.exchange]
        for _, sender, kind, message, receivers in due:
            for r in receivers:
                if kind == PLAN:
                    self._latest[r][sender] = message
                else:
                    self._queued[r].append((sender, message))
                self.delivered += 1
        self.exchange += 1

    def receive(self, receiver: int) -> dict[int, Any]:
        """The latest planner message delivered to ``receiver`` from each sender (a copy)."""
        return dict(self._latest[receiver])

    def collect(self, receiver: int) -> list[tuple[int, Any]]:
        """Every measurement batch delivered to ``receiver`` since the last call, as
        (sender, batch) pairs in delivery order."""
        out, self._queued[receiver] = self._queued[receiver], []
        return out

    def stats(self) -> dict[str, int]:
        return {"sent": self.sent, "delivered": self.delivered, "lost": self.lost}


def keep_probability(distance, comms: Comms):
    """Probability that one message over ``distance`` (a number or an array) reaches its
    receiver."""
    d = np.asarray(distance, dtype=float)
    if comms.blackout:
        return np.zeros_like(d)
    if comms.range is None:
        return np.full_like(d, 1.0 - comms.loss)
    return (1.0 - comms.loss) * np.exp(-np.maximum(d - comms.range, 0.0) / comms.range_scale)

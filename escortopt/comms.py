"""The communication channel between robots: the single place where message timing,
delay and loss are modelled.

Robots never read each other's state; they :meth:`~Channel.broadcast` a message and
:meth:`~Channel.receive` what has been delivered to them.  Messages sent during a round
are delivered by :meth:`~Channel.end_round`.  This synchronous channel delivers every
message to every other robot at the end of the round it was sent in; a receiver keeps
the latest message from each sender.
"""

from __future__ import annotations

from typing import Any


class Channel:
    """Synchronous, lossless broadcast among ``n_robots`` robots."""

    def __init__(self, n_robots: int):
        self.n_robots = n_robots
        self._outbox: list[tuple[int, Any]] = []
        self._inbox: list[dict[int, Any]] = [{} for _ in range(n_robots)]
        self.sent = 0
        self.delivered = 0

    def broadcast(self, sender: int, message: Any) -> None:
        """Queue ``message`` from ``sender`` for every other robot."""
        self._outbox.append((sender, message))
        self.sent += 1

    def end_round(self) -> None:
        """Deliver what was sent this round (the latest message per sender wins)."""
        for sender, message in self._outbox:
            for r in range(self.n_robots):
                if r != sender:
                    self._inbox[r][sender] = message
                    self.delivered += 1
        self._outbox.clear()

    def receive(self, receiver: int) -> dict[int, Any]:
        """The latest message delivered to ``receiver`` from each sender (a copy)."""
        return dict(self._inbox[receiver])

"""Decentralised CEM (paper Alg. 1 and 2; docs/model.md).

Every robot runs its own CEM (:class:`~escortopt.solvers.cem.CEMSolver`) over its own controls.
The robots are coupled only through the product-distribution approximation: a robot
scores its samples against joint samples drawn from the OTHER robots' latest
distributions, which it knows only from messages on the
:class:`~escortopt.comms.Channel`.  The round structure, the message alignment and the
failure handling are those of :class:`~escortopt.solvers.team.DecentralisedTeam`.
"""

from __future__ import annotations

from escortopt.comms import Channel

from .team import DecentralisedTeam


class DecCEM(DecentralisedTeam):
    """The paper's planner: a CEM on every robot."""

    def __init__(self, channel_factory=Channel):
        super().__init__("cem", channel_factory)

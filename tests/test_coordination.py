"""A two-escort problem that only coordination solves.

Object A is worth more than object B (its variance is larger), and escort 1 can reach
only A.  An escort that knows escort 1's plan should cover B; an escort that hears
nothing assumes its teammate flies straight (the default distribution) and goes for A
too, leaving B unmeasured.  Coordination happens only through the channel, so a channel
that delivers nothing must lose it.
"""

import numpy as np
import pytest

from escortopt import Belief, Config, PlanningContext, Team
from escortopt.belief import visit_counts
from escortopt.comms import Channel
from escortopt.params import Comms, Planner, Scenario, Solvers
from escortopt.solvers import DecCEM
from escortopt.solvers.cem_settings import Cem

A, B = (45.0, 72.0), (45.0, 28.0)


def DeafChannel(n_robots):
    """Every message is lost: a blackout."""
    return Channel(n_robots, Comms(blackout=True))


def _covered(channel_factory, seed):
    cfg = Config(method="mi-ucb", escorts=2, seed=0, scenario=Scenario(objects=(A, B)),
                 planner=Planner(rounds=2, horizon=10), solvers=Solvers(cem=Cem(samples=200, elites=20, iterations=5)))
    team = Team.from_config(cfg)
    states = np.array([[10, 50, 0], [30, 88, 0], [30, 50, 0]], float)  # PA, escort 1, escort 2
    belief = Belief(mean=np.array([A, B]), info=np.array([1 / 25, 1 / 1.5]))
    ctx = PlanningContext(cfg, team, states, belief, (True,) * 3)
    planner = DecCEM(channel_factory=channel_factory)
    planner.reset(team, cfg, np.random.SeedSequence(seed))
    for _ in range(2):  # the second step knows the first step's plans
        plan = planner.plan(ctx)
    return [visit_counts(ctx.positions(r, plan.controls[r][None]), belief.mean, cfg.sensor.range)[0] > 0
            for r in (1, 2)]


@pytest.mark.parametrize("seed", range(3))
def test_coordinated_escorts_split_between_the_objects(seed):
    e1, e2 = _covered(Channel, seed)
    assert e1[0] and not e1[1], "escort 1 covers A"
    assert e2[1] and not e2[0], "escort 2, knowing that, covers B"


@pytest.mark.parametrize("seed", range(3))
def test_without_messages_both_escorts_go_for_the_better_object(seed):
    e1, e2 = _covered(DeafChannel, seed)
    assert e1[0] and e2[0]
    assert not (e1[1] or e2[1]), "nobody covers B"

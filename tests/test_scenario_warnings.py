"""The scenario's warnings about its size: an estimate of the episode's time."""

from __future__ import annotations

import dataclasses

import numpy as np

from escortopt import Config
from escortopt.simulation import SLOW_EPISODE, episode_time_estimate, scenario_warnings


def _config(n: int, **task) -> Config:
    cfg = Config()
    return cfg.replace(scenario=dataclasses.replace(cfg.scenario, n_objects=n),
                       task=dataclasses.replace(cfg.task, **task))


def test_very_many_objects_are_warned_with_an_estimate_of_the_time():
    """100,000 objects at the defaults (3 robots, up to 100 steps): about 90 minutes; the
    paper's 20 objects and a short episode of many objects give no warning."""
    (note,) = scenario_warnings(_config(100_000), objects=np.full((100_000, 2), 70.0))
    assert note.startswith("100000 objects: the episode may take about 90 min (about 0.18 ms per object")
    assert episode_time_estimate(_config(100_000)) == 5400.0
    assert scenario_warnings(Config()) == []
    assert episode_time_estimate(_config(100_000, time_limit=10.0)) < SLOW_EPISODE
    assert episode_time_estimate(_config(10_000)) < SLOW_EPISODE < episode_time_estimate(_config(12_000))

"""Shared fixtures: small, fast configurations for closed-loop tests."""

import pytest

from escortopt.params import Config, Planner, Solvers, Task
from escortopt.solvers.cem_settings import Cem


def small_config(method: str = "se", escorts: int = 1, seed: int = 0, time_limit: float = 8.0, **kw) -> Config:
    """A tiny planner and a short time limit: an episode in well under a second."""
    return Config(method=method, escorts=escorts, seed=seed,
                  planner=Planner(rounds=2, horizon=8), solvers=Solvers(cem=Cem(samples=40, elites=6, iterations=2)),
                  task=Task(time_limit=time_limit), **kw)


@pytest.fixture
def small():
    return small_config

"""Robots as separate processes give the same episode as the in-process team."""

import numpy as np
import pytest

from escortopt import run_episode
from escortopt.params import Comms
from escortopt.solvers import DecentralisedTeam, ProcessTeam

from .conftest import small_config


@pytest.mark.parametrize("comms", [Comms(), Comms(loss=0.4, delay=1)])
def test_processes_give_the_in_process_episode(comms):
    cfg = small_config("se", 2, seed=3, time_limit=8).replace(comms=comms)
    here = run_episode(cfg, DecentralisedTeam("cem"))
    team = ProcessTeam("cem")
    there = run_episode(cfg, team)
    np.testing.assert_array_equal(np.asarray(here.poses), np.asarray(there.poses))
    np.testing.assert_array_equal(np.asarray(here.controls), np.asarray(there.controls))
    assert here.to_dict()["channel"] == there.to_dict()["channel"]
    assert team.procs == []  # the episode closed the robots' processes


def test_processes_run_a_solver_per_role():
    cfg = small_config("mi-ucb", 1, time_limit=4)
    r = run_episode(cfg, ProcessTeam({"pa": "ipopt", "ea": "cem"}))
    assert [s["solver"] for s in r.plan_stats[0]] == ["ipopt", "cem"]


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_processes_with_searching_escorts():
    """Detection-aware prediction, negative information and p_D < 1 in separate
    processes: the same episode as in process (with lossy comms, so each robot's own
    full-covariance belief differs from the fused one)."""
    from dataclasses import replace

    from escortopt.params import BeliefSettings

    cfg = small_config("se", 2, seed=5, time_limit=6).replace(comms=Comms(loss=0.3))
    cfg = cfg.replace(planner=replace(cfg.planner, prediction="detection"),
                      belief=BeliefSettings(negative_information=True),
                      sensor=replace(cfg.sensor, detection_probability=0.8))
    here = run_episode(cfg, DecentralisedTeam("cem"))
    there = run_episode(cfg, ProcessTeam("cem"))
    np.testing.assert_array_equal(np.asarray(here.controls), np.asarray(there.controls))
    np.testing.assert_array_equal(np.asarray(here.belief_var), np.asarray(there.belief_var))

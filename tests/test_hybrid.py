"""CEM then IPOPT (or iLQR): never worse than its CEM on the reference objective, polishes when it can."""

import numpy as np
import pytest

from escortopt import run_episode
from escortopt.solvers import DecentralisedTeam, make_solver

from .conftest import small_config
from .test_gradient_solvers import pa_context


@pytest.mark.parametrize("name", ["cem+ipopt", "cem+ilqr"])
def test_polish_never_loses_to_the_cem_plan_and_usually_gains(name):
    gains = []
    for seed in range(3):
        ctx, _ = pa_context(((30.0, 52.0), (45.0, 47.0)), heading=0.4)
        cfg = ctx.config
        hybrid = make_solver(name, cfg, np.random.default_rng(seed))
        hybrid.start(ctx, 0, None)
        others = {}
        for _ in range(cfg.planner.rounds):
            hybrid.improve(others)
        plan = hybrid.finish()
        assert plan.stats["success"]
        if plan.stats["status"] == "polished":
            assert plan.reward == plan.stats["reference_polished"] > plan.stats["reference_cem"]
        assert plan.reward >= plan.stats["reference_cem"] - 1e-12
        gains.append(plan.stats["reference_polished"] - plan.stats["reference_cem"])
    assert max(gains) > 0  # the gradient solver finds the last digits CEM leaves


@pytest.mark.parametrize("name", ["cem+ipopt", "cem+ilqr"])
def test_hybrid_runs_a_closed_loop_episode_for_every_role(name):
    r = run_episode(small_config("se", 1, time_limit=4), DecentralisedTeam(name))
    assert all(s["solver"] == name and s["success"] for step in r.plan_stats for s in step)
    polisher = name.split("+")[1]
    assert all(f"{polisher}_iterations" in s for step in r.plan_stats for s in step)

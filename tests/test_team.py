"""The team planner: any solver per role, and solver failures survived and recorded."""

import numpy as np
import pytest

from escortopt import run_episode
from escortopt.solvers import DecentralisedTeam, PlanStats, RobotPlan, RobotSolver, register

from .conftest import small_config


@register("test-raises")
class Raises(RobotSolver):
    def start(self, ctx, robot, previous):
        self.T, self.nu = ctx.config.planner.horizon, ctx.team.models[robot].nu

    def improve(self, others):
        raise RuntimeError("solver exploded")

    def finish(self):  # pragma: no cover - never reached
        raise AssertionError


@register("test-nan")
class ReturnsNaN(RobotSolver):
    def start(self, ctx, robot, previous):
        self.T, self.nu = ctx.config.planner.horizon, ctx.team.models[robot].nu

    def improve(self, others):
        return np.zeros((self.T, self.nu)), np.ones((self.T, self.nu))

    def finish(self):
        return RobotPlan(controls=np.full((self.T, self.nu), np.nan), first=np.full(self.nu, np.nan), reward=np.nan,
                         stats=PlanStats(True, "ok", 1))


@register("test-unconverged")
class Unconverged(ReturnsNaN):
    def finish(self):
        return RobotPlan(controls=np.full((self.T, self.nu), 0.5), first=np.full(self.nu, 0.5), reward=-1.0,
                         stats=PlanStats(False, "Maximum_Iterations_Exceeded", 1))


@pytest.mark.parametrize("name, status", [("test-raises", "RuntimeError: solver exploded"),
                                          ("test-nan", "non-finite controls"),
                                          ("test-unconverged", "Maximum_Iterations_Exceeded")])
def test_failing_solver_is_survived_and_recorded(name, status):
    cfg = small_config("se", 1, time_limit=6)
    r = run_episode(cfg, DecentralisedTeam({"pa": "cem", "ea": name}))
    assert len(r.times) >= 1  # the episode went on
    ea_stats = [step[1] for step in r.plan_stats]
    assert all(not s["success"] and s["status"] == status for s in ea_stats)
    assert all(s["fallback"] == "previous plan shifted" for s in ea_stats)
    assert all(step[0]["success"] for step in r.plan_stats)  # the PA is unaffected
    # the fallback is the shifted previous plan: zeros here, since there never was one
    assert np.all(np.asarray(r.controls)[:, 1] == 0.0)
    assert r.to_dict()["solver_failures"] == len(r.times)


def test_solver_per_role_and_unknown_solver():
    r = run_episode(small_config("mi-ucb", 2, time_limit=3), DecentralisedTeam({"pa": "cem", "ea": "cem"}))
    assert {s["solver"] for step in r.plan_stats for s in step} == {"cem"}
    with pytest.raises(ValueError, match="solver must be one of"):
        run_episode(small_config("se", 1), DecentralisedTeam("nonesuch"))


def test_one_joint_sample_is_shared_by_every_own_sample():
    from escortopt.studies.bench import bench_context

    ctx = bench_context(samples=8)
    rng = np.random.default_rng(0)
    obj = ctx.objective(1)
    one = {o: rng.normal(0, 0.3, (1, 20, 1)) for o in obj.others}
    U = rng.normal(0, 0.3, (8, 20, 1))
    shared = obj.condition(one)(U)
    tiled = obj.condition({o: np.repeat(v, 8, axis=0) for o, v in one.items()})(U)
    np.testing.assert_array_equal(shared, tiled)
    with pytest.raises(ValueError, match="joint samples"):
        obj.condition({o: np.repeat(v, 3, axis=0) for o, v in one.items()})(U)


def test_solver_spec_strings_per_role():
    from escortopt.solvers import parse_solver_spec

    assert parse_solver_spec("cem") == "cem"
    assert parse_solver_spec("pa=ipopt, ea=cem") == {"pa": "ipopt", "ea": "cem"}
    team = DecentralisedTeam("pa=cem,ea=cem")
    assert team.solvers == {"pa": "cem", "ea": "cem"}
    for bad in ("newton", "pa=cem", "pa=cem,xx=cem", "pa=cem,ea=newton"):
        with pytest.raises(ValueError):
            parse_solver_spec(bad)


def _team_after_a_step(cem):
    from dataclasses import replace

    from escortopt.studies.bench import bench_context

    ctx = bench_context(samples=40, horizon=8)
    ctx = replace(ctx, config=ctx.config.replace(solvers=ctx.config.solvers.replace(cem=cem)))
    planner = DecentralisedTeam("cem")
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(3))
    return planner, planner.plan(ctx)


def test_the_escorts_cem_budget_apart_from_the_pas():
    from escortopt.solvers.cem_settings import Cem

    planner, _ = _team_after_a_step(Cem(samples=40, elites=6, iterations=2, escort_samples=12))
    budgets = [(a.solver.cem.samples, a.solver.cem.elites) for a in planner.agents]
    assert budgets == [(40, 6), (12, 2), (12, 2), (12, 2)]  # elites: the same fraction (1.8), at least 2
    planner, _ = _team_after_a_step(Cem(samples=40, elites=6, iterations=2, escort_samples=30, escort_elites=5))
    assert [(a.solver.cem.samples, a.solver.cem.elites) for a in planner.agents][1:] == [(30, 5)] * 3
    assert Cem(samples=200, elites=20, escort_samples=60).budget(True) == (60, 6)
    assert Cem(samples=200, elites=20, escort_elites=7).budget(True) == (200, 7)
    assert Cem(samples=200, elites=20, escort_samples=60).budget(False) == (200, 20)


def test_the_escorts_budget_at_the_pas_is_the_default_bit_for_bit():
    from escortopt.solvers.cem_settings import Cem

    _, default = _team_after_a_step(Cem(samples=40, elites=6, iterations=2))
    _, same = _team_after_a_step(Cem(samples=40, elites=6, iterations=2, escort_samples=40))
    _, other = _team_after_a_step(Cem(samples=40, elites=6, iterations=2, escort_samples=20))
    for a, b in zip(default.controls, same.controls, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not all(np.array_equal(a, b) for a, b in zip(default.controls, other.controls, strict=True))


@pytest.mark.parametrize("fields, name", [({"escort_samples": 1}, "solvers.cem.escort_samples"),
                                          ({"escort_samples": 2.5}, "solvers.cem.escort_samples"),
                                          ({"escort_elites": 300}, "solvers.cem.escort_elites"),
                                          ({"escort_samples": 50, "escort_elites": 51}, "solvers.cem.escort_elites")])
def test_the_escorts_budget_is_checked(fields, name):
    from escortopt.params import ConfigError
    from escortopt.solvers.cem_settings import Cem

    with pytest.raises(ConfigError, match=name.replace(".", r"\.") + " must be an integer"):
        Cem(**fields)

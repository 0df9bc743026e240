"""A solver with settings of its own, added through the places docs/extending.md lists:
a settings table declared with escortopt.settings, its solver registered with
``escortopt.solvers.base.register(name, settings=...)``, and nothing else."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

import escortopt.settings as S
import escortopt.solvers.base as base
from escortopt import run_episode
from escortopt.params import Config, ConfigError, Planner, Scenario, Task, load_config, to_toml
from escortopt.settings import Integer, Real, Settings, setting
from escortopt.solvers import DecentralisedTeam
from escortopt.solvers.base import PlanStats, RobotPlan, RobotSolver, shifted
from escortopt.solvers.samplers import RoundObjective


@dataclass(frozen=True)
class ToySettings(Settings):
    """A random search (solvers.toy)."""

    SECTION: ClassVar[str] = "solvers.toy"

    samples: int = setting(16, Integer(2, 10_000))
    """Plans scored per round: the incumbent and samples - 1 perturbed copies."""
    spread: float = setting(0.3, Real(0, 10, lo_open=True))
    """The copies' standard deviation, as a fraction of each control's half-range."""


class ToySolver(RobotSolver):
    """Keep the best of the incumbent and its perturbed copies, each round."""

    def start(self, ctx, robot, previous) -> None:
        self.ctx, self.robot, self.model = ctx, robot, ctx.team.models[robot]
        self.objective = ctx.objective(robot)
        self.plan = self.model.clip(shifted(previous, self.config.planner.horizon, self.model))
        self.reward, self.rounds = -np.inf, 0

    def improve(self, others):
        s = self.config.solvers.toy
        f = RoundObjective(self.objective, others, self.ctx.team.models, s.samples, self.rng)
        noise = self.rng.normal(0.0, s.spread, (s.samples - 1, *self.plan.shape)) * self.model.half_range
        C = np.concatenate([self.plan[None], self.model.clip(self.plan[None] + noise)])
        R = f(C)
        k = int(np.argmax(R))
        self.plan, self.reward = C[k].copy(), float(R[k])
        self.rounds += 1
        return self.plan.copy(), np.repeat((s.spread * self.model.half_range)[None], len(self.plan), axis=0)

    def finish(self) -> RobotPlan:
        ok = bool(np.isfinite(self.reward))
        return RobotPlan(self.plan.copy(), self.plan[0].copy(), self.reward,
                         PlanStats(ok, "rounds" if ok else "no finite reward", self.rounds))


@pytest.fixture
def toy(monkeypatch):
    """The toy registered for one test only (the registries restored after it)."""
    S.solver_settings()  # the installed solvers first
    monkeypatch.setattr(S, "_REGISTERED", dict(S._REGISTERED))
    monkeypatch.setattr(base, "SOLVERS", dict(base.SOLVERS))
    base.register("toy", settings=ToySettings)(ToySolver)
    return ToySolver


def test_the_toy_solver_reads_its_own_table(toy, tmp_path):
    path = tmp_path / "toy.toml"
    path.write_text("[solvers.toy]\nsamples = 8\n")
    cfg = load_config(path)
    assert cfg.solvers.toy == ToySettings(samples=8)
    assert cfg.solvers.cem == Config().solvers.cem  # the other tables keep their defaults
    with pytest.raises(ConfigError, match=r"solvers\.toy\.spread must be in \(0, 10\], got -1"):
        Config.from_dict({"solvers": {"toy": {"spread": -1}}})
    with pytest.raises(ConfigError, match=r"solvers\.toy\.samples must be an integer in \[2, 10000\], got 1"):
        Config.from_dict({"solvers": {"toy": {"samples": 1}}})
    with pytest.raises(ConfigError, match=r"unknown field\(s\) solvers\.toy\.sample;"):
        Config.from_dict({"solvers": {"toy": {"sample": 3}}})


def test_the_toy_table_is_printed_and_keyed_only_when_set(toy):
    text = to_toml()
    assert ("[solvers.toy]\n# Plans scored per round: the incumbent and samples - 1 perturbed copies.\n"
            "samples = 16") in text
    assert text.index("[solvers.predictive_sampling]") < text.index("[solvers.toy]")
    default = Config().to_dict()
    assert "toy" not in default["solvers"]  # a run's key does not depend on which solvers are installed
    changed = Config.from_dict({"solvers": {"toy": {"samples": 8}}}).to_dict()
    assert changed["solvers"]["toy"] == {"samples": 8, "spread": 0.3}
    assert Config.from_dict(changed) == Config.from_dict({"solvers": {"toy": {"samples": 8}}})


def test_the_toy_solver_runs_an_episode(toy):
    cfg = Config(method="se", escorts=1, seed=3, planner=Planner(horizon=6, rounds=1),
                 scenario=Scenario(n_objects=4), task=Task(time_limit=4.0))
    cfg = cfg.replace(solvers=cfg.solvers.replace(toy=dataclasses.replace(cfg.solvers.toy, samples=6)))
    result = run_episode(cfg, DecentralisedTeam("pa=toy,ea=cem"))
    assert len(result.times) == 4
    assert [step[0]["status"] for step in result.plan_stats] == ["rounds"] * 4  # robot 0 is the PA
    assert result.outcome in ("reached", "collided", "timeout")


def test_a_settings_name_is_registered_once():
    S.solver_settings()
    with pytest.raises(ValueError, match="already registered"):
        S.register("cem", ToySettings)
    with pytest.raises(TypeError, match="must be a dataclass"):
        S.register("toy2", dict)


def test_a_broken_settings_entry_point_is_named(monkeypatch):
    """An installed package whose settings cannot be imported: one error naming it."""
    from importlib.metadata import EntryPoint

    broken = EntryPoint("broken", "no_such_module_here:Settings", S.ENTRY_POINT_GROUP)
    monkeypatch.setattr(S, "_REGISTERED", {})
    monkeypatch.setattr(S, "_LOADED", False)
    monkeypatch.setattr("importlib.metadata.entry_points", lambda group: [broken])
    with pytest.raises(ConfigError, match=r"the settings of solvers\.broken \(entry point "
                                          r"'no_such_module_here:Settings' of escortopt\.solver_settings\) "
                                          r"cannot be loaded: ModuleNotFoundError"):
        S.solver_settings()

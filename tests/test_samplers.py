"""The sampling planners (escortopt.solvers.samplers: icem, mppi, predictive-sampling): the colored
noise, iCEM's elite keeping and shifting, the known optima of small problems, NaN rewards,
seeded repeats, and closed-loop episodes for every method, per role, with a bicycle PA and
with the robots in separate processes.  Horizons and budgets are small."""

import itertools
import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
import pytest

from escortopt import PlanningContext, Team, environment, run_episode
from escortopt.methods import BLIND, METHODS
from escortopt.params import Config, ConfigError, Planner, Robot, Scenario
from escortopt.problem import Objective
from escortopt.sampling import clipped_colored_gaussian, colored_from_white, colored_noise, colored_variance
from escortopt.solvers import DecentralisedTeam, ProcessTeam, make_solver
from escortopt.solvers.sampler_settings import Icem, Mppi, PredictiveSampling
from escortopt.solvers.samplers import mppi_weights

from .conftest import small_config

SAMPLERS = ("icem", "mppi", "predictive-sampling")
SECTION = {"icem": "icem", "mppi": "mppi", "predictive-sampling": "predictive_sampling"}


def with_sampler(cfg: Config, name: str, **settings) -> Config:
    """cfg with [solvers.<name>] settings changed."""
    sec = SECTION[name]
    return cfg.replace(solvers=cfg.solvers.replace(**{sec: replace(getattr(cfg.solvers, sec), **settings)}))


def tiny(cfg: Config) -> Config:
    """Every sampler on a closed-loop test's budget (40 samples, 2 iterations per round)."""
    cfg = with_sampler(cfg, "icem", samples=40, elites=5, iterations=2)
    cfg = with_sampler(cfg, "mppi", samples=40, iterations=2)
    return with_sampler(cfg, "predictive-sampling", samples=40, iterations=2)


# ------------------------------------------------------------------ colored noise

def test_colored_noise_is_the_colorednoise_packages_arithmetic():
    cn = pytest.importorskip("colorednoise")
    for beta in (0.5, 1.0, 2.0, 3.0):
        for n in (2, 7, 8, 20):
            size, half = (6, 2, n), (6, 2, n // 2 + 1)
            g = np.random.default_rng(4)
            mine = colored_from_white(beta, n, g.standard_normal(half), g.standard_normal(half))
            theirs = cn.powerlaw_psd_gaussian(beta, size, random_state=np.random.default_rng(4))
            np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("beta", [0.5, 1.0, 2.0, 3.0])
def test_colored_noise_spectral_slope_matches_beta(beta):
    n = 128
    x = colored_noise(np.random.default_rng(1), beta, (4000, n))
    # colorednoise's normalisation: unit variance but for the zero frequency's share
    assert (x**2).mean() == pytest.approx(colored_variance(beta, n), rel=0.05)
    assert 1.0 < colored_variance(beta, n) < 1.5
    power = (np.abs(np.fft.rfft(x, axis=-1)) ** 2).mean(axis=0)
    f = np.fft.rfftfreq(n)
    keep = slice(1, -1)  # not the mean, not the Nyquist frequency (each scaled on its own)
    slope = np.polyfit(np.log(f[keep]), np.log(power[keep]), 1)[0]
    assert slope == pytest.approx(-beta, abs=0.05)


def test_white_and_degenerate_colored_noise():
    x = colored_noise(np.random.default_rng(2), 0.0, (20000, 16))
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.03  # beta = 0: white
    assert colored_noise(np.random.default_rng(2), 2.0, (5, 1)).shape == (5, 1)  # a single step is white
    brown = colored_noise(np.random.default_rng(2), 2.0, (20000, 16))
    assert np.corrcoef(brown[:, 3], brown[:, 4])[0, 1] > 0.5  # neighbouring steps move together
    a = colored_noise(np.random.default_rng(3), 2.0, (4, 8))
    np.testing.assert_array_equal(a, colored_noise(np.random.default_rng(3), 2.0, (4, 8)))


def test_clipped_colored_gaussian_is_correlated_over_time_only_and_bounded():
    mean = np.column_stack([np.linspace(-0.2, 0.2, 12), np.full(12, 1.0)])
    std = np.column_stack([np.full(12, 0.1), np.full(12, 2.0)])
    U = clipped_colored_gaussian(np.random.default_rng(0), mean, std, 5000, [-0.6, -3.0], [0.6, 2.0], 2.0)
    assert U.shape == (5000, 12, 2)
    assert U[..., 0].min() >= -0.6 and U[..., 0].max() <= 0.6
    assert U[..., 1].min() >= -3.0 and U[..., 1].max() <= 2.0
    np.testing.assert_allclose(U[..., 0].mean(0), mean[:, 0], atol=0.01)  # no clipping on control 0
    np.testing.assert_allclose(U[..., 0].std(0), 0.1 * np.sqrt(colored_variance(2.0, 12)), rtol=0.08)
    assert np.corrcoef(U[:, 5, 0], U[:, 6, 0])[0, 1] > 0.5  # correlated along the horizon
    assert abs(np.corrcoef(U[:, 5, 0], U[:, 5, 1])[0, 1]) < 0.05  # not across controls


# ------------------------------------------------------------------ tiny planning problems

@dataclass(frozen=True)
class QuadraticContext(PlanningContext):
    """A planning problem whose robot 0 has the reward -sum(((U - target) / half-range)^2)
    (known optimum: the target), NaN where ``nan_where(U)`` (K,) is True; robot 1 (if
    any) is rewarded for matching its teammate's sampled controls.  Every batch scored is
    recorded in ``log`` as (robot, U, rewards)."""

    target: np.ndarray = field(default_factory=lambda: np.zeros(1))
    nan_where: object = None
    log: list = field(default_factory=list)

    def objective(self, r):
        half = self.team.models[r].half_range

        def score(U, mate=None):
            ref = self.target if mate is None else mate
            R = -(((U - ref) / half) ** 2).sum(axis=(1, 2))
            if self.nan_where is not None:
                R = np.where(self.nan_where(U), np.nan, R)
            self.log.append((r, U.copy(), R.copy()))
            return R

        if r == 0:
            return Objective(0, (), lambda _others: score)
        return Objective(r, (0,), lambda others_U: lambda U: score(U, others_U[0]))


def quadratic_context(model="unicycle", T=8, escorts=0, seed=0, **kw):
    """A lone PA (or a PA and escorts of the same model), with a target inside the bounds."""
    method = BLIND if escorts == 0 else "se"
    cfg = Config(method=method, escorts=escorts, seed=seed, planner=Planner(horizon=T),
                 robots=replace(Config().robots, pa=Robot(model=model), ea=Robot(model=model)))
    team = Team.from_config(cfg)
    m = team.models[0]
    t = np.arange(T)[:, None] / max(T - 1, 1)
    target = m.lower + m.half_range * (1.0 + 0.6 * np.sin(2.5 * t + 1.0 + np.arange(m.nu)))  # in the box, varied
    _, belief = environment(cfg)
    ctx = QuadraticContext(cfg, team, team.starts, belief, (True,) * len(team), target=target, **kw)
    return ctx, cfg


def solve(name, ctx, cfg, robot=0, rounds=3, others=None, previous=None, solver=None):
    """One planning step of sampler ``name`` for ``robot``: start, ``rounds`` rounds, finish."""
    solver = solver or make_solver(name, cfg, np.random.default_rng(0))
    solver.start(ctx, robot, previous)
    T, models = cfg.planner.horizon, ctx.team.models
    if others is None:
        others = {o: (np.repeat(models[o].neutral[None], T, 0), np.repeat(0.01 * models[o].half_range[None], T, 0))
                  for o in range(len(models)) if o != robot}
    for _ in range(rounds):
        dist = solver.improve(others)
        assert dist[0].shape == dist[1].shape == (T, models[robot].nu)
    return solver, solver.finish()


BUDGET = {"icem": {}, "mppi": {"control_cost": 0.0, "noise": 0.2, "temperature": 0.2},
          "predictive-sampling": {"iterations": 10}}
"""Settings for the known-optimum tests: MPPI without its control cost (whose optimum is
another, tested on its own) on this reward's scale, predictive sampling's greedy walk
given time; iCEM as published."""


@pytest.mark.parametrize("model", ["unicycle", "bicycle"])
@pytest.mark.parametrize("name", SAMPLERS)
def test_each_sampler_finds_the_optimum_of_a_quadratic(name, model):
    ctx, cfg = quadratic_context(model, T=6)
    cfg = with_sampler(cfg, name, **BUDGET[name])
    _, plan = solve(name, ctx, cfg, rounds=4)
    m = ctx.team.models[0]
    start = ctx.objective(0).condition({})(np.repeat(m.neutral[None, None], 6, 1))[0]
    error = np.abs((plan.controls - ctx.target) / m.half_range).max()
    assert start < -1.0 and plan.reward > 0.03 * start and error < 0.12, (start, plan.reward, error)
    assert plan.stats["success"]
    np.testing.assert_array_equal(plan.first, plan.controls[0])
    assert np.all(plan.controls >= m.lower) and np.all(plan.controls <= m.upper)


@pytest.mark.parametrize("model", ["unicycle", "bicycle"])
def test_mppi_with_its_control_cost_finds_the_mean_of_the_reweighted_passive_distribution(model):
    # weights exp(-(S - min S) / lambda) with S = -reward + lambda (U - neutral)^T Sigma^-1 eps
    # make the plan the mean of N(neutral, Sigma) x exp(reward / lambda): for the reward
    # -sum(((U - c) / h)^2) and Sigma = (sigma h)^2, neutral + (c - neutral) k / (k + sigma^-2), k = 2 / lambda
    ctx, cfg = quadratic_context(model)
    cfg = with_sampler(cfg, "mppi", samples=1000)
    s, m = cfg.solvers.mppi, ctx.team.models[0]
    assert (s.control_cost, s.temperature, s.noise) == (1.0, 1.0, 0.5)  # the defaults
    _, plan = solve("mppi", ctx, cfg, rounds=4)
    k = 2 / s.temperature
    optimum = m.neutral + (ctx.target - m.neutral) * k / (k + s.noise**-2)
    assert np.abs((plan.controls - optimum) / m.half_range).max() < 0.08
    assert np.abs((plan.controls - ctx.target) / m.half_range).max() > 0.3  # far from the reward's own


@pytest.mark.parametrize("name", SAMPLERS)
def test_an_escort_scores_against_its_teammates_broadcast_distribution(name):
    # robot 1's reward is to match robot 0's sampled controls: its optimum is robot 0's mean
    ctx, cfg = quadratic_context("unicycle", escorts=1)
    cfg = with_sampler(cfg, name, **BUDGET[name])
    T, m = cfg.planner.horizon, ctx.team.models[0]
    mate = (ctx.target, np.full((T, 1), 0.005))
    _, plan = solve(name, ctx, cfg, robot=1, rounds=4, others={0: mate})
    assert np.abs((plan.controls - ctx.target) / m.half_range).max() < 0.08
    # each round drew the teammate's joint samples once, from its broadcast distribution
    drawn = [U for r, U, _ in ctx.log if r == 1]
    assert drawn and all(u.shape[1:] == (T, 1) for u in drawn)


def pa_problem(T=8):
    """A lone PA with no objects heading +y, its goal at +x: the smooth reach reward only."""
    cfg = Config(method=BLIND, escorts=0, seed=0, planner=Planner(horizon=T),
                 scenario=Scenario(n_objects=0, start_heading=math.pi / 2))
    _, belief = environment(cfg)
    team = Team.from_config(cfg)
    return PlanningContext(cfg, team, team.starts, belief, (True,)), cfg


def test_each_sampler_reaches_the_ipopt_optimum_of_a_pa_problem():
    ctx, cfg = pa_problem()
    ipopt = make_solver("ipopt", cfg, np.random.default_rng(0))
    ipopt.start(ctx, 0, None)
    ipopt.improve({})
    best = ipopt.finish()
    assert best.stats["success"]
    score = ctx.objective(0).condition({})
    start = score(np.zeros((1, 8, 1)))[0]
    settings = {"icem": {}, "mppi": {"temperature": 0.02, "noise": 0.3, "iterations": 10},
                "predictive-sampling": {"iterations": 10}}  # MPPI at a temperature for this reward
    for name in SAMPLERS:
        _, plan = solve(name, ctx, with_sampler(cfg, name, **settings[name]), rounds=4)
        reward = score(plan.controls[None])[0]
        assert plan.reward == pytest.approx(reward, rel=1e-12)  # the reward the solver reports is the plan's
        # within 0.5% of the gap from the neutral plan to the optimum, and never above it
        assert best.reward - reward < 5e-3 * (best.reward - start), (name, best.reward, reward, start)
        assert reward <= best.reward + 1e-9 * abs(best.reward), name


# ------------------------------------------------------------------ iCEM's mechanics

def batches(ctx, robot=0):
    return [(U, R) for r, U, R in ctx.log if r == robot]


def test_icem_populations_decay_and_keep_the_best_elites():
    ctx, cfg = quadratic_context("unicycle")
    cfg = with_sampler(cfg, "icem", samples=100, elites=10, iterations=3, decay=1.5, keep_fraction=0.3)
    solver, plan = solve("icem", ctx, cfg, rounds=2)
    log = batches(ctx)
    # fresh samples 100, 66, 44, then 29 -> at least 2 x elites = 20 (the decay runs on over the rounds)
    fresh = [100, 66, 44, 29, 20, 20]
    assert [len(U) for U, _ in log] == [fresh[0]] + [n + 3 for n in fresh[1:]]
    for (U0, R0), (U1, R1) in itertools.pairwise(log):
        top = U0[np.argsort(-R0, kind="stable")[:3]]
        np.testing.assert_array_equal(U1[-3:], top)  # the best 3 elites are carried over ...
        assert R1.max() >= R0.max()  # ... so a fixed reward's best never falls
    assert solver.population == 20 and plan.stats["evaluations"] == sum(len(U) for U, _ in log)
    # the plan executed is the best sample of the last iteration
    U, R = log[-1]
    np.testing.assert_array_equal(plan.controls, U[np.argmax(R)])
    assert plan.reward == R.max()


def test_icem_refits_with_momentum_and_scores_the_mean_last():
    ctx, cfg = quadratic_context("bicycle")
    cfg = with_sampler(cfg, "icem", samples=40, elites=5, iterations=2, momentum=0.3)
    s = cfg.solvers.icem
    solver = make_solver("icem", cfg, np.random.default_rng(5))
    solver.start(ctx, 0, None)
    before = solver.mean.copy(), solver.std.copy()
    solver.improve({})
    (U0, R0), (U1, R1) = batches(ctx)
    elite = U0[np.argsort(-R0, kind="stable")[: s.elites]]
    mean1 = 0.7 * elite.mean(0) + 0.3 * before[0]
    std1 = 0.7 * elite.std(0) + 0.3 * before[1]
    np.testing.assert_allclose(U1[0], mean1, rtol=0, atol=1e-12)  # the mean, in the round's last iteration
    assert not np.allclose(U0[0], before[0])  # ... and only there
    elite1 = U1[np.argsort(-R1, kind="stable")[: s.elites]]
    np.testing.assert_allclose(solver.mean, 0.7 * elite1.mean(0) + 0.3 * mean1, atol=1e-12)
    np.testing.assert_allclose(solver.std, 0.7 * elite1.std(0) + 0.3 * std1, atol=1e-12)


def test_icem_shifts_its_elites_and_mean_into_the_next_step():
    ctx, cfg = quadratic_context("unicycle")
    cfg = with_sampler(cfg, "icem", samples=40, elites=10, iterations=2)
    solver, plan = solve("icem", ctx, cfg, rounds=1)
    elites, mean = solver.elites.copy(), solver.mean.copy()
    ctx.log.clear()
    solver.start(ctx, 0, plan.controls)
    np.testing.assert_array_equal(solver.mean[:-1], mean[1:])  # the mean, advanced one step ...
    np.testing.assert_array_equal(solver.mean[-1], ctx.team.models[0].neutral)  # ... padded with neutral
    np.testing.assert_allclose(solver.std, 0.5 * ctx.team.models[0].half_range[None].repeat(8, 0))
    solver.improve({})
    U = batches(ctx)[0][0]
    assert len(U) == 40 + 3  # the first iteration: fresh samples and the best 3 elites of the last step ...
    np.testing.assert_array_equal(U[-3:, :-1], elites[:3, 1:])  # ... advanced by one step
    assert np.all(np.abs(U[-3:, -1]) <= 0.6)  # with a fresh last control
    # turned off: neither kept nor shifted
    ctx2, _ = quadratic_context("unicycle")
    off = with_sampler(cfg, "icem", keep_elites=False, shift_elites=False)
    solver2, plan2 = solve("icem", ctx2, off, rounds=1)
    solver2.start(ctx2, 0, plan2.controls)
    solver2.improve({})
    assert [len(U) for U, _ in batches(ctx2)] == [40, 32, 40, 32]


def test_icem_executes_the_mean_when_asked():
    ctx, cfg = quadratic_context("unicycle")
    solver, plan = solve("icem", ctx, with_sampler(cfg, "icem", action="mean"), rounds=2)
    np.testing.assert_array_equal(plan.controls, solver.mean)


# ------------------------------------------------------------------ NaN rewards, seeds

@pytest.mark.parametrize("name", SAMPLERS)
def test_a_nan_reward_ranks_last(name):
    # NaN wherever the first control is above the middle of its range, where the optimum is
    ctx, cfg = quadratic_context("unicycle", nan_where=lambda U: U[:, 0, 0] > 0.0)
    assert ctx.target[0, 0] > 0.1
    cfg = with_sampler(cfg, name, **BUDGET[name])
    _, plan = solve(name, ctx, cfg, rounds=3)
    assert plan.stats["success"] and np.isfinite(plan.reward)
    assert plan.stats["nonfinite"] > 0
    assert plan.controls[0, 0] <= 0.0  # never a sample whose reward was NaN
    assert np.abs(plan.controls[1:] - ctx.target[1:]).max() < 0.1  # the rest still optimised


@pytest.mark.parametrize("name", SAMPLERS)
def test_only_nan_rewards_are_a_failure_the_team_survives(name):
    ctx, cfg = quadratic_context("unicycle", nan_where=lambda U: np.ones(len(U), bool))
    _, plan = solve(name, ctx, tiny(cfg), rounds=1)
    assert not plan.stats["success"] and plan.stats["status"] == "no finite reward"


def test_mppi_weights():
    w = mppi_weights(np.array([3.0, 1.0, np.inf, np.nan, 2.0]), 1.0)
    np.testing.assert_allclose(w, np.array([np.exp(-2), 1.0, 0.0, 0.0, np.exp(-1)]) / (1 + np.exp(-1) + np.exp(-2)))
    assert mppi_weights(np.array([np.nan, np.inf]), 1.0) is None
    assert np.all(np.isfinite(mppi_weights(np.array([1e6, 0.0]), 1e-3)))  # no overflow far from the best
    # every cost finite: the weights without the masks are the masked formula's, bit for bit
    S = np.random.default_rng(2).normal(0, 3, 200)
    ok = np.isfinite(S)
    masked = np.where(ok, np.exp(-(np.where(ok, S, 0.0) - S[ok].min()) / 0.7), 0.0)
    np.testing.assert_array_equal(mppi_weights(S, 0.7), masked / masked.sum())


@pytest.mark.parametrize("name", SAMPLERS)
def test_seeded_runs_repeat_exactly(name):
    cfg = tiny(small_config("se", 2, seed=3, time_limit=4.0))
    a, b = run_episode(cfg, DecentralisedTeam(name)), run_episode(cfg, DecentralisedTeam(name))
    assert np.array_equal(np.asarray(a.poses), np.asarray(b.poses))
    assert np.array_equal(np.asarray(a.plans), np.asarray(b.plans))
    c = run_episode(cfg.replace(seed=4), DecentralisedTeam(name))
    assert not np.array_equal(np.asarray(a.plans), np.asarray(c.plans))


# ------------------------------------------------------------------ closed loop

def _check(r, cfg, names):
    team = Team.from_config(cfg)
    stats = [s for step in r.plan_stats for s in step if s["status"] != "inactive"]
    assert stats and all(s["success"] and s["time_s"] > 0 for s in stats), stats
    assert all(s["evaluations"] > 0 for s in stats if s["solver"] != "cem")
    for step in r.plan_stats:
        assert [s["solver"] for s in step] == [names[role] for role in team.roles]
    for m, controls in zip(team.models, zip(*r.controls, strict=True), strict=True):
        u = np.asarray(controls)
        assert u.shape[1] == m.nu and np.all(u >= m.lower) and np.all(u <= m.upper)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", SAMPLERS)
def test_every_sampler_plans_every_method(name, method):
    cfg = tiny(small_config(method, 0 if method == BLIND else 2, time_limit=3.0))
    r = run_episode(cfg, DecentralisedTeam(name))
    assert len(r.times) == 3
    _check(r, cfg, {"pa": name, "ea": name})


@pytest.mark.parametrize("spec", ["pa=icem,ea=mppi", "pa=mppi,ea=predictive-sampling",
                                  "pa=predictive-sampling,ea=cem", "pa=cem,ea=icem"])
def test_samplers_per_role(spec):
    cfg = tiny(small_config("se", 2, time_limit=3.0))
    team = DecentralisedTeam(spec)
    _check(run_episode(cfg, team), cfg, team.solvers)


@pytest.mark.parametrize("name", SAMPLERS)
def test_samplers_plan_a_bicycle_pa(name):
    cfg = tiny(small_config("se", 1, time_limit=3.0))
    cfg = cfg.replace(robots=replace(cfg.robots, pa=replace(cfg.robots.pa, model="bicycle")))
    _check(run_episode(cfg, DecentralisedTeam(name)), cfg, {"pa": name, "ea": name})


def test_samplers_in_separate_processes_give_the_in_process_episode():
    cfg = tiny(small_config("se", 2, time_limit=3.0))
    team = ProcessTeam("pa=icem,ea=mppi")
    try:
        b = run_episode(cfg, team)
        c = run_episode(cfg, DecentralisedTeam("pa=icem,ea=mppi"))
    finally:
        team.close()
    _check(b, cfg, {"pa": "icem", "ea": "mppi"})
    assert np.array_equal(np.asarray(b.poses), np.asarray(c.poses))
    assert np.array_equal(np.asarray(b.plans), np.asarray(c.plans))


def test_cli_runs_a_sampler(tmp_path):
    import json

    from escortopt.studies.cli import main

    path = tmp_path / "tiny.toml"
    path.write_text("[planner]\nhorizon = 6\nrounds = 1\n[task]\ntime_limit = 3.0\n"
                    "[solvers.mppi]\nsamples = 30\niterations = 2\n"
                    "[solvers.predictive_sampling]\nsamples = 30\niterations = 2\n")
    out = tmp_path / "o"
    assert main(["run", "--config", str(path), "--out", str(out), "--quiet", "--escorts", "1",
                 "--solver", "pa=predictive-sampling,ea=mppi"]) == 0
    data = json.loads((out / "episode.json").read_text())
    assert [s["solver"] for s in data["record"]["plan_stats"][0]] == ["predictive-sampling", "mppi"]
    assert data["parameters"]["solvers"]["mppi"]["samples"] == 30


# ------------------------------------------------------------------ config

@pytest.mark.parametrize("section, bad, msg", [
    (Icem, {"samples": 10, "elites": 6}, "at least 2 x elites"),
    (Icem, {"decay": 0.9}, "solvers.icem.decay"),
    (Icem, {"keep_fraction": 1.5}, "solvers.icem.keep_fraction"),
    (Icem, {"momentum": 1.0}, "solvers.icem.momentum"),
    (Icem, {"beta": -1.0}, "solvers.icem.beta"),
    (Icem, {"action": "sample"}, "solvers.icem.action"),
    (Icem, {"add_mean": 1}, "solvers.icem.add_mean"),
    (Mppi, {"temperature": 0.0}, "solvers.mppi.temperature"),
    (Mppi, {"noise": float("nan")}, "solvers.mppi.noise"),
    (PredictiveSampling, {"samples": 1}, "solvers.predictive_sampling.samples"),
    (PredictiveSampling, {"iterations": 0}, "solvers.predictive_sampling.iterations"),
])
def test_bad_sampler_settings_are_rejected(section, bad, msg):
    with pytest.raises(ConfigError, match=msg):
        section(**bad)


def test_sampler_settings_are_documented_and_round_trip():
    import tomllib

    from escortopt.params import Solvers, field_docs, to_toml

    for cls in (Icem, Mppi, PredictiveSampling):
        docs = field_docs(cls)
        assert all(docs.get(f.name) for f in fields(cls)), cls
    cfg = Config(solvers=Solvers(icem=Icem(samples=50, elites=5, beta=1.0, action="mean", keep_elites=False),
                                 mppi=Mppi(temperature=0.5, noise=0.3),
                                 predictive_sampling=PredictiveSampling(samples=20, noise=0.2)))
    text = to_toml(cfg)
    for table in ("[solvers.icem]", "[solvers.mppi]", "[solvers.predictive_sampling]"):
        assert f"\n{table}\n" in text
    assert Config.from_dict(tomllib.loads(text)) == cfg


def test_icem_broadcast_floor_widens_only_what_it_broadcasts():
    ctx, cfg = quadratic_context("unicycle", T=6)
    m = ctx.team.models[0]
    plain = make_solver("icem", cfg, np.random.default_rng(0))
    floored = make_solver("icem", with_sampler(cfg, "icem", broadcast_std=0.25), np.random.default_rng(0))
    for s in (plain, floored):
        s.start(ctx, 0, None)
    (m0, s0), (m1, s1) = plain.improve({}), floored.improve({})
    np.testing.assert_array_equal(m0, m1)  # the same search ...
    np.testing.assert_array_equal(s1, np.maximum(s0, 0.25 * m.half_range))  # ... a wider broadcast
    assert (s0 < 0.25 * m.half_range).any()
    np.testing.assert_array_equal(plain.finish().controls, floored.finish().controls)

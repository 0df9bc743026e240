"""``escortopt bench``: the planner hot path, timed (medians over repeats).

Figures:

* ``dec_cem_step_ms`` -- one Dec-CEM replanning step for 1 PA + 3 escorts, K = 500
  samples, 10 CEM iterations (2 rounds x 5), T = 20, 20 objects, SE reward, on the
  seed-0 environment with the escorts 15 s into a spread-out formation;
* ``pa_reward_mterms`` -- PA-reward throughput, K = 1000, T = 20, 20 objects, in million
  avoid terms (K x T x N) per second, rollout included.

Run it on an otherwise idle machine; it uses one core.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from dataclasses import replace

import numpy as np

from escortopt import Config, PlanningContext, Team, environment
from escortopt.params import Planner
from escortopt.sensor import measure


def _timed(fn, repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_context(escorts: int = 3, samples: int = 500, horizon: int = 20, n_objects: int = 20,
                  method: str = "se") -> PlanningContext:
    """A mid-episode planning problem: PA 10 m along, escorts fanned out ahead of it."""
    cfg = Config(method=method, escorts=escorts, seed=0,
                 planner=Planner(samples=samples, elites=max(2, samples // 10), iterations=5, rounds=2,
                                 horizon=horizon))
    cfg = cfg.replace(scenario=replace(cfg.scenario, n_objects=n_objects))
    team = Team.from_config(cfg)
    objects, belief = environment(cfg)
    states = team.starts.copy()
    states[0] = (20.0, 50.0, 0.0)
    for j, r in enumerate(team.escorts):
        states[r] = (40.0, 50.0 + 15.0 * (j - (escorts - 1) / 2), 0.0)
    meas = measure(states[team.escorts, :2], objects, cfg.sensor.range, cfg.sensor.noise_std,
                   np.random.default_rng(1))
    belief = belief.update(meas, cfg.sensor.noise_std)
    return PlanningContext(cfg, team, states, belief, (True,) * len(team))


def _summary(name: str, seconds: list[float], unit_scale: float, unit: str) -> dict:
    vals = [s * unit_scale for s in seconds]
    return {"figure": name, "unit": unit, "median": statistics.median(vals), "min": min(vals),
            "max": max(vals), "repeats": len(vals)}


def run_bench(repeats: int = 15, json_path: str | None = None) -> dict:
    from solvers import DecCEM

    results = {"machine": {"python": platform.python_version(), "numpy": np.__version__,
                           "processor": platform.processor() or platform.machine()}, "figures": []}

    ctx = bench_context()
    planner = DecCEM()
    planner.reset(ctx.team, ctx.config, np.random.SeedSequence(0))
    step = _summary("dec_cem_step", _timed(lambda: planner.plan(ctx), repeats), 1e3, "ms")
    step["setting"] = "1 PA + 3 EAs, K=500, 10 iterations (2 rounds x 5), T=20, N=20, SE"
    results["figures"].append(step)

    ctx_pa = bench_context(escorts=1, samples=1000)
    score = ctx_pa.objective(0).condition({})
    U = np.random.default_rng(0).normal(0, 0.3, (1000, 20))
    secs = _timed(lambda: score(U), repeats * 4)
    terms = 1000 * 20 * len(ctx_pa.belief.info)
    thr = {"figure": "pa_reward_throughput", "unit": "Mterm/s",
           "median": terms / statistics.median(secs) / 1e6, "min": terms / max(secs) / 1e6,
           "max": terms / min(secs) / 1e6, "repeats": len(secs),
           "setting": "K=1000, T=20, N=20 (rollout included)"}
    results["figures"].append(thr)

    print(f"{'figure':<24}{'median':>10}{'min':>10}{'max':>10}  unit      setting")
    for f in results["figures"]:
        print(f"{f['figure']:<24}{f['median']:>10.2f}{f['min']:>10.2f}{f['max']:>10.2f}  {f['unit']:<9} {f['setting']}")
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(results, fh, indent=2)
    return results

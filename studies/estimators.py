"""Closed form versus exact: how biased is the paper's closed-form avoid probability, and
does planning with the exact estimator change the outcomes?

* **Bias** on trajectories from real episodes: at every step of a stored episode, the PA's
  planned trajectory (the rollout of its plan from its pose) is scored under that step's
  belief with the closed form and with the exact estimator (Gauss-Hermite,
  ``EXACT_POINTS`` per axis, converged to ~1e-6 nats per object in the tests).
* **Outcomes**: blind and SE (2 escorts) with ``planner.estimator`` closed and exact on
  the same environments, compared pairwise (McNemar).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from escortopt import Team
from escortopt import satisfaction as sat
from escortopt.params import Config, load_config

from .runner import Outputs, Plan, study_command
from .stats import mcnemar_exact, wilson
from .store import flatten
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci

NAME = "estimators"
HELP = "closed-form versus exact avoid probability: bias and outcomes"
EXACT_POINTS = 16
METHODS = ("blind", "se")
ESTIMATORS = ("closed", "exact")


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=6, help="environments (default: 6; 100 for the full study)")


def estimator_study(base: Config | None = None, envs: int = 10, base_seed: int = 0) -> Study:
    base = (base or Config()).replace(method="se", escorts=2)
    return Study(name=NAME, base=base, envs=envs, base_seed=base_seed, keep_episode=True,
                 axes={"method": list(METHODS), "escorts": [2], "planner.estimator": list(ESTIMATORS)})


def runs(base: Config | None = None, envs: int = 10, base_seed: int = 0) -> list[RunSpec]:
    """Blind and SE (2 escorts) x closed and exact planner estimator, episodes kept."""
    return estimator_study(base, envs, base_seed).runs()


def bias_rows(record: dict[str, Any], points: int = EXACT_POINTS) -> list[dict[str, Any]]:
    """One row per step of a stored episode: closed and exact log P_avoid of the PA's plan."""
    ep = record["episode"]
    p = ep["parameters"]
    task = p["task"]
    cfg = Config.from_dict(p)  # a stored config of any version
    pa, dt = Team.from_config(cfg).models[0], cfg.dynamics.dt
    rec = ep["record"]
    rows = []
    states = rec.get("states") or rec["poses"]  # full states (poses in records before they were kept)
    for k, (state, plans) in enumerate(zip(states, rec["plans"], strict=True)):
        X = pa.positions(np.asarray(state[0], float), np.asarray(plans[0], float).reshape(1, -1, pa.nu), dt)
        mean, var = np.asarray(rec["belief_mean"][k]), np.asarray(rec["belief_var"][k])
        closed = float(sat.log_avoid_closed(X, mean, var, task["p_obstacle"], task["object_radius"])[0])
        exact = float(sat.log_avoid_exact(X, mean, var, task["p_obstacle"], task["object_radius"], points)[0])
        rows.append({"key": record["key"], "method": ep["method"], "estimator": p["planner"]["estimator"],
                     "env": record["tags"]["env"], "step": k, "log_p_closed": closed, "log_p_exact": exact,
                     "bias": closed - exact})
    return rows


def summarise(records: list[dict[str, Any]]) -> tuple[list[dict], list[dict], list[dict]]:
    """(bias rows of the closed-estimator runs, outcome rows, paired closed-vs-exact tests)."""
    ok = [r for r in records if r.get("status") == "ok"]
    bias = [row for r in ok if r["tags"]["planner.estimator"] == "closed" for row in bias_rows(r)]
    outcome, pairs = [], []
    for m in METHODS:
        by_est = {e: {r["tags"]["env"]: r for r in ok if r["tags"]["method"] == m
                      and r["tags"]["planner.estimator"] == e} for e in ESTIMATORS}
        for e in ESTIMATORS:
            runs = list(by_est[e].values())
            fail = sum(r["collided"] for r in runs)
            lo, hi = wilson(fail, len(runs))
            outcome.append({"method": m, "estimator": e, "envs": len(runs), "failures": fail,
                            "failure_rate": fail / len(runs) if runs else None, "failure_lo": lo, "failure_hi": hi,
                            "reached": sum(r["reached"] for r in runs),
                            "plan_time_median_ms": 1e3 * float(np.median([r["plan_time_median_s"] for r in runs]))
                            if runs else None})
        envs = sorted(set(by_est["closed"]) & set(by_est["exact"]))
        t = mcnemar_exact([by_est["closed"][e]["collided"] for e in envs],
                          [by_est["exact"][e]["collided"] for e in envs])
        pairs.append({"method": m, "envs": len(envs), "only_closed_failed": t["n10"], "only_exact_failed": t["n01"],
                      "p_mcnemar": t["p"]})
    return bias, outcome, pairs


def bias_summary(bias: list[dict]) -> dict[str, float]:
    b = np.array([r["bias"] for r in bias])
    if not len(b):
        return {"trajectories": 0}
    pc = np.exp([r["log_p_closed"] for r in bias])
    pe = np.exp([r["log_p_exact"] for r in bias])
    return {"trajectories": len(b), "median_bias_nats": float(np.median(b)),
            "q10_bias_nats": float(np.quantile(b, 0.1)), "q90_bias_nats": float(np.quantile(b, 0.9)),
            "fraction_closed_below_exact": float(np.mean(b < 0)),
            "median_p_closed": float(np.median(pc)), "median_p_exact": float(np.median(pe)),
            "mean_abs_p_error": float(np.mean(np.abs(pc - pe)))}


def format_tables(bias: list[dict], outcome, pairs) -> str:
    """The bias in one line (the closed-estimator runs' planned trajectories), then the
    outcome table and the paired tests."""
    summary = bias_summary(bias)
    nan = float("nan")
    lines = [f"closed-form bias on {summary['trajectories']} planned PA trajectories: median "
             f"{summary.get('median_bias_nats', nan):.2f} nats (10-90%: {summary.get('q10_bias_nats', nan):.2f}"
             f" to {summary.get('q90_bias_nats', nan):.2f}); closed below exact in "
             f"{100 * summary.get('fraction_closed_below_exact', nan):.0f}% of them; median P_avoid closed "
             f"{summary.get('median_p_closed', nan):.3f} vs exact {summary.get('median_p_exact', nan):.3f}", ""]
    lines += markdown_table(
        ["method", "planner estimator", "envs", "failure rate [95% CI]", "reached", "planning time per robot-step"],
        [[r["method"], r["estimator"], r["envs"], rate_ci(r, "failure"),
          f"{r['reached']}/{r['envs']}", f"{r['plan_time_median_ms']:.0f} ms"] for r in outcome if r["envs"]])
    lines += ["", *markdown_table(
        ["method", "envs", "only closed failed", "only exact failed", "McNemar p"],
        [[r["method"], r["envs"], r["only_closed_failed"], r["only_exact_failed"], f"{r['p_mcnemar']:.3g}"]
         for r in pairs])]
    return "\n".join(lines)


def plan(args) -> Plan:
    """The sweep of ``escortopt study estimators``."""
    return Plan(estimator_study(load_config(args.config), envs=args.envs, base_seed=args.base_seed).runs)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The bias of the stored plans, the outcomes and the paired tests (CSV and printed),
    every run (CSV) and the figure."""
    from .figures import draw_estimator_bias

    bias, outcome, pairs = summarise(records)
    return Outputs(csvs={"bias.csv": bias, "outcomes.csv": outcome, "pairwise.csv": pairs,
                         "runs.csv": [flatten(r) for r in records]},
                   figure=lambda path: draw_estimator_bias(bias, path), printed=[format_tables(bias, outcome, pairs)],
                   wrote=["bias.csv", "outcomes.csv", "pairwise.csv"])


run = study_command(__name__)

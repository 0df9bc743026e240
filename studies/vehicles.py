"""``escortopt study vehicles``: the bicycle PA against the paper's unicycle PA.

**Closed loop.** On the Fig. 3 environments (the same seeds, ``base_seed`` 0), blind, SE
and MI-UCB with 1-3 unicycle escorts, the PA once a unicycle (the paper's, 2 m/s) and once
a kinematic bicycle (top speed 2 m/s, the same tightest turn; it can also slow down and
wait for its escorts).  Per cell: failure and reach rates with Wilson 95% intervals, the
median time to goal; per (method, team size) a paired McNemar test of bicycle against
unicycle on the same environments.

**Open loop.** A solver-study cell with bicycle robots (PA and escorts): planning problems
taken from closed-loop episodes of bicycles (:func:`escortopt.studies.solvers.problem_set`),
solved cold by cem, ipopt, scp and cem+ipopt and scored on the reference reward (hard
indicator, exact estimator): regret against the best plan found and solve time.

All settings are the config's defaults (``[robots.pa] model = "bicycle"`` with its
documented parameters); nothing was tuned on these environments.
"""

from __future__ import annotations

import statistics
from dataclasses import replace
from pathlib import Path
from typing import Any

from escortopt.params import Config, ConfigError, Robot, load_config

from .runner import Outputs, Plan, study_command
from .stats import mcnemar_exact, wilson
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci, seconds

NAME = "vehicles"
HELP = "bicycle PA against the unicycle PA (blind, SE, MI-UCB, 1-3 escorts)"
METHODS = ("blind", "se", "mi-ucb")
ESCORTS = (1, 2, 3)
PA_MODELS = ("unicycle", "bicycle")
FULL_ENVS = 100
FULL_PROBLEMS = 100
OPEN_LOOP_SOLVERS = ("cem", "ipopt", "scp", "cem+ipopt")
SLOW = 0.9
"""An episode in which the PA's slowest speed is below this fraction of its mean speed
counts as one where it slowed down."""


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=10, help="environments per cell (default: 10)")
    p.add_argument("--problems", type=int, default=30, help="open-loop bicycle problems (default: 30)")
    p.add_argument("--full", action="store_true", help="100 environments per cell and 100 open-loop problems")
    p.add_argument("--skip-open", action="store_true", help="only the closed-loop part")


def runs(base: Config | None = None, envs: int = 10, escorts=ESCORTS, methods=METHODS,
         base_seed: int = 0) -> list[RunSpec]:
    """The closed loop: every method x team size x PA model on ``envs`` Fig. 3 environments."""
    return Study(name=NAME, base=base or Config(), envs=envs, base_seed=base_seed,
                 axes={"method": list(methods), "escorts": list(escorts),
                       "robots.pa.model": list(PA_MODELS)}).runs()


def bicycle_config(base: Config) -> Config:
    """Every robot a bicycle (the open-loop cell), each role with its default parameters."""
    ea = replace(base.robots.ea, model="bicycle")
    return base.replace(robots=replace(base.robots, pa=replace(base.robots.pa, model="bicycle"), ea=ea))


def _groups(records, escorts) -> dict[tuple[str, str, int], dict[int, dict]]:
    """(pa model, method, escorts) -> {env: record}; blind is put in every team size."""
    out: dict[tuple[str, str, int], dict[int, dict]] = {}
    for r in records:
        if r.get("status") != "ok":
            continue
        t = r["tags"]
        for e in (escorts if t["method"] == "blind" else [t["escorts"]]):
            out.setdefault((t["robots.pa.model"], t["method"], e), {})[t["env"]] = r
    return out


def summarise(records: list[dict[str, Any]], escorts=ESCORTS, methods=METHODS) -> tuple[list[dict], list[dict]]:
    """Summary rows (PA model x method x team size) and the paired bicycle-vs-unicycle tests."""
    groups = _groups(records, escorts)
    summary, pairs = [], []
    for e in escorts:
        for m in methods:
            for pa in PA_MODELS:
                runs = list(groups.get((pa, m, e), {}).values())
                n = len(runs)
                if not n:
                    continue
                fail = sum(r["collided"] for r in runs)
                reach = sum(r["reached"] for r in runs)
                ttg = [r["time_to_goal"] for r in runs if r["reached"]]
                f_lo, f_hi = wilson(fail, n)
                r_lo, r_hi = wilson(reach, n)
                summary.append({"pa_model": pa, "method": m, "escorts": e, "envs": n, "failures": fail,
                                "failure_rate": fail / n, "failure_lo": f_lo, "failure_hi": f_hi,
                                "reached": reach, "reach_rate": reach / n, "reach_lo": r_lo, "reach_hi": r_hi,
                                "time_to_goal_median": statistics.median(ttg) if ttg else None,
                                "pa_speed_mean": statistics.fmean(r["pa_speed_mean"] for r in runs),
                                "pa_speed_min": min(r["pa_speed_min"] for r in runs),
                                "slowed": sum(r["pa_speed_min"] < SLOW * r["pa_speed_mean"] for r in runs),
                                "plan_time_median_ms": 1e3 * statistics.median(
                                    r["plan_time_median_s"] for r in runs if r["plan_time_median_s"] is not None)})
            uni, bike = groups.get(("unicycle", m, e), {}), groups.get(("bicycle", m, e), {})
            envs = sorted(set(uni) & set(bike))
            if envs:
                t = mcnemar_exact([uni[k]["collided"] for k in envs], [bike[k]["collided"] for k in envs])
                both = [k for k in envs if uni[k]["reached"] and bike[k]["reached"]]
                pairs.append({"method": m, "escorts": e, "envs": len(envs),
                              "unicycle_failures": sum(uni[k]["collided"] for k in envs),
                              "bicycle_failures": sum(bike[k]["collided"] for k in envs),
                              "only_unicycle_failed": t["n10"], "only_bicycle_failed": t["n01"],
                              "p_mcnemar": t["p"], "both_reached": len(both),
                              "median_extra_time_s": statistics.median(
                                  bike[k]["time_to_goal"] - uni[k]["time_to_goal"] for k in both) if both else None})
    return summary, pairs


def open_loop(base: Config, n_problems: int = 50, progress: bool = True):
    """The open-loop bicycle cell: rows and their per-role summary."""
    from . import solvers as ss  # the solver study (studies/solvers.py)

    problems = ss.problem_set(bicycle_config(base), n_problems)
    rows = ss.open_loop(problems, solvers=OPEN_LOOP_SOLVERS, budgets={}, progress=progress)
    return rows, ss.open_loop_summary(rows)


def format_tables(summary, pairs, open_summary=None) -> str:
    """The README's tables."""
    lines = markdown_table(
        ["escorts", "method", "PA", "envs", "failure rate [95% CI]", "reach rate [95% CI]", "time to goal (median)",
         "PA speed: mean, slowest", "episodes it slowed", "planning time per robot-step"],
        [[r["escorts"], r["method"], r["pa_model"], r["envs"], rate_ci(r, "failure"), rate_ci(r, "reach"),
          seconds(r["time_to_goal_median"]),
          f"{r['pa_speed_mean']:.2f}, {r['pa_speed_min']:.2f} m/s", r["slowed"],
          f"{r['plan_time_median_ms']:.1f} ms"] for r in summary])
    lines += ["", *markdown_table(
        ["escorts", "method", "envs", "unicycle failed", "bicycle failed", "only unicycle", "only bicycle",
         "McNemar p", "both reached", "bicycle's extra time (median)"],
        [[r["escorts"], r["method"], r["envs"], r["unicycle_failures"], r["bicycle_failures"],
          r["only_unicycle_failed"], r["only_bicycle_failed"], f"{r['p_mcnemar']:.3g}", r["both_reached"],
          f"{r['median_extra_time_s']:+.0f} s" if r["median_extra_time_s"] is not None else "-"] for r in pairs])]
    if open_summary:
        from .solvers import format_open_loop  # the solver study's open-loop table

        lines += ["", format_open_loop(open_summary)]
    return "\n".join(lines)


def _sizes(args) -> tuple[int, int]:
    """Environments per cell and open-loop problems of the command (checked: integers >= 1)."""
    envs, n_problems = (FULL_ENVS, FULL_PROBLEMS) if args.full else (args.envs, args.problems)
    if envs < 1 or n_problems < 1:
        raise ConfigError(f"envs and problems must be integers >= 1, got {envs} and {n_problems}")
    return envs, n_problems


def plan(args) -> Plan:
    """The closed-loop sweep of ``escortopt study vehicles``; the config is kept for the open loop."""
    envs, _ = _sizes(args)
    base = load_config(args.config)
    return Plan(lambda: runs(base, envs, base_seed=args.base_seed), base)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The closed loop's tables and the figure; then (unless ``--skip-open``), in the store,
    the open-loop bicycle cell, its tables printed after the closed loop's."""
    from .figures import draw_vehicles

    summary, pairs = summarise(records)

    def figure(path: Path) -> Path:
        return draw_vehicles(summary, path)

    def open_phase() -> Outputs:
        _, n_problems = _sizes(args)
        print(f"open loop: {n_problems} problems of bicycle robots ...")
        rows, open_summary = open_loop(plan.context, n_problems, progress=not args.quiet)
        return Outputs(csvs={"open_loop.csv": rows, "open_loop_summary.csv": open_summary}, figure=figure,
                       printed=[format_tables(summary, pairs, open_summary)], wrote=["summary.csv", "pairwise.csv"])

    return Outputs(csvs={"summary.csv": summary, "pairwise.csv": pairs}, figure=figure,
                   printed=[format_tables(summary, pairs)], more=None if args.skip_open else open_phase)


run = study_command(__name__)


__all__ = ["NAME", "PA_MODELS", "Robot", "add_arguments", "bicycle_config", "format_tables", "open_loop", "outputs",
           "plan", "run", "runs", "summarise"]

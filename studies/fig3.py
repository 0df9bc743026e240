"""Fig. 3: PA failure rate per escort method and team size.

Methods blind, MI-UCB, SI and SE; 1, 2 and 3 escorts; the same environments for every
method (blind runs once per environment and is shown in every group).  The summary gives,
per (method, escorts), the failure (collision) rate and the reach rate with Wilson 95%
intervals and the time to goal; ``pairwise`` compares every two methods of a group on
the SAME environments with McNemar's exact test on the discordant environments.
"""

from __future__ import annotations

import itertools
import statistics
from collections import defaultdict
from typing import Any

from escortopt.params import Config

from .stats import mcnemar_exact, wilson
from .sweep import Study

METHODS = ("blind", "mi-ucb", "si", "se")
ESCORTS = (1, 2, 3)
FULL_ENVS = 100


def fig3_study(base: Config | None = None, envs: int = 10, escorts=ESCORTS, methods=METHODS,
               base_seed: int = 0, solver: Any = "cem") -> Study:
    return Study(name="fig3", base=base or Config(), axes={"method": list(methods), "escorts": list(escorts)},
                 envs=envs, base_seed=base_seed, solver=solver)


def _groups(records: list[dict[str, Any]], escorts) -> dict[tuple[str, int], dict[int, dict]]:
    """(method, escorts) -> {env: record}; blind (run with 0 escorts) is put in every group."""
    out: dict[tuple[str, int], dict[int, dict]] = defaultdict(dict)
    for r in records:
        if r.get("status") != "ok":
            continue
        t = r["tags"]
        for e in (escorts if t["method"] == "blind" else [t["escorts"]]):
            out[(t["method"], e)][t["env"]] = r
    return out


def summarise(records: list[dict[str, Any]], escorts=ESCORTS, methods=METHODS) -> tuple[list[dict], list[dict]]:
    """Summary rows (one per method and team size) and pairwise McNemar rows."""
    groups = _groups(records, escorts)
    errors = defaultdict(int)
    for r in records:
        if r.get("status") != "ok":
            errors[(r["tags"]["method"], r["tags"]["escorts"])] += 1
    summary = []
    for e in escorts:
        for m in methods:
            runs = list(groups.get((m, e), {}).values())
            n = len(runs)
            fail = sum(r["collided"] for r in runs)
            reach = sum(r["reached"] for r in runs)
            ttg = sorted(r["time_to_goal"] for r in runs if r["reached"])
            f_lo, f_hi = wilson(fail, n)
            r_lo, r_hi = wilson(reach, n)
            q = statistics.quantiles(ttg, n=4) if len(ttg) >= 2 else [None, None, None]
            summary.append({
                "method": m, "escorts": e, "envs": n, "failures": fail, "failure_rate": fail / n if n else None,
                "failure_lo": f_lo, "failure_hi": f_hi, "reached": reach, "reach_rate": reach / n if n else None,
                "reach_lo": r_lo, "reach_hi": r_hi, "timeouts": n - fail - reach,
                "time_to_goal_median": statistics.median(ttg) if ttg else None,
                "time_to_goal_q25": q[0], "time_to_goal_q75": q[2],
                "errors": errors[(m, 0 if m == "blind" else e)]})
    pairwise = []
    for e in escorts:
        for a, b in itertools.combinations(methods, 2):
            ga, gb = groups.get((a, e), {}), groups.get((b, e), {})
            envs = sorted(set(ga) & set(gb))
            if not envs:
                continue
            test = mcnemar_exact([ga[k]["collided"] for k in envs], [gb[k]["collided"] for k in envs])
            pairwise.append({"escorts": e, "a": a, "b": b, "envs": len(envs),
                             "a_failures": sum(ga[k]["collided"] for k in envs),
                             "b_failures": sum(gb[k]["collided"] for k in envs),
                             "only_a_failed": test["n10"], "only_b_failed": test["n01"], "p_mcnemar": test["p"]})
    return summary, pairwise

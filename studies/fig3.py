"""Fig. 3: PA failure rate per escort method and team size.

Methods blind, MI-UCB, SI and SE; 1, 2 and 3 escorts; the same environments for every
method (blind runs once per environment and is shown in every group).  The summary gives,
per (method, escorts), the failure (collision) rate and the reach rate with Wilson 95%
intervals and the time to goal; ``pairwise`` compares every two methods of a group on
the SAME environments with McNemar's exact test on the discordant environments.
:func:`claims` checks the paper's Fig. 3 claims against them.
"""

from __future__ import annotations

import itertools
import statistics
from collections import defaultdict
from typing import Any

from escortopt.methods import METHODS as ALL_METHODS
from escortopt.params import Config, load_config

from .runner import Outputs, Plan, envs_of, int_list, method_list, study_command
from .stats import mcnemar_exact, wilson
from .store import flatten
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci, seconds

NAME = "fig3"
HELP = "PA failure rate per method and team size (paper Fig. 3)"
METHODS = ALL_METHODS
ESCORTS = (1, 2, 3)
FULL_ENVS = 100


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=10, help="environments per cell (default: 10, the paper's)")
    p.add_argument("--full", action="store_true", help="100 environments per cell")
    p.add_argument("--escorts", type=int_list, default=[1, 2, 3], help="team sizes (default: 1,2,3)")
    p.add_argument("--methods", type=method_list, default=list(ALL_METHODS), help="methods (default: all four)")


def fig3_study(base: Config | None = None, envs: int = 10, escorts=ESCORTS, methods=METHODS,
               base_seed: int = 0, solver: Any = "cem") -> Study:
    return Study(name=NAME, base=base or Config(), axes={"method": list(methods), "escorts": list(escorts)},
                 envs=envs, base_seed=base_seed, solver=solver)


def runs(base: Config | None = None, envs: int = 10, escorts=ESCORTS, methods=METHODS,
         base_seed: int = 0) -> list[RunSpec]:
    """Every method x team size on ``envs`` environments (blind once per environment)."""
    return fig3_study(base, envs, escorts, methods, base_seed).runs()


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
    errors: defaultdict[tuple[str, int], int] = defaultdict(int)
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


NOT_ENOUGH = "not enough environments to tell"
"""The verdict of a claim the sample is too small to decide (see :func:`claims`)."""


def can_tell(n: int, alpha: float = 0.05) -> bool:
    """Whether McNemar's exact test can reach ``alpha`` with ``n`` discordant pairs: the
    smallest two-sided p it can give is 2 x 0.5^n (every pair one way), so it needs
    2 x 0.5^n <= alpha (n >= 6 at alpha = 0.05)."""
    return 2 * 0.5 ** n <= alpha


def claims(summary: list[dict], pairwise: list[dict], alpha: float = 0.05) -> list[dict[str, str]]:
    """The paper's Fig. 3 claims (docs/studies.md) checked against a summary: one row per
    claim with the evidence and a verdict (paired McNemar tests at level ``alpha``).

    A comparison the sample cannot decide makes its claim :data:`NOT_ENOUGH` (unless
    another comparison of the claim already fails): a difference whose discordant pairs
    could not reach ``alpha`` (:func:`can_tell`; a pairwise row without the counts: its
    environments), or "no difference" on fewer environments than could show one (the
    same bound on the environments both cells ran)."""
    rate = {(r["method"], r["escorts"]): r["failure_rate"] for r in summary if r["envs"]}
    envs = {(r["method"], r["escorts"]): r["envs"] for r in summary if r["envs"]}
    escorts = sorted({e for _, e in rate})

    def test(a, b, e):
        for r in pairwise:
            if r["escorts"] == e and {r["a"], r["b"]} == {a, b}:
                return r
        return None

    def p(a, b, e):
        t = test(a, b, e)
        return t["p_mcnemar"] if t else float("nan")

    def n_envs(a, b, e):
        return min(envs.get((a, e), 0), envs.get((b, e), 0))

    def shown(ok, a, b, e):
        """A difference: True (shown), False (not shown) or None (the sample cannot show it)."""
        t = test(a, b, e)
        n = t["only_a_failed"] + t["only_b_failed"] if t and "only_a_failed" in t else n_envs(a, b, e)
        return None if not can_tell(n, alpha) else bool(ok and p(a, b, e) < alpha)

    def verdict(conditions, holds="holds"):
        conditions = list(conditions)
        return "does not hold" if False in conditions else NOT_ENOUGH if None in conditions else holds

    rows = []
    worst = verdict(shown(rate[("blind", e)] > rate[(m, e)], "blind", m, e)
                    for e in escorts for m in ("mi-ucb", "si", "se") if (m, e) in rate)
    rows.append({"claim": "blind is worst everywhere",
                 "ours": "; ".join(f"{e} escort(s): blind {rate[('blind', e)]:.2f} vs at most "
                                   f"{max(rate[(m, e)] for m in ('mi-ucb', 'si', 'se') if (m, e) in rate):.2f}, "
                                   f"largest p {max(p('blind', m, e) for m in ('mi-ucb', 'si', 'se')):.1g}"
                                   for e in escorts),
                 "verdict": worst})
    twice = verdict(shown(rate[("se", e)] <= rate[("blind", e)] / 2, "blind", "se", e) for e in escorts)
    rows.append({"claim": "SE more than 2x better than blind",
                 "ours": "; ".join(f"{e}: {rate[('blind', e)]:.2f} / {rate[('se', e)]:.2f} = "
                                   + (f"{rate[('blind', e)] / rate[('se', e)]:.1f}x" if rate[("se", e)] else "inf")
                                   for e in escorts),
                 "verdict": twice})
    few, more = escorts[:1], escorts[1:]
    better = verdict(shown(rate[("se", e)] < rate[("mi-ucb", e)], "se", "mi-ucb", e) for e in few)
    rows.append({"claim": f"SE better than MI-UCB with few escorts ({', '.join(map(str, few))})",
                 "ours": "; ".join(f"{e}: SE {rate[('se', e)]:.2f} vs MI-UCB {rate[('mi-ucb', e)]:.2f}, "
                                   f"p = {p('se', 'mi-ucb', e):.2g}" for e in few),
                 "verdict": better})
    if more:
        equal = verdict((p("se", "mi-ucb", e) >= alpha if can_tell(n_envs("se", "mi-ucb", e), alpha) else None)
                        for e in more)
        rows.append({"claim": f"... and equal with more ({', '.join(map(str, more))})",
                     "ours": "; ".join(f"{e}: SE {rate[('se', e)]:.2f} vs MI-UCB {rate[('mi-ucb', e)]:.2f}, "
                                       f"p = {p('se', 'mi-ucb', e):.2g}" for e in more),
                     "verdict": "holds (no detectable difference)" if equal == "holds" else equal})
    si = {e: shown(rate[("si", e)] < rate[("mi-ucb", e)], "si", "mi-ucb", e) for e in escorts}
    si_better = [e for e in escorts if si[e]]
    rows.append({"claim": "SI equal to or worse than MI-UCB",
                 "ours": "; ".join(f"{e}: SI {rate[('si', e)]:.2f} vs MI-UCB {rate[('mi-ucb', e)]:.2f}, "
                                   f"p = {p('si', 'mi-ucb', e):.2g}" for e in escorts),
                 "verdict": f"does not hold with {', '.join(map(str, si_better))} escort(s): SI is better"
                 if si_better else NOT_ENOUGH if None in si.values() else "holds"})
    return rows


def format_tables(summary, pairwise) -> str:
    """Markdown tables of the Fig. 3 summary and the paired tests."""
    lines = markdown_table(
        ["escorts", "method", "envs", "failure rate [95% CI]", "reach rate [95% CI]", "time to goal (median)"],
        [[r["escorts"], r["method"], r["envs"], rate_ci(r, "failure"), rate_ci(r, "reach"),
          seconds(r["time_to_goal_median"])] for r in summary if r["envs"]])
    lines += ["", *markdown_table(
        ["escorts", "a", "b", "a failed", "b failed", "only a", "only b", "McNemar p"],
        [[r["escorts"], r["a"], r["b"], f"{r['a_failures']}/{r['envs']}", f"{r['b_failures']}/{r['envs']}",
          r["only_a_failed"], r["only_b_failed"], f"{r['p_mcnemar']:.3g}"] for r in pairwise])]
    return "\n".join(lines)


def format_claims(rows: list[dict[str, str]]) -> str:
    lines = ["| claim (paper) | ours: failure rates, paired McNemar p | verdict |", "|---|---|---|"]
    lines += [f"| {r['claim']} | {r['ours']} | {r['verdict']} |" for r in rows]
    return "\n".join(lines)


def plan(args) -> Plan:
    """The sweep of ``escortopt study fig3``: every method x team size on ``--envs`` environments."""
    envs = envs_of(args, FULL_ENVS)
    study = fig3_study(load_config(args.config), envs=envs, escorts=args.escorts, methods=args.methods,
                       base_seed=args.base_seed)
    return Plan(study.runs)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The runs, the summary and the paired tests (CSV and printed) and the figure."""
    from .figures import draw_fig3

    summary, pairwise = summarise(records, args.escorts, args.methods)
    return Outputs(csvs={"runs.csv": [flatten(r) for r in records], "summary.csv": summary,
                         "pairwise.csv": pairwise},
                   figure=lambda path: draw_fig3(summary, path), printed=[format_tables(summary, pairwise)])


run = study_command(__name__)

"""``escortopt study compare``: the solvers you name, on the same environments.

Every ``--solver`` (any spec ``escortopt run --solver`` takes, ``pa=ilqr,ea=cem`` say, or
``centralised-ipopt``) runs every method x team size (x PA robot model, with ``--robot``)
on the same ``--envs`` environments (seeds ``SeedSequence([base_seed, e])``, as every
study's).  Per cell: the failure and reach rates with Wilson 95% intervals, the median
time to goal and the median planning time per robot-step; per method x team size (x PA
model), a paired exact McNemar test of every solver against the first, on the
environments both ran.  Blind runs once per environment and solver and is shown with
every team size.  Everything else is the config's (``--config``: robot models, a
solver's own settings).
"""

from __future__ import annotations

import argparse
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

from escortopt.params import ROBOT_MODELS, Config, ConfigError, load_config

from .runner import Outputs, Plan, int_list, method_list, study_command
from .stats import paired_failures, wilson
from .store import flatten
from .sweep import RunSpec, Study, set_field
from .tables import markdown_table, rate_ci, seconds

NAME = "compare"
HELP = "the solvers you name on the same environments: rates, paired tests, planning time, a figure"
SOLVERS = ("cem", "pa=ipopt,ea=cem", "pa=ilqr,ea=cem")
"""The solvers compared without ``--solver``: Dec-CEM, an IPOPT PA and an iLQR PA (Dec-CEM escorts)."""
PA_MODEL = "robots.pa.model"


def robot_list(text: str) -> list[str]:
    """An argument type: comma-separated PA robot models ('unicycle,bicycle')."""
    values = [v.strip() for v in text.split(",") if v.strip()]
    if not values or any(v not in ROBOT_MODELS for v in values):
        raise argparse.ArgumentTypeError(f"robot models must be among {', '.join(ROBOT_MODELS)}, got {text!r}")
    return values


def add_arguments(p) -> None:
    p.add_argument("--solver", action="append", default=None, metavar="SPEC",
                   help="a solver spec as escortopt run --solver takes (cem, ipopt, pa=ilqr,ea=cem, ...) or "
                        "centralised-ipopt; repeatable, the first is the paired tests' reference "
                        f"(default: {' '.join(SOLVERS)})")
    p.add_argument("--methods", type=method_list, default=["se"], help="escort methods (default: se)")
    p.add_argument("--escorts", type=int_list, default=[2], help="team sizes (default: 2)")
    p.add_argument("--robot", type=robot_list, default=None,
                   help="PA robot models, comma-separated (unicycle, bicycle; casadi needs its [robots.pa] "
                        "fields in --config) (default: the config's)")
    p.add_argument("--envs", type=int, default=5, help="environments per cell (default: 5)")


def solver_spec(text: str) -> str:
    """A solver spec checked against the registry, in the one text every study stores it
    as (``cem``, ``pa=ipopt,ea=cem``, ``centralised-ipopt``); a bad one is a ConfigError."""
    from escortopt.solvers import CENTRALISED, parse_solver_spec

    if text.strip() == CENTRALISED:
        return CENTRALISED
    try:
        spec = parse_solver_spec(text)
    except ValueError as exc:
        raise ConfigError(f"--solver {text!r}: {exc}") from None
    return spec if isinstance(spec, str) else f"pa={spec['pa']},ea={spec['ea']}"


def solver_specs(texts) -> list[str]:
    """The solver specs of a comparison, checked, each once."""
    specs = [solver_spec(t) for t in texts]
    twice = sorted({s for s in specs if specs.count(s) > 1})
    if not specs:
        raise ConfigError("compare needs at least one --solver")
    if twice:
        raise ConfigError(f"--solver {', '.join(twice)} given twice: give each solver once")
    return specs


def compare_study(base: Config | None = None, solvers=SOLVERS, methods=("se",), escorts=(2,), envs: int = 5,
                  base_seed: int = 0, robots=None) -> Study:
    """The comparison as a :class:`escortopt.studies.sweep.Study`: ``solver`` an axis, so
    every solver meets the same environments."""
    axes: dict[str, list[Any]] = {"method": list(methods), "escorts": list(escorts)}
    if robots:
        axes[PA_MODEL] = list(robots)
    axes["solver"] = solver_specs(solvers)
    return Study(name=NAME, base=base or Config(), axes=axes, envs=envs, base_seed=base_seed)


def runs(base: Config | None = None, solvers=SOLVERS, methods=("se",), escorts=(2,), envs: int = 5,
         base_seed: int = 0, robots=None) -> list[RunSpec]:
    """Every solver x method x team size (x PA model) on ``envs`` environments."""
    return compare_study(base, solvers, methods, escorts, envs, base_seed, robots).runs()


def _pa_model(record: dict[str, Any]) -> str:
    return record["tags"].get(PA_MODEL) or record["config"]["robots"]["pa"]["model"]


def _cells(records) -> tuple[list[str], list[str], list[int], list[str]]:
    """The solvers, methods, team sizes and PA models the records hold, in first-seen order."""
    solvers: list[str] = []
    methods: list[str] = []
    models: list[str] = []
    escorts: set[int] = set()
    for r in records:
        t = r["tags"]
        for seen, value in ((solvers, t["solver"]), (methods, t["method"]), (models, _pa_model(r))):
            if value not in seen:
                seen.append(value)
        if t["escorts"]:
            escorts.add(t["escorts"])
    return solvers, methods, sorted(escorts) or [0], models


def summarise(records, solvers=None, escorts=None) -> tuple[list[dict], list[dict]]:
    """Summary rows (PA model x method x team size x solver) and paired McNemar rows
    (every solver against the first, per PA model x method x team size).  ``solvers`` and
    ``escorts`` order the rows (default: as the records hold them)."""
    records = list(records)
    found_solvers, methods, found_escorts, models = _cells(records)
    solvers = list(solvers or found_solvers)
    escorts = list(escorts or found_escorts)
    groups: dict[tuple, dict[int, dict]] = defaultdict(dict)
    errors: dict[tuple, int] = defaultdict(int)
    for r in records:
        t = r["tags"]
        for e in (escorts if t["method"] == "blind" else [t["escorts"]]):
            cell = (_pa_model(r), t["method"], e, t["solver"])
            if r.get("status") == "ok":
                groups[cell][t["env"]] = r
            else:
                errors[cell] += 1
    summary, pairwise = [], []
    for model in models:
        for m in methods:
            for e in escorts:
                for s in solvers:
                    cell = (model, m, e, s)
                    if cell not in groups and cell not in errors:
                        continue
                    runs = list(groups[cell].values())
                    n = len(runs)
                    fail = sum(r["collided"] for r in runs)
                    reach = sum(r["reached"] for r in runs)
                    f_lo, f_hi = wilson(fail, n)
                    r_lo, r_hi = wilson(reach, n)
                    ttg = [r["time_to_goal"] for r in runs if r["reached"]]
                    plan = [r["plan_time_median_s"] for r in runs if r.get("plan_time_median_s") is not None]
                    summary.append({
                        "pa_model": model, "method": m, "escorts": e, "solver": s, "envs": n, "failures": fail,
                        "failure_rate": fail / n if n else None, "failure_lo": f_lo, "failure_hi": f_hi,
                        "reached": reach, "reach_rate": reach / n if n else None, "reach_lo": r_lo, "reach_hi": r_hi,
                        "timeouts": n - fail - reach, "time_to_goal_median": statistics.median(ttg) if ttg else None,
                        "plan_time_median_ms": 1e3 * statistics.median(plan) if plan else None,
                        "solver_failures": sum(r["solver_failures"] for r in runs), "errors": errors[cell]})
                ref = groups.get((model, m, e, solvers[0])) if solvers else None
                for s in solvers[1:]:
                    mine = groups.get((model, m, e, s))
                    if ref and mine and set(ref) & set(mine):
                        pairwise.append({"pa_model": model, "method": m, "escorts": e, "reference": solvers[0],
                                         "solver": s, **paired_failures(ref, mine)})
    return summary, pairwise


def format_tables(summary, pairwise) -> str:
    """Markdown tables of the summary and the paired tests."""
    models = len({r["pa_model"] for r in summary}) > 1
    lines = markdown_table(
        [*(["PA"] if models else []), "method", "escorts", "solver", "envs", "failure rate [95% CI]",
         "reach rate [95% CI]", "time to goal (median)", "planning time per robot-step", "solver failures",
         "errors"],
        [[*([r["pa_model"]] if models else []), r["method"], r["escorts"], r["solver"], r["envs"],
          rate_ci(r, "failure") if r["envs"] else "-", rate_ci(r, "reach") if r["envs"] else "-",
          seconds(r["time_to_goal_median"]),
          f"{r['plan_time_median_ms']:.1f} ms" if r["plan_time_median_ms"] is not None else "-",
          r["solver_failures"], r["errors"]] for r in summary])
    if pairwise:
        lines += ["", *markdown_table(
            [*(["PA"] if models else []), "method", "escorts", "reference", "solver", "envs", "reference failed",
             "solver failed", "only reference", "only solver", "McNemar p"],
            [[*([r["pa_model"]] if models else []), r["method"], r["escorts"], r["reference"], r["solver"],
              r["envs"], r["ref_failures"], r["failures"], r["only_ref_failed"], r["only_cell_failed"],
              f"{r['p_mcnemar']:.3g}"] for r in pairwise])]
    return "\n".join(lines)


def draw_compare(summary: list[dict[str, Any]], path) -> Path:
    """Failure rate with its 95% interval per solver (one colour each, in the order given;
    a dot marks the rate, a zero too), grouped by method, one panel per team size (and PA model)."""
    import numpy as np
    from matplotlib.figure import Figure

    from .figures import save_figure

    rows = [r for r in summary if r["envs"]]
    solvers = list(dict.fromkeys(r["solver"] for r in summary))
    methods = list(dict.fromkeys(r["method"] for r in summary))
    panels = list(dict.fromkeys((r["pa_model"], r["escorts"]) for r in summary)) or [("", 0)]
    several_models = len({m for m, _ in panels}) > 1
    colours = {s: f"C{i % 10}" for i, s in enumerate(solvers)}
    width = 0.8 / max(len(solvers), 1)
    labelled: set[str] = set()
    fig = Figure(figsize=(max(3.0, len(methods) * (0.45 * len(solvers) + 0.5)) * len(panels) + 1.6, 3.6),
                 layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharey=True, squeeze=False)[0])
    for ax, (model, e) in zip(axes, panels, strict=True):
        mine = [r for r in rows if (r["pa_model"], r["escorts"]) == (model, e)]
        for j, s in enumerate(solvers):
            cells = [(i, r) for i, m in enumerate(methods) for r in mine if r["method"] == m and r["solver"] == s]
            if not cells:
                continue
            x = np.array([i for i, _ in cells]) + (j - (len(solvers) - 1) / 2) * width
            y = np.array([r["failure_rate"] for _, r in cells])
            err = np.clip(np.vstack([y - [r["failure_lo"] for _, r in cells],
                                     [r["failure_hi"] for _, r in cells] - y]), 0, None)
            ax.bar(x, y, width * 0.95, yerr=err, capsize=3, color=colours[s], edgecolor="black", linewidth=0.5,
                   label=s if s not in labelled else None)
            ax.scatter(x, y, s=14, color=colours[s], edgecolor="black", linewidth=0.5, zorder=3,
                       clip_on=False)  # the rate, seen at 0 too
            labelled.add(s)
        ax.set_xticks(range(len(methods)), methods)
        envs = sorted({r["envs"] for r in mine})
        team = f"{e} escort{'s' if e != 1 else ''}"
        ax.set_title((f"PA {model}, " if several_models else "") + team
                     + (f" ({'/'.join(map(str, envs))} environments)" if envs else ""), fontsize=9)
        ax.set_ylim(0, 1)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("PA failure rate (95% CI)")
    if rows:
        fig.legend(loc="outside right upper", fontsize=8, title="solver", title_fontsize=8)
    return save_figure(fig, path)


def plan(args) -> Plan:
    """The sweep of ``escortopt study compare``; the solvers and the config are checked
    before any work."""
    base = load_config(args.config)
    solvers = solver_specs(args.solver or SOLVERS)
    for model in args.robot or ():
        set_field(base, PA_MODEL, model)  # a model the config cannot take is refused here
    study = compare_study(base, solvers, args.methods, args.escorts, args.envs, args.base_seed, args.robot)
    return Plan(study.runs, solvers)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The runs, the summary and the paired tests (CSV and printed) and the figure."""
    summary, pairwise = summarise(records, plan.context, args.escorts)
    return Outputs(csvs={"runs.csv": [flatten(r) for r in records], "summary.csv": summary,
                         "pairwise.csv": pairwise},
                   figure=lambda path: draw_compare(summary, path), printed=[format_tables(summary, pairwise)])


run = study_command(__name__)


__all__ = ["NAME", "SOLVERS", "add_arguments", "compare_study", "draw_compare", "format_tables", "outputs", "plan",
           "run", "runs", "solver_spec", "solver_specs", "summarise"]

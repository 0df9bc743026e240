"""``escortopt study samplers``: the sampling planners against Dec-CEM, closed loop.

On the Fig. 3 environments (``base_seed`` 0), SE and MI-UCB with 1-3 escorts, every robot
planning with one sampler: Dec-CEM at its default (K = 200, 2 rounds x 5 iterations), and
``icem``, ``mppi`` and ``predictive-sampling`` each at its default budget and at a low one.
Per cell: failure and reach rates with Wilson 95% intervals and the median planning time
per robot-step; per (method, team size, cell) a paired McNemar test against Dec-CEM on
the same environments.

The low budgets (:data:`CELLS`) were fixed before this study ran, from a tuning run of SE
with 1 and 3 escorts on 30 other environments (``base_seed`` 1): 50 samples for each
sampler, and 2 iterations a round for MPPI and predictive sampling.  Nothing was tuned on
the environments that judge them.

The two candidates for the fast team (:data:`FAST_CELLS`: a team at <= 1/3 of
Dec-CEM's planning time, failures not detectably worse with SE) were chosen the same way:
``escortopt study samplers --tune --envs 50`` runs the :data:`TUNING_CELLS` (SE, 1-3
escorts, 50 environments of ``base_seed`` 1) in three rounds, each adding candidates after
the last; the final run then judged the two picks once, on the Fig. 3 environments.
The cells run environment by environment, every cell in turn, so they share the
machine's load and their times compare within one run.
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from escortopt.params import Config, ConfigError, load_config

from .runner import Outputs, Plan, envs_of, int_list, study_command
from .stats import mcnemar_exact, wilson
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci

NAME = "samplers"
HELP = "icem, mppi and predictive-sampling against Dec-CEM (SE, MI-UCB, 1-3 escorts)"
METHODS = ("se", "mi-ucb")
ESCORTS = (1, 2, 3)
FULL_ENVS = 100
CELLS: dict[str, tuple[str, dict[str, Any]]] = {
    "cem": ("cem", {}),
    "icem": ("icem", {}),
    "icem-low": ("icem", {"solvers.icem.samples": 50}),
    "mppi": ("mppi", {}),
    "mppi-low": ("mppi", {"solvers.mppi.samples": 50, "solvers.mppi.iterations": 2}),
    "predictive-sampling": ("predictive-sampling", {}),
    "predictive-sampling-low": ("predictive-sampling", {"solvers.predictive_sampling.samples": 50,
                                                        "solvers.predictive_sampling.iterations": 2}),
    # the candidates for a team at a third of Dec-CEM's time, fixed from --tune (TUNING_CELLS; see FAST_CELLS)
    "mppi-200x1-1round": ("mppi", {"solvers.mppi.samples": 200, "solvers.mppi.iterations": 1, "planner.rounds": 1}),
    "mppi-100x2-1round": ("mppi", {"solvers.mppi.samples": 100, "solvers.mppi.iterations": 2, "planner.rounds": 1}),
    # iCEM by role: is its weakness with SE the PA's or the escorts'? (a diagnostic, untuned)
    "pa=icem,ea=cem": ("pa=icem,ea=cem", {}),
    "pa=cem,ea=icem": ("pa=cem,ea=icem", {}),
    # ... and the iCEM PA broadcasting at least Dec-CEM's first-round spread (0.25, fixed
    # before its only run: the IPOPT-PA remedy's value)
    "pa=icem+spread,ea=cem": ("pa=icem,ea=cem", {"solvers.icem.broadcast_std": 0.25}),
}
"""Cell name -> (solver of every robot, the settings that differ from the config's)."""
FAST_CELLS = ("mppi-200x1-1round", "mppi-100x2-1round")
"""The two candidates for the target (<= 1/3 of Dec-CEM's time, failures not detectably
worse), chosen from the tuning run before the final one: the safest tuning cell at about
a third of the time (0.25 / 0.34 / 0.38 x with 1 / 2 / 3 escorts), and of the three at or
under a third with every team size, the one that neither timed out most of its runs
(``cem-fast-1round`` reached the goal in 28-38%) nor failed more with 3 escorts
(``predictive-sampling-300x1-1round``: 7 against 1, p = 0.03): ``mppi-100x2-1round``
(0.24 / 0.29 / 0.30 x)."""
REFERENCE = "cem"
TUNING_SEED = 1
"""``base_seed`` of the tuning environments (``--tune``): not the Fig. 3 ones that judge."""
TUNING_CELLS: dict[str, tuple[str, dict[str, Any]]] = {
    "cem": ("cem", {}),
    "cem-fast": ("cem", {"solvers.cem.samples": 100, "solvers.cem.elites": 10, "solvers.cem.iterations": 2}),
    "icem-mean": ("icem", {"solvers.icem.action": "mean"}),
    "icem-mean-fast": ("icem", {"solvers.icem.action": "mean", "solvers.icem.samples": 100,
                                "solvers.icem.iterations": 2}),
    "mppi-100x2": ("mppi", {"solvers.mppi.samples": 100, "solvers.mppi.iterations": 2}),
    "mppi-200x1": ("mppi", {"solvers.mppi.samples": 200, "solvers.mppi.iterations": 1}),
    "mppi-150x2": ("mppi", {"solvers.mppi.samples": 150, "solvers.mppi.iterations": 2}),
    "predictive-sampling-150x2": ("predictive-sampling", {"solvers.predictive_sampling.samples": 150,
                                                          "solvers.predictive_sampling.iterations": 2}),
    "predictive-sampling-300x1": ("predictive-sampling", {"solvers.predictive_sampling.samples": 300,
                                                          "solvers.predictive_sampling.iterations": 1}),
    # second round (after the first showed a floor of about 0.4 x at two rounds of >= 2 iterations)
    "mppi-100x1": ("mppi", {"solvers.mppi.samples": 100, "solvers.mppi.iterations": 1}),
    "mppi-150x1": ("mppi", {"solvers.mppi.samples": 150, "solvers.mppi.iterations": 1}),
    "mppi-100x2-1round": ("mppi", {"solvers.mppi.samples": 100, "solvers.mppi.iterations": 2, "planner.rounds": 1}),
    "mppi-200x2-1round": ("mppi", {"solvers.mppi.samples": 200, "solvers.mppi.iterations": 2, "planner.rounds": 1}),
    "predictive-sampling-200x1": ("predictive-sampling", {"solvers.predictive_sampling.samples": 200,
                                                          "solvers.predictive_sampling.iterations": 1}),
    "predictive-sampling-400x1-1round": ("predictive-sampling", {"solvers.predictive_sampling.samples": 400,
                                                                 "solvers.predictive_sampling.iterations": 1,
                                                                 "planner.rounds": 1}),
    "cem-fast-1round": ("cem", {"solvers.cem.samples": 100, "solvers.cem.elites": 10, "solvers.cem.iterations": 3,
                                "planner.rounds": 1}),
    # third round: one round (the teammates' joint samples are drawn once a step, the
    # escorts' largest fixed cost) and one iteration, between the second round's best two
    "mppi-200x1-1round": ("mppi", {"solvers.mppi.samples": 200, "solvers.mppi.iterations": 1, "planner.rounds": 1}),
    "mppi-300x1-1round": ("mppi", {"solvers.mppi.samples": 300, "solvers.mppi.iterations": 1, "planner.rounds": 1}),
    "predictive-sampling-300x1-1round": ("predictive-sampling", {"solvers.predictive_sampling.samples": 300,
                                                                 "solvers.predictive_sampling.iterations": 1,
                                                                 "planner.rounds": 1}),
}
"""Candidates for a team at a third of Dec-CEM's time, tried (``--tune``) with SE on the
tuning environments before any of them ran on the Fig. 3 ones."""


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=10, help="environments per cell (default: 10)")
    p.add_argument("--full", action="store_true", help="100 environments per cell")
    p.add_argument("--escorts", type=int_list, default=list(ESCORTS), help="team sizes (default: 1,2,3)")
    p.add_argument("--tune", action="store_true",
                   help=f"the tuning candidates instead (SE only, base_seed {TUNING_SEED}: "
                        "not the judging environments)")


def runs(base: Config | None = None, envs: int = 10, escorts=ESCORTS, methods=METHODS,
         base_seed: int = 0, cells=None) -> list[RunSpec]:
    """Every cell (of ``cells``, default :data:`CELLS`) x method x team size on ``envs``
    environments (tag ``cell``)."""
    specs = []
    for cell, (solver, fields) in (cells or CELLS).items():
        axes = {"method": list(methods), "escorts": list(escorts), **{k: [v] for k, v in fields.items()}}
        for spec in Study(name=NAME, base=base or Config(), axes=axes, envs=envs, base_seed=base_seed,
                          solver=solver).runs():
            spec.tags["cell"] = cell
            specs.append(spec)
    # environment by environment, every cell in turn: the cells share the machine's load
    # over the sweep, so their planning times compare within one run
    return sorted(specs, key=lambda s: (s.tags["env"], s.tags["method"], s.tags["escorts"]))


def judging(records: list[dict[str, Any]], base_seed: int = 0) -> list[dict[str, Any]]:
    """The records of the judging run in a store: cells of :data:`CELLS` on the
    environments of ``base_seed`` (a store that also holds tuning records, whose
    environment indices repeat with other seeds, keeps them apart)."""
    from .sweep import env_seed

    return [r for r in records if r.get("tags", {}).get("cell") in CELLS
            and r.get("seed", r.get("config", {}).get("seed")) == env_seed(base_seed, r["tags"]["env"])]


def summarise(records: list[dict[str, Any]], cells=None) -> tuple[list[dict], list[dict]]:
    """Summary rows (method x team size x cell) and the paired tests against Dec-CEM.
    ``cells`` (default :data:`CELLS`) orders the rows and names each cell's solver."""
    cells = cells or CELLS
    groups: dict[tuple[str, int, str], dict[int, dict]] = {}
    for r in records:
        if r.get("status") == "ok":
            t = r["tags"]
            groups.setdefault((t["method"], t["escorts"], t["cell"]), {})[t["env"]] = r
    summary, pairs = [], []
    for (method, escorts, cell), by_env in sorted(groups.items(), key=lambda g: (g[0][0], g[0][1],
                                                                                  list(cells).index(g[0][2]))):
        rs = list(by_env.values())
        n, fail, reach = len(rs), sum(r["collided"] for r in rs), sum(r["reached"] for r in rs)
        lo, hi = wilson(fail, n)
        r_lo, r_hi = wilson(reach, n)
        times = [r["plan_time_median_s"] for r in rs if r["plan_time_median_s"] is not None]
        summary.append({"method": method, "escorts": escorts, "cell": cell, "solver": cells[cell][0], "envs": n,
                        "failures": fail, "failure_rate": fail / n, "failure_lo": lo, "failure_hi": hi,
                        "reach_rate": reach / n, "reach_lo": r_lo, "reach_hi": r_hi,
                        "plan_time_median_ms": 1e3 * statistics.median(times) if times else None})
        ref = groups.get((method, escorts, REFERENCE))
        if cell != REFERENCE and ref:
            envs = sorted(set(ref) & set(by_env))
            test = mcnemar_exact([ref[e]["collided"] for e in envs], [by_env[e]["collided"] for e in envs])
            pairs.append({"method": method, "escorts": escorts, "cell": cell, "envs": len(envs),
                          "cem_failures": sum(ref[e]["collided"] for e in envs),
                          "failures": sum(by_env[e]["collided"] for e in envs),
                          "only_cem_failed": test["n10"], "only_cell_failed": test["n01"], "p_mcnemar": test["p"]})
    ref_time = {(r["method"], r["escorts"]): r["plan_time_median_ms"] for r in summary if r["cell"] == REFERENCE}
    for r in summary:
        base = ref_time.get((r["method"], r["escorts"]))
        r["time_vs_cem"] = r["plan_time_median_ms"] / base if base and r["plan_time_median_ms"] else None
    return summary, pairs


def format_tables(summary, pairs) -> str:
    """The README's tables: outcomes and time per cell, then the paired tests."""
    lines = markdown_table(
        ["method", "escorts", "cell", "envs", "failure rate [95% CI]", "reach rate [95% CI]",
         "planning time per robot-step", "x Dec-CEM's time"],
        [[r["method"], r["escorts"], r["cell"], r["envs"], rate_ci(r, "failure"), rate_ci(r, "reach"),
          f"{r['plan_time_median_ms']:.2f} ms" if r["plan_time_median_ms"] is not None else "-",
          f"{r['time_vs_cem']:.2f}" if r["time_vs_cem"] is not None else "-"] for r in summary])
    lines += ["", *markdown_table(
        ["method", "escorts", "cell vs cem", "envs", "cem failed", "cell failed", "only cem", "only cell", "McNemar p"],
        [[r["method"], r["escorts"], r["cell"], r["envs"], r["cem_failures"], r["failures"], r["only_cem_failed"],
          r["only_cell_failed"], f"{r['p_mcnemar']:.3g}"] for r in pairs])]
    return "\n".join(lines)


SAMPLER_CELL_STYLE = {"pa=icem+spread,ea=cem": ("#ff9896", "<")}
"""Cells of :func:`draw_samplers` drawn apart from their solver's style
(:data:`escortopt.studies.figures.SAMPLER_STYLE`)."""
FAST_MARKERS = ("*", "P")
"""Markers of the fast cells (the candidates for a team at a third of Dec-CEM's time)."""


def draw_samplers(summary: list[dict[str, Any]], path, fast: tuple[str, ...] = FAST_CELLS) -> Path:
    """Failure rate (Wilson 95% intervals) against planning time per robot-step, one panel
    per method and team size; each sampler's default budget filled, its low budget hollow,
    the ``fast`` cells as stars and crosses; a dotted line at a third of Dec-CEM's time.
    Drawn as :mod:`escortopt.studies.figures` draws (and writes) its figures."""
    import numpy as np
    from matplotlib.figure import Figure

    from escortopt.methods import METHOD_STYLE

    from .figures import SAMPLER_STYLE, save_figure

    fast = tuple(fast)
    panels = sorted({(r["method"], r["escorts"]) for r in summary}, key=lambda p: (p[0] != "se", p[1]))
    fig = Figure(figsize=(3.4 * max(1, len(panels) // 2 or 1), 6.4 if len(panels) > 3 else 3.4))
    rows = 2 if len(panels) > 3 else 1
    axes = np.atleast_1d(fig.subplots(rows, (len(panels) + rows - 1) // rows, squeeze=False)).ravel()
    for ax, (method, escorts) in zip(axes, panels, strict=False):
        for r in (r for r in summary if (r["method"], r["escorts"]) == (method, escorts)):
            colour, marker = SAMPLER_CELL_STYLE.get(r["cell"], SAMPLER_STYLE.get(r["solver"], ("black", "o")))
            low = r["cell"].endswith("-low")
            if r["cell"] in fast:
                marker, low = FAST_MARKERS[fast.index(r["cell"]) % len(FAST_MARKERS)], False
            err = [[max(0.0, r["failure_rate"] - r["failure_lo"])], [max(0.0, r["failure_hi"] - r["failure_rate"])]]
            ax.errorbar(r["plan_time_median_ms"], r["failure_rate"], yerr=err, fmt=marker, color=colour,
                        mfc="white" if low else colour, ms=7, capsize=2,
                        label=r["cell"] if (method, escorts) == panels[0] else None)
        ax.set_title(f"{METHOD_STYLE.get(method, (method,))[0]}, {escorts} escort{'s' if escorts > 1 else ''}",
                     fontsize=9)
        ref = [r for r in summary if (r["method"], r["escorts"], r["cell"]) == (method, escorts, "cem")]
        if ref and ref[0]["plan_time_median_ms"]:
            ax.axvline(ref[0]["plan_time_median_ms"] / 3, color="grey", ls=":", lw=1,
                       label="a third of Dec-CEM's time" if (method, escorts) == panels[0] else None)
        ax.set_xlabel("planning time per robot-step [ms]", fontsize=8)
        ax.set_ylabel("PA failure rate", fontsize=8)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    if panels:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=5, fontsize=7)
    n = max((r["envs"] for r in summary), default=0)
    fig.suptitle(f"Sampling planners against Dec-CEM ({n} environments per point; hollow: the low budget; "
                 "stars and crosses: one round)")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return save_figure(fig, path)


def plan(args) -> Plan:
    """The sweep of ``escortopt study samplers``, or with ``--tune`` the tuning cells (into
    ``out/samplers-tuning`` by default, never the judging run's store)."""
    envs = envs_of(args, FULL_ENVS)
    base = load_config(args.config)
    if args.tune:
        if args.base_seed not in (0, TUNING_SEED):
            raise ConfigError(f"--tune runs on base_seed {TUNING_SEED}; got --base-seed {args.base_seed}")
        specs = runs(base, envs, escorts=args.escorts, methods=("se",), base_seed=TUNING_SEED, cells=TUNING_CELLS)
    else:
        specs = runs(base, envs, escorts=args.escorts, base_seed=args.base_seed)
    if args.tune and args.out == f"out/{NAME}":  # never the judging run's default store
        args.out = f"out/{NAME}-tuning"
    return Plan(specs)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The summary and the paired tests (CSV and printed) and the figure."""
    summary, pairs = summarise(records, TUNING_CELLS if args.tune else CELLS)
    return Outputs(csvs={"summary.csv": summary, "pairwise.csv": pairs},
                   figure=lambda path: draw_samplers(summary, path), printed=[format_tables(summary, pairs)])


run = study_command(__name__)

"""``escortopt study protect``: escorts that protect the PA in a moving world (docs/model.md,
When information arrives) -- the moving study's follow-up, with a store of its own.

Cells (:data:`CELLS`), on the Fig. 3 environments (``base_seed`` 0), 1 and 3 escorts, and
blind once per world:

* **world** (:data:`WORLDS`): static objects; 'cv' objects at v_obj 1 m/s (the moving
  study's main cell, its filter as there); 'ou' objects (integrated Ornstein-Uhlenbeck) at
  an RMS speed of 0.5 and 1 m/s with the matched filter, which reflects its means at the
  map's edge;
* **method**: SE everywhere, SI in the cv world (MI-UCB is left out: it does not look at
  the PA's path);
* **variant** (:data:`VARIANTS`): today's rewards; causal credit; causal credit with the PA
  that counts on its escorts; that with a bicycle PA (which can slow down and wait); and
  the same with bicycle escorts, which can slow down and keep station by the PA where the
  paper's constant-speed unicycles (4 m/s) run ahead.

Settings fixed before the final run, on tuning environments of base seed 7 (SE, cv at 1
m/s, 30-60 environments a variant): ``planner.look_lead`` = :data:`LEAD` and
``planner.look_hedge`` = :data:`HEDGE`; every other setting is the config's default.  A
failure is a collision; timeouts are counted apart.  Per cell: failure, timeout and reach
rates with Wilson 95% intervals, the belief's median NEES at the end (a consistent belief's
is ln 2 = 0.69), revisits per episode and the PA's median planned P_avoid; paired McNemar
tests of each variant against today's rewards (same world, method and team) and of 1
against 3 escorts.
"""

from __future__ import annotations

import statistics
from typing import Any

from escortopt.params import Config, ConfigError, load_config

from .runner import Outputs, Plan, int_list, study_command
from .stats import paired_failures, wilson
from .store import flatten
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci

NAME = "protect"
HELP = "escorts that protect in a moving world: causal credit, a PA that counts on its escorts, OU objects"
FULL_ENVS = 100
LEAD = 2
"""planner.look_lead of the causal variants (fixed on the tuning environments)."""
HEDGE = 0.9
"""planner.look_hedge of the counting variants (fixed on the tuning environments)."""
WORLDS: dict[str, dict[str, Any]] = {
    "static": {},
    "cv-1": {"belief.motion": "cv", "objects.motion": "cv", "objects.v_obj": 1.0},
    "ou-0.5": {"belief.motion": "ou", "objects.motion": "ou", "objects.v_rms": 0.5, "belief.edge_reflection": True},
    "ou-1": {"belief.motion": "ou", "objects.motion": "ou", "objects.v_rms": 1.0, "belief.edge_reflection": True},
}
"""Each world's settings (the belief first: every step of setting them is a valid config)."""
CAUSAL = {"planner.look_credit": "causal", "planner.look_lead": LEAD}
COUNTING = {**CAUSAL, "planner.pa_counts_on_escorts": True, "planner.look_hedge": HEDGE}
BICYCLE_ESCORTS = {"robots.ea.model": "bicycle"}
VARIANTS: dict[str, dict[str, Any]] = {
    "today": {},
    "causal": CAUSAL,
    "counting": COUNTING,
    "counting-bicycle-pa": {**COUNTING, "robots.pa.model": "bicycle"},
    "bicycle-escorts": BICYCLE_ESCORTS,
    "bicycle-escorts-causal": {**BICYCLE_ESCORTS, **CAUSAL},
    "bicycle-escorts-counting": {**BICYCLE_ESCORTS, **COUNTING},
}
"""Each variant's settings: the escorts' rewards and the robots' models."""
METHODS = ("se", "si")
MAIN = ("today", "causal", "bicycle-escorts-causal")
CELLS: dict[tuple[str, str], tuple[str, ...]] = {
    ("cv-1", "se"): tuple(VARIANTS),
    ("cv-1", "si"): MAIN,
    ("static", "se"): MAIN,
    ("ou-0.5", "se"): MAIN,
    ("ou-1", "se"): MAIN,
}
"""The variants each (world, method) runs: every variant in the main cell (SE, cv at 1 m/s),
today's, causal credit, and causal credit with bicycle escorts elsewhere."""


def _names(text: str, allowed, what: str) -> list[str]:
    import argparse

    values = [v.strip() for v in text.split(",") if v.strip()]
    if not values or set(values) - set(allowed):
        raise argparse.ArgumentTypeError(f"{what} must be among {', '.join(allowed)}, got {text!r}")
    return values


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=4, help="environments per cell (default: 4; --full: 100)")
    p.add_argument("--full", action="store_true", help="100 environments per cell")
    p.add_argument("--escorts", type=int_list, default=[1, 3], help="team sizes (default: 1,3)")
    p.add_argument("--worlds", type=lambda t: _names(t, WORLDS, "worlds"), default=list(WORLDS),
                   help=f"worlds ({', '.join(WORLDS)}; default: all)")
    p.add_argument("--methods", type=lambda t: _names(t, METHODS, "methods"), default=list(METHODS),
                   help="escort methods (se, si; default: both)")
    p.add_argument("--variants", type=lambda t: _names(t, VARIANTS, "variants"), default=list(VARIANTS),
                   help=f"variants ({', '.join(VARIANTS)}; default: all)")


def _cell(base: Config, world: str, method: str, variant: str, escorts: int, envs: int,
          base_seed: int) -> list[RunSpec]:
    settings = {"method": method, **WORLDS[world], **VARIANTS[variant]}
    if method == "blind":  # no escorts to count on, credit or model
        settings = {k: v for k, v in settings.items() if not k.startswith(("planner.", "robots.ea."))}
    axes = {k: [v] for k, v in settings.items()}
    axes["escorts"] = [escorts]
    specs = Study(name=NAME, base=base, axes=axes, envs=envs, base_seed=base_seed).runs()
    for s in specs:
        env = s.tags["env"]
        s.tags.clear()
        s.tags.update(world=world, method=method, variant=variant, escorts=escorts, env=env)
    return specs


def runs(base: Config | None = None, envs: int = 4, worlds=tuple(WORLDS), methods=METHODS,
         variants=tuple(VARIANTS), escorts=(1, 3), base_seed: int = 0) -> list[RunSpec]:
    """Every cell of :data:`CELLS` among the worlds, methods and variants asked for; blind
    once per world and PA model.  Ordered so that a
    partial run is useful: one escort first, environment by environment."""
    base = base or Config()
    specs: list[RunSpec] = []
    for w in worlds:
        for v in ("today", "counting-bicycle-pa"):
            if v in variants and any(v in CELLS.get((w, m), ()) for m in methods):
                specs += _cell(base, w, "blind", v, 0, envs, base_seed)
        for m in methods:
            for v in CELLS.get((w, m), ()):
                if v in variants:
                    for b in escorts:
                        specs += _cell(base, w, m, v, b, envs, base_seed)
    return sorted(specs, key=lambda s: (s.tags["escorts"] > 1, s.tags["env"], s.tags["escorts"]))


def records_of(specs: list[RunSpec], by_key: dict[str, dict]) -> list[dict]:
    """The records of the plan's runs, tagged as the plan tags them."""
    return [{**by_key[s.key], "tags": s.tags} for s in specs if s.key in by_key]


def _groups(records) -> dict[tuple, dict[int, dict]]:
    out: dict[tuple, dict[int, dict]] = {}
    for r in records:
        if r.get("status") == "ok":
            t = r["tags"]
            out.setdefault((t["world"], t["method"], t["variant"], t["escorts"]), {})[t["env"]] = r
    return out


def _median(rs, field):
    vals = [r[field] for r in rs if r.get(field) is not None]
    return statistics.median(vals) if vals else None


def summarise(records) -> tuple[list[dict], list[dict]]:
    """Summary rows per cell and the paired tests (module docstring)."""
    groups = _groups(records)
    order = {w: i for i, w in enumerate(WORLDS)}, {v: i for i, v in enumerate(VARIANTS)}
    summary = []
    for key in sorted(groups, key=lambda k: (order[0][k[0]], k[3], k[1], order[1][k[2]])):
        world, method, variant, escorts = key
        rs = list(groups[key].values())
        n = len(rs)
        fail, reach = sum(r["collided"] for r in rs), sum(r["reached"] for r in rs)
        timeouts = n - fail - reach
        row = {"world": world, "method": method, "variant": variant, "escorts": escorts, "envs": n,
               "failures": fail, "timeouts": timeouts, "failure_rate": fail / n, "timeout_rate": timeouts / n,
               "reach_rate": reach / n, "nees_final_median": _median(rs, "nees_final"),
               "revisits_mean": statistics.mean(r.get("revisits") or 0 for r in rs) if world != "static" else None,
               "pa_p_avoid_median": _median(rs, "pa_p_avoid_median")}
        row["failure_lo"], row["failure_hi"] = wilson(fail, n)
        row["reach_lo"], row["reach_hi"] = wilson(reach, n)
        summary.append(row)
    pairs = []
    for (world, method, variant, escorts), by_env in groups.items():
        if method == "blind":
            continue
        ref = groups.get((world, method, "today", escorts))
        if variant != "today" and ref:
            pairs.append({"world": world, "method": method, "variant": variant, "escorts": escorts,
                          "against": f"today, {escorts} escort(s)", **paired_failures(ref, by_env)})
        one = groups.get((world, method, variant, 1))
        if escorts == 3 and one:
            pairs.append({"world": world, "method": method, "variant": variant, "escorts": escorts,
                          "against": f"{variant}, 1 escort", **paired_failures(one, by_env)})
    pairs.sort(key=lambda r: (order[0][r["world"]], r["method"], order[1][r["variant"]], r["escorts"], r["against"]))
    return summary, pairs


def _f(v, fmt=".2f") -> str:
    return "-" if v is None else format(v, fmt)


def format_tables(summary, pairs) -> str:
    """The docs' tables: every cell, then the paired tests."""
    lines = markdown_table(
        ["world", "escorts", "method", "variant", "envs", "failure rate [95% CI]", "timeouts", "reach rate",
         "NEES at end (median)", "revisits", "PA's planned P_avoid"],
        [[r["world"], r["escorts"], r["method"], r["variant"], r["envs"], rate_ci(r, "failure"), r["timeouts"],
          f"{r['reach_rate']:.2f}", _f(r["nees_final_median"], ".3g"), _f(r["revisits_mean"]),
          _f(r["pa_p_avoid_median"], ".3f")] for r in summary])
    lines += ["", *markdown_table(
        ["world", "escorts", "method", "variant", "against", "envs", "reference failed", "cell failed",
         "only reference", "only cell", "McNemar p"],
        [[r["world"], r["escorts"], r["method"], r["variant"], r["against"], r["envs"], r["ref_failures"],
          r["failures"], r["only_ref_failed"], r["only_cell_failed"], f"{r['p_mcnemar']:.3g}"] for r in pairs])]
    return "\n".join(lines)


def _verdict(p: dict, alpha: float = 0.05) -> str:
    n = p["only_ref_failed"] + p["only_cell_failed"]
    if 2 * 0.5**n > alpha:
        return "not enough environments to tell"
    if p["p_mcnemar"] >= alpha:
        return "no significant difference"
    return "significantly fewer failures" if p["failures"] < p["ref_failures"] else "significantly more failures"


def _pair(pairs, world, method, variant, escorts, against):
    return next((p for p in pairs if (p["world"], p["method"], p["variant"], p["escorts"], p["against"]) ==
                 (world, method, variant, escorts, against)), None)


def _tested(p: dict) -> str:
    return f"{_verdict(p)} ({p['only_ref_failed']}:{p['only_cell_failed']}, McNemar p {p['p_mcnemar']:.2g})"


def claims(summary, pairs) -> list[str]:
    """One sentence per world and team size: the best variant against today's rewards,
    every number from the summary rows and tests."""
    out = []
    for world in WORLDS:
        for b in sorted({r["escorts"] for r in summary if r["world"] == world and r["escorts"] > 0}):
            cells = [r for r in summary if r["world"] == world and r["escorts"] == b and r["method"] != "blind"]
            today = {r["method"]: r for r in cells if r["variant"] == "today"}
            if not cells or not today:
                continue
            rank = list(VARIANTS)
            best = min(cells, key=lambda r: (r["failure_rate"], r["method"], rank.index(r["variant"])))
            ref = today.get(best["method"])
            text = (f"{world}, {b} escort(s): the best cell is {best['method']} {best['variant']} "
                    f"({rate_ci(best, 'failure')})")
            pair = _pair(pairs, world, best["method"], best["variant"], b, f"today, {b} escort(s)")
            if pair and ref:
                text += f", against {best['method']} today {rate_ci(ref, 'failure')}: {_tested(pair)}"
            one = _pair(pairs, world, best["method"], best["variant"], b, f"{best['variant']}, 1 escort")
            if one:
                text += f"; against its 1 escort ({one['ref_failures']} failures): {_tested(one)}"
            worse = [p for p in pairs if (p["world"], p["escorts"]) == (world, b)
                     and p["against"].startswith("today,") and _verdict(p) == "significantly more failures"]
            if worse:
                text += "; significantly worse than today: " + ", ".join(
                    f"{p['method']} {p['variant']} ({p['failures']} against {p['ref_failures']}, "
                    f"p {p['p_mcnemar']:.2g})" for p in worse)
            out.append(text)
    return out


def plan(args) -> Plan:
    """The sweep of ``escortopt study protect``."""
    envs = FULL_ENVS if args.full else args.envs
    if envs < 1:
        raise ConfigError(f"envs must be an integer >= 1, got {envs}")
    return Plan(runs(load_config(args.config), envs, args.worlds, args.methods, args.variants, args.escorts,
                     args.base_seed))


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The summary, the paired tests and every run (CSV), the tables and claims printed, the figure."""
    summary, pairs = summarise(records)
    return Outputs(csvs={"summary.csv": summary, "pairwise.csv": pairs, "runs.csv": [flatten(r) for r in records]},
                   figure=lambda path: draw_protect(summary, path),
                   printed=[format_tables(summary, pairs), "\n".join(["", *claims(summary, pairs)])],
                   wrote=["summary.csv", "pairwise.csv"])


run = study_command(__name__)

TITLES = {"static": "static objects", "cv-1": "cv objects, initial speed up to v_obj = 1 m/s",
          "ou-0.5": "OU objects, v_rms 0.5 m/s", "ou-1": "OU objects, v_rms 1 m/s"}
"""The worlds' panel titles."""
LABELS = {"today": "today", "causal": "causal", "counting": "causal +\nPA counts", "counting-bicycle-pa":
          "causal + PA counts,\nbicycle PA", "bicycle-escorts": "bicycle\nescorts",
          "bicycle-escorts-causal": "bicycle esc.,\ncausal",
          "bicycle-escorts-counting": "bicycle esc.,\n+ PA counts"}
"""The variants' short labels on the figure's axis."""


def draw_protect(summary: list[dict[str, Any]], path):
    """Failure rate (95% CI) of every variant, one panel per world: SE filled, SI open, one
    marker per team size; blind (unicycle PA) as a grey band."""
    from matplotlib.figure import Figure

    from .figures import save_figure

    worlds = [w for w in WORLDS if any(r["world"] == w for r in summary)]
    main = "cv-1" if "cv-1" in worlds else None
    rest = [w for w in worlds if w != main]
    fig = Figure(figsize=(11.0, 8.4 if main and rest else 4.6))
    grid = fig.add_gridspec(2 if main and rest else 1, max(len(rest), 1))
    axes = []
    if main:
        axes.append(fig.add_subplot(grid[0, :]))
    for i in range(len(rest)):
        axes.append(fig.add_subplot(grid[-1, i], sharey=axes[0] if axes else None))
    worlds = ([main] if main else []) + rest
    sizes = sorted({r["escorts"] for r in summary if r["escorts"] > 0})
    markers = dict(zip(sizes, "os^D", strict=False))
    for ax, world in zip(axes, worlds, strict=False):
        rows = [r for r in summary if r["world"] == world]
        blind = next((r for r in rows if r["method"] == "blind" and r["variant"] == "today"), None)
        if blind:
            ax.axhspan(blind["failure_lo"], blind["failure_hi"], color="0.88", zorder=0)
            ax.axhline(blind["failure_rate"], color="0.5", lw=1, label="blind, unicycle PA (95% CI)")
        variants = [v for v in VARIANTS if any(r["variant"] == v and r["method"] != "blind" for r in rows)]
        for x, variant in enumerate(variants):
            for j, (method, color) in enumerate((("se", "#1f77b4"), ("si", "#ff7f0e"))):
                for k, b in enumerate(sizes):
                    r = next((r for r in rows if (r["variant"], r["method"], r["escorts"]) == (variant, method, b)),
                             None)
                    if r is None:
                        continue
                    y = r["failure_rate"]
                    ax.errorbar(x + 0.14 * (2 * j + k) - 0.21, y, yerr=[[y - r["failure_lo"]], [r["failure_hi"] - y]],
                                color=color, marker=markers[b], mfc=color if method == "se" else "white", ms=5,
                                capsize=2, lw=1, ls="none", label=f"{method.upper()}, {b} escort{'s' * (b > 1)}")
        ax.set_xticks(range(len(variants)))
        ax.set_xticklabels([LABELS[v] for v in variants], fontsize=7.5)
        n = sorted({r["envs"] for r in rows})
        ax.set_title(f"{TITLES[world]} ({'/'.join(map(str, n))} envs)", fontsize=9)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3, axis="y")
    for ax in axes:
        ax.set_ylabel("PA failure rate: collisions (95% CI)", fontsize=8)
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, h)
    fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=5, fontsize=7.5, frameon=False)
    fig.suptitle("Escorts that protect: static objects, cv at v_obj 1 m/s, OU at v_rms 0.5 and 1 m/s", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return save_figure(fig, path)


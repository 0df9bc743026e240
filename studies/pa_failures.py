"""``escortopt study pa-failures``: why an IPOPT PA fails in closed loop, and what helps.

In the solvers study an IPOPT PA with Dec-CEM escorts (``pa=ipopt,ea=cem``, SE, 2
escorts) fails far more often than Dec-CEM, although open loop IPOPT finds better PA
plans.  This study re-runs it on the same 50 environments, keeping every episode, and
classifies every collision from what happened at the :data:`WINDOW` steps before it:

- **solver failure**: IPOPT did not converge at one of those steps (the team then applied
  the previous plan shifted);
- **stayed in the previous basin**: at one of those steps a better local optimum of the
  same PA reward existed -- a multi-start search (IPOPT from :data:`SEARCH_RESTARTS` of
  Dec-CEM's first-iteration samples, and Dec-CEM polished by IPOPT) from the same state
  and belief found a plan at least :data:`BETTER_TOL` nats better than the warm-started
  IPOPT plan -- and that plan keeps clear of the object that was hit;
- **symmetric point**: the hit object's belief mean lay on the plan (within
  :data:`SYMMETRIC_TOL` of sqrt(r_O^2 + s^2)), where the avoid term's lateral gradient
  vanishes and a local solver cannot tell which side to pass;
- **other**: none of these.  For every collision the table also says whether the hit
  object had been measured, and whether the belief was wrong about it: the true position
  more than :data:`SURPRISE` belief standard deviations from the belief mean (a 2-D
  Gaussian puts exp(-SURPRISE^2 / 2) = 13.5% of its mass that far out).

The first cause that applies is the one counted (that order); every flag is also counted
on its own.  Then one remedy per confirmed cause runs on the same environments, each
paired (McNemar) against the IPOPT PA and against Dec-CEM.  The settings here were fixed
before the final run.  Last, :func:`broadcast_spreads` measures the spread each PA solver
broadcasts to its escorts (the cause the remedies point to).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from escortopt import Belief, PlanningContext, Team, environment
from escortopt.params import Config, load_config

from .collisions import collided_pa, hit_object, object_facts
from .runner import Outputs, Plan, envs_of, study_command
from .stats import mcnemar_exact, wilson
from .sweep import RunSpec, Study, set_field
from .tables import markdown_table, rate_ci

NAME = "pa-failures"
HELP = "why an IPOPT PA fails with SE escorts: every collision classified, one remedy per cause"
FULL_ENVS = 50
SUBJECT = "pa=ipopt,ea=cem"
WINDOW = 5
"""Steps before (and including) the collision step whose plans are examined (5 s, 10 m)."""
BETTER_TOL = 0.05
"""A better basin must beat the executed plan by this much PA reward (nats)."""
SEARCH_RESTARTS = 32
"""IPOPT starts of the multi-start search for a better basin at each examined step."""
SYMMETRIC_TOL = 0.25
"""An object's mean within this fraction of sqrt(r_O^2 + s^2) of the plan is 'on' it."""
SURPRISE = 2.0
"""The belief was wrong about the hit object if the truth lay this many belief stds from its mean."""
CELLS: dict[str, tuple[str, dict[str, Any]]] = {
    "cem": ("cem", {}),
    SUBJECT: (SUBJECT, {}),
    "pa=ipopt+restarts,ea=cem": (SUBJECT, {"solvers.ipopt.restarts": 8}),
    "pa=cem+ipopt,ea=cem": ("pa=cem+ipopt,ea=cem", {}),
    "pa=ipopt+spread,ea=cem": (SUBJECT, {"solvers.ipopt.broadcast_std": 0.25}),
}
"""Cell -> (solver spec, settings).  The remedy for 'stayed in the previous basin' is the
IPOPT PA with 8 restarts from Dec-CEM's samples (``solvers.ipopt.restarts``); the hybrid
(global search by Dec-CEM every step, then IPOPT, broadcasting Dec-CEM's distribution) is
the solvers study's cell, re-run here for the pairing.  The last cell tests what the
classification left (added after it, before its only run): the IPOPT PA broadcasting its
plan with the spread of Dec-CEM's PA after its first round (0.25 of the half-range)
instead of the floor, so that the escorts plan for the paths near its plan too."""


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=5, help="environments per cell (default: 5)")
    p.add_argument("--full", action="store_true", help=f"the solvers study's {FULL_ENVS} environments")


def runs(base: Config, envs: int, base_seed: int = 0) -> list[RunSpec]:
    """Every cell, SE with 2 escorts; the subject's episodes are kept (tag ``cell``)."""
    base = base.replace(method="se", escorts=2)
    specs = []
    for cell, (solver, fields) in CELLS.items():
        cfg = base
        for name, value in fields.items():
            cfg = set_field(cfg, name, value)
        for spec in Study(name=NAME, base=cfg, envs=envs, base_seed=base_seed, solver=solver,
                          keep_episode=cell == SUBJECT).runs():
            spec.tags["cell"] = cell
            specs.append(spec)
    return specs


# ---------------------------------------------------------------------------- analysis

SPREAD_SOLVERS = ("ipopt", "icem", "cem", "mppi")
"""The PA solvers whose broadcast spread :func:`broadcast_spreads` measures."""
SPREAD_ENVS = 10


def broadcast_spreads(base: Config, envs: int = SPREAD_ENVS) -> list[dict[str, Any]]:
    """The spread each PA solver broadcasts: the median std (as a fraction of the
    control's half-range) it sends after each communication round of the first step, on
    SE environments 0.. envs-1 with 2 escorts (the solvers study's; the PA's reward does
    not depend on its escorts, so it plans alone).  What the escorts' SE reward samples
    the PA's plan from."""
    from escortopt.solvers import make_solver

    rows = []
    for name in SPREAD_SOLVERS:
        per_round: list[list[float]] = [[] for _ in range(base.planner.rounds)]
        for spec in Study(name=NAME, base=base.replace(method="se", escorts=2), envs=envs).runs():
            cfg = Config.from_dict(spec.config)
            team = Team.from_config(cfg)
            _, belief = environment(cfg)
            ctx = PlanningContext(cfg, team, team.starts, belief, (True,) * len(team))
            pa = team.principals[0]
            solver = make_solver(name, cfg, np.random.default_rng(0))
            solver.start(ctx, pa, None)
            for k in range(cfg.planner.rounds):
                _, std = solver.improve({})
                per_round[k].append(float(np.median(np.asarray(std) / team.models[pa].half_range)))
        rows.append({"pa_solver": name, "envs": envs,
                     **{f"round_{k + 1}": float(np.median(v)) for k, v in enumerate(per_round)}})
    return rows


def _context(cfg: Config, team: Team, rec: dict[str, Any], k: int) -> PlanningContext:
    states = tuple(np.asarray(x, float) for x in rec["states"][k])
    belief = Belief(mean=np.asarray(rec["belief_mean"][k], float), info=1.0 / np.asarray(rec["belief_var"][k], float))
    return PlanningContext(cfg, team, states, belief, (True,) * len(team))


def _pa_reward(ctx: PlanningContext, pa: int, U: np.ndarray) -> float:
    return float(ctx.objective(pa).condition({})(np.asarray(U, float)[None])[0])


def best_plan(ctx: PlanningContext, pa: int) -> tuple[np.ndarray, float]:
    """The best PA plan a multi-start search finds from this context: IPOPT from
    :data:`SEARCH_RESTARTS` of Dec-CEM's first samples (and from the zero plan), and
    Dec-CEM polished by IPOPT (that polish with the same restarts), every candidate
    scored on the PA reward (the planner's own)."""
    from escortopt.solvers import make_solver

    cfg = set_field(ctx.config, "solvers.ipopt.restarts", SEARCH_RESTARTS)
    ctx = PlanningContext(cfg, ctx.team, ctx.states, ctx.belief, ctx.active)
    best, best_r = None, -math.inf
    for name in ("ipopt", "cem+ipopt"):
        s = make_solver(name, cfg, np.random.default_rng(0))
        s.start(ctx, pa, None)
        for _ in range(cfg.planner.rounds):
            s.improve({})
        U = s.finish().controls
        r = _pa_reward(ctx, pa, U)
        if r > best_r:
            best, best_r = U, r
    assert best is not None
    return best, best_r


def classify(record: dict[str, Any]) -> dict[str, Any]:
    """One collided episode of the subject: the flags and the counted cause."""
    cfg = Config.from_dict(record["config"])
    team = Team.from_config(cfg)
    pa = collided_pa(record, team)
    model = team.models[pa]
    rec = record["episode"]["record"]
    objects = np.asarray(rec["true_objects"], float)
    last = len(rec["time"]) - 1
    hit = hit_object(record)
    r_o, p_o = cfg.task.object_radius, cfg.task.p_obstacle
    flags = {"solver_failure": False, "better_basin": False, "better_basin_any": False, "symmetric": False}
    steps = []
    for k in range(max(0, last - WINDOW + 1), last + 1):
        ctx = _context(cfg, team, rec, k)
        stats = rec["plan_stats"][k][pa]
        U = np.asarray(rec["plans"][k][pa], float)
        x0 = ctx.states[pa]
        P = model.positions(x0, U[None], cfg.dynamics.dt)[0]
        mu, var = ctx.belief.mean[hit], ctx.belief.variance[hit]
        offset = float(np.min(np.linalg.norm(P - mu, axis=1)))
        scale = math.sqrt(r_o**2 + var)
        # the plan's collision probability with the hit object on the belief (closed form)
        risk = 1.0 - float(np.prod(1.0 - p_o * (r_o**2 / scale**2)
                                   * np.exp(-0.5 * np.sum((P - mu) ** 2, axis=1) / scale**2)))
        reward = _pa_reward(ctx, pa, U)
        U_best, r_best = best_plan(ctx, pa)
        X_best = model.rollout(x0, U_best[None], cfg.dynamics.dt)[0]
        clear_best = min(float(model.clearance(X_best[t], U_best[t], cfg.dynamics.dt, objects[hit:hit + 1])[0])
                         for t in range(len(U_best)))  # along the swept arcs, as the episode judges
        better = r_best > reward + BETTER_TOL
        flags["solver_failure"] |= not stats.get("success", True)
        flags["better_basin_any"] |= better
        flags["better_basin"] |= better and clear_best > cfg.task.collision_radius
        flags["symmetric"] |= offset < SYMMETRIC_TOL * scale
        steps.append({"step": k, "success": bool(stats.get("success", True)), "reward": reward, "best_reward": r_best,
                      "gain": r_best - reward, "best_clearance_m": clear_best, "offset_m": offset,
                      "offset_scaled": offset / scale, "belief_risk": risk})
    cause = ("solver failure" if flags["solver_failure"] else "stayed in the previous basin" if flags["better_basin"]
             else "symmetric point" if flags["symmetric"] else "other")
    seen = object_facts(record, hit)  # measured (from the measurement record), prior and final belief errors
    return {"env": record["tags"]["env"], "seed": record["seed"], "collision_step": last, "object": hit,
            "cause": cause, **flags,
            "measured": seen["measured"],
            "belief_error_m": seen["belief_error_m"], "belief_std_m": seen["belief_std_m"],
            "surprised": bool(seen["belief_error_m"] > SURPRISE * seen["belief_std_m"]),
            "prior_error_m": seen["prior_error_m"],
            "max_gain": max(s["gain"] for s in steps),
            "min_offset_scaled": min(s["offset_scaled"] for s in steps),
            "max_belief_risk": max(s["belief_risk"] for s in steps)}


def summarise(records: list[dict[str, Any]], progress: bool = False):
    """(per-cell outcome rows, paired tests, one row per classified collision, cause counts)."""
    ok = [r for r in records if r.get("status") == "ok"]
    groups: dict[str, dict[int, dict]] = {}
    for r in ok:
        groups.setdefault(r["tags"]["cell"], {})[r["tags"]["env"]] = r
    summary = []
    for cell in (c for c in CELLS if c in groups):
        rs = list(groups[cell].values())
        n, fail = len(rs), sum(r["collided"] for r in rs)
        lo, hi = wilson(fail, n)
        summary.append({"cell": cell, "envs": n, "failures": fail, "failure_rate": fail / n, "failure_lo": lo,
                        "failure_hi": hi, "reach_rate": sum(r["reached"] for r in rs) / n,
                        "solver_failures": sum(r["solver_failures"] for r in rs),
                        "plan_time_median_ms": 1e3 * float(np.median([r["plan_time_median_s"] for r in rs]))})
    pairs = []
    for ref in ("cem", SUBJECT):
        for cell in (c for c in CELLS if c in groups and c not in ("cem", ref)):
            if ref not in groups:
                continue
            envs = sorted(set(groups[ref]) & set(groups[cell]))
            t = mcnemar_exact([groups[ref][e]["collided"] for e in envs], [groups[cell][e]["collided"] for e in envs])
            pairs.append({"reference": ref, "cell": cell, "envs": len(envs), "only_reference_failed": t["n10"],
                          "only_cell_failed": t["n01"], "p_mcnemar": t["p"]})
    collided = sorted((r for r in groups.get(SUBJECT, {}).values() if r["collided"]), key=lambda r: r["tags"]["env"])
    it = collided
    if progress:
        from tqdm import tqdm
        it = tqdm(collided, unit="collision", desc="classifying")
    failures = [classify(r) for r in it]
    for f in failures:  # what the other cells did on the same environment
        for cell in CELLS:
            if cell != SUBJECT and f["env"] in groups.get(cell, {}):
                f[f"{cell} collided"] = bool(groups[cell][f["env"]]["collided"])
    return summary, pairs, failures, cause_counts(failures)


def cause_counts(failures: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per counted cause: how many, and how many of them each other cell avoided."""
    rows = []
    causes = ("solver failure", "stayed in the previous basin", "symmetric point", "other")
    for cause in causes:
        mine = [f for f in failures if f["cause"] == cause]
        row: dict[str, Any] = {"cause": cause, "collisions": len(mine)}
        for cell in CELLS:
            if cell != SUBJECT:
                known = [f for f in mine if f"{cell} collided" in f]
                row[f"{cell} avoided"] = sum(not f[f"{cell} collided"] for f in known)
        rows.append(row)
    return rows


def format_tables(summary, pairs, failures, counts, spreads=()) -> str:
    lines = markdown_table(
        ["cell", "envs", "failure rate [95% CI]", "reach rate", "solver failures", "planning time per robot-step"],
        [[r["cell"], r["envs"], rate_ci(r, "failure"), f"{r['reach_rate']:.2f}", r["solver_failures"],
          f"{r['plan_time_median_ms']:.1f} ms"] for r in summary])
    lines += ["", *markdown_table(
        ["reference", "cell", "envs", "only reference failed", "only cell failed", "McNemar p"],
        [[r["reference"], r["cell"], r["envs"], r["only_reference_failed"], r["only_cell_failed"],
          f"{r['p_mcnemar']:.3g}"] for r in pairs])]
    others = [c for c in CELLS if c != SUBJECT]
    lines += ["", *markdown_table(["counted cause", "collisions", *[f"{c} avoided" for c in others]],
                                  [[r["cause"], r["collisions"], *[r.get(f"{c} avoided", "-") for c in others]]
                                   for r in counts])]
    if spreads:
        rounds = [k for k in spreads[0] if k.startswith("round_")]
        lines += ["", *markdown_table(["PA solver", "envs", *[f"spread broadcast after {k.replace('_', ' ')}"
                                                              for k in rounds]],
                                      [[r["pa_solver"], r["envs"], *[f"{r[k]:.3f}" for k in rounds]]
                                       for r in spreads])]
    n = len(failures)
    if n:
        flag = {k: sum(f[k] for f in failures) for k in ("solver_failure", "better_basin_any", "better_basin",
                                                        "symmetric", "measured", "surprised")}
        lines += ["", f"Of {n} collisions: {flag['solver_failure']} with a solver failure in the last {WINDOW} steps; "
                      f"{flag['better_basin_any']} with a better basin of the PA reward (>= {BETTER_TOL} nats), "
                      f"{flag['better_basin']} of them clear of the object hit; {flag['symmetric']} with the hit "
                      f"object's mean on the plan; the hit object had been measured in {flag['measured']}; the "
                      f"truth lay more than {SURPRISE:g} belief stds from its mean in {flag['surprised']}; "
                      f"median belief error "
                      f"of the hit object {np.median([f['belief_error_m'] for f in failures]):.2f} m "
                      f"(prior error {np.median([f['prior_error_m'] for f in failures]):.2f} m)."]
    return "\n".join(lines)


def plan(args) -> Plan:
    """The sweep of ``escortopt study pa-failures``; the config is kept for the broadcast spreads."""
    envs = envs_of(args, FULL_ENVS)
    base = load_config(args.config)
    return Plan(lambda: runs(base, envs, base_seed=args.base_seed), base)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The classification and the broadcast spreads: CSVs and tables."""
    summary, pairs, failures, counts = summarise(records, progress=not args.quiet)
    spreads = broadcast_spreads(plan.context)
    return Outputs(csvs={"spreads.csv": spreads, "summary.csv": summary, "pairwise.csv": pairs,
                         "failures.csv": failures, "causes.csv": counts},
                   printed=[format_tables(summary, pairs, failures, counts, spreads)],
                   wrote=["summary.csv", "pairwise.csv", "failures.csv", "causes.csv", "spreads.csv"])


run = study_command(__name__)

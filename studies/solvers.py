"""``escortopt study solvers``: which solver is better where, on exactly the same problems.

**Open loop.** A fixed, seeded set of planning problems taken from real closed-loop
episodes (Dec-CEM, SE, 2 escorts): at regularly spaced steps, the PA's problem and one
escort's problem, with the robots' states, the belief of that step and the teammates'
recorded plans (held fixed, as deterministic distributions).  Every solver -- and CEM at
several sample budgets -- solves every problem cold (no previous plan), and every plan is
scored on the SAME reference reward: the numpy objective with the hard range indicator
and the EXACT (Gauss-Hermite) avoid estimator, teammates at their recorded plans.  Per
problem, ``regret`` is the best reference reward any solver reached minus this one's.

**Closed loop.** Outcome rates per solver (every robot using it, or the centralised IPOPT
planner of :mod:`escortopt.solvers.joint`) for blind and SE with 2 escorts over seeded
environments, with Wilson intervals and McNemar tests against CEM.

**Resuming.** With ``--resume`` the closed loop runs only the runs its store lacks, and the
open loop solves only the (problem, solver) pairs ``open_loop.csv`` lacks (on the same
problem set, checked row by row), every regret recomputed over all rows: a solver added to
:data:`SOLVERS` is run alone.

This module is ``escortopt.studies.solvers``; the solvers themselves are the top-level package
``solvers``, imported inside the functions that solve: a script run from ``paper_figs/``
has that directory first on ``sys.path``, where ``paper_figs/solvers.py`` would be found
under the same name.
"""

from __future__ import annotations

import signal
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from escortopt import Belief, Config, PlanningContext, Team, run_episode
from escortopt.params import ConfigError, load_config

from .runner import open_store, run_specs
from .stats import mcnemar_exact, wilson
from .store import read_csv, write_csv
from .sweep import Interrupted, RunSpec, Study, set_field, signals_deferred
from .tables import markdown_table, rate_ci

NAME = "solvers"
HELP = "every solver on the same problems: open loop and closed loop"
FULL_PROBLEMS, FULL_ENVS = 100, 50
SOLVERS = ("cem", "ipopt", "scp", "cem+ipopt", "cma-es", "ilqr", "cem+ilqr")
CEM_BUDGETS = (25, 50, 100, 200, 500, 1000)
BUDGETS: dict[str, tuple[int, ...]] = {
    "cem": CEM_BUDGETS,
    "icem": (25, 50, 100, 200, 500),
    "mppi": (25, 50, 100, 200, 500),
    "predictive-sampling": (25, 50, 100, 200, 500),
}
"""The sampling planners at several budgets (samples per iteration; every other setting
at its default): the regret-against-time curves.  200 is each one's default."""
SAMPLES_FIELD = {"cem": "solvers.cem.samples", "icem": "solvers.icem.samples", "mppi": "solvers.mppi.samples",
                 "predictive-sampling": "solvers.predictive_sampling.samples"}
CLOSED_LOOP_SOLVERS = ("cem", "ipopt", "scp", "cem+ipopt", "centralised-ipopt", "ilqr", "cem+ilqr")
PER_ROLE = ("pa=ipopt,ea=cem", "pa=cem,ea=ipopt", "pa=cem+ipopt,ea=cem", "pa=cem,ea=cem+ipopt",
            "pa=ilqr,ea=cem", "pa=cem+ilqr,ea=cem")
"""SE teams mixing solvers by role: which role does a gradient solver hurt?  iLQR's escort
cells (``pa=cem,ea=ilqr``, ``pa=cem,ea=cem+ilqr``) are not in it yet: an iLQR escort takes
about 0.2 s a step (linear convergence on the escorts' rewards, docs/ilqr.md), 10-15 s an
episode, and the team of iLQR escorts is in the ``ilqr`` and ``cem+ilqr`` cells."""
SPREAD_CELLS: dict[str, tuple[str, dict[str, Any]]] = {
    "pa=ilqr+spread,ea=cem": ("pa=ilqr,ea=cem", {"solvers.ilqr.broadcast_std": 0.25}),
}
"""SE cells of a solver spec with settings: the iLQR PA broadcasting its plan with the spread
of Dec-CEM's PA after its first round (0.25 of the half-range, as the pa-failures study's
``pa=ipopt+spread,ea=cem``) instead of the floor: does an iLQR PA need the spread an IPOPT PA
needs?"""
REFERENCE_POINTS = 8


def add_arguments(p) -> None:
    p.add_argument("--problems", type=int, default=50, help="open-loop problems (default: 50)")
    p.add_argument("--envs", type=int, default=5, help="closed-loop environments per cell (default: 5)")
    p.add_argument("--full", action="store_true", help="100 problems and 50 environments per cell")
    p.add_argument("--skip-closed", action="store_true", help="only the open-loop part")


def problem_set(base: Config, n_problems: int = 50, n_envs: int = 4, stride: int = 3) -> list[dict[str, Any]]:
    """Planning problems from real episodes: (context, robot, teammates' plans) per entry.

    Episodes are SE with 2 escorts, seeds 0, 1, ... (at least ``n_envs`` of them, more if
    needed); from every ``stride``-th step the PA problem and the first escort's problem
    are taken, and ``n_problems`` of them are picked evenly spread over all.
    """
    from escortopt.solvers import DecCEM  # the top-level package; imported here, see the module docstring

    cfg0 = base.replace(method="se", escorts=2)
    found: list[dict[str, Any]] = []
    env = 0
    while env < n_envs or len(found) < n_problems:
        cfg = cfg0.replace(seed=env)
        res = run_episode(cfg, DecCEM())
        team = Team.from_config(cfg)
        for k in range(0, len(res.times), stride):
            belief = Belief(mean=res.belief_mean[k], info=1.0 / res.belief_var[k])
            ctx = PlanningContext(cfg, team, tuple(x.copy() for x in res.states[k]), belief, (True,) * len(team))
            for robot in (0, team.escorts[0]):
                plans = {o: res.plans[k][o] for o in range(len(team)) if o != robot}
                found.append({"env": env, "step": k, "robot": robot, "role": team.roles[robot],
                              "ctx": ctx, "plans": plans})
        env += 1
    pick = np.unique(np.linspace(0, len(found) - 1, n_problems).round().astype(int))  # spread over all envs
    return [found[i] for i in pick]


def reference_score(problem: dict[str, Any], U: np.ndarray) -> float:
    """The reference reward: hard indicator, exact estimator, teammates at their plans."""
    ctx = problem["ctx"]
    planner = replace(ctx.config.planner, estimator="exact", quadrature_points=REFERENCE_POINTS)
    ref = replace(ctx, config=ctx.config.replace(planner=planner))
    objective = ref.objective(problem["robot"])
    fixed = {o: np.asarray(problem["plans"][o], float)[None] for o in objective.others}
    return float(objective.condition(fixed)(np.asarray(U, float)[None])[0])


def with_samples(cfg: Config, solver: str, samples: int) -> Config:
    """``cfg`` with the sampler ``solver`` at ``samples`` per iteration (Dec-CEM keeps its
    10% elites; iCEM's population stays at least twice its elites).  The budget and the
    elites change together: either alone could be invalid in between."""
    if solver == "cem":
        cem = replace(cfg.solvers.cem, samples=samples, elites=max(2, samples // 10))
        return cfg.replace(solvers=cfg.solvers.replace(cem=cem))
    if solver == "icem":
        icem = cfg.solvers.icem
        icem = replace(icem, samples=samples, elites=max(1, min(icem.elites, samples // 2)))
        return cfg.replace(solvers=cfg.solvers.replace(icem=icem))
    return set_field(cfg, SAMPLES_FIELD[solver], samples)


def solve(problem: dict[str, Any], solver: str, samples: int | None = None, seed: int = 0) -> dict[str, Any]:
    """One cold solve of a problem; the plan's reference score and the wall time.  With
    ``samples`` the sampler ``solver`` runs at that budget (:func:`with_samples`)."""
    from escortopt.solvers import make_solver

    ctx = problem["ctx"]
    if samples is not None:
        ctx = replace(ctx, config=with_samples(ctx.config, solver, samples))
    cfg = ctx.config
    models = ctx.team.models
    floor = cfg.planner.min_std
    others = {o: (np.asarray(plan, float), np.broadcast_to(floor * models[o].half_range, np.shape(plan)))
              for o, plan in problem["plans"].items()}
    s = make_solver(solver, cfg, np.random.default_rng(seed))
    t0 = time.perf_counter()
    try:
        s.start(ctx, problem["robot"], None)
        for _ in range(cfg.planner.rounds):
            s.improve(others)
        plan = s.finish()
        ok, status, U = bool(plan.stats.success), str(plan.stats.status), plan.controls
    except Exception as exc:  # a failure is data
        U = np.zeros((cfg.planner.horizon, models[problem["robot"]].nu))
        ok, status = False, f"{type(exc).__name__}: {exc}"
    elapsed = time.perf_counter() - t0
    return {"solver": solver if samples is None else f"{solver}-{samples}", "family": solver,
            "samples": samples, "success": ok, "status": status, "time_s": elapsed,
            "reference": reference_score(problem, U) if np.all(np.isfinite(U)) else None}


def warm_up(problems: list[dict[str, Any]], solvers=SOLVERS) -> None:
    """Build every solver's cached graphs and compile the kernels before timing."""
    seen = set()
    for pr in problems:
        key = (pr["role"], pr["ctx"].config.method)
        if key in seen:
            continue
        seen.add(key)
        for name in solvers:
            solve(pr, name)


def _label(name: str, samples: int | None) -> str:
    return name if samples is None else f"{name}-{samples}"


def open_loop(problems: list[dict[str, Any]], solvers=SOLVERS, budgets=None,
              progress: bool = True, stored: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Every solver, and every sampler at every budget of ``budgets`` (default
    :data:`BUDGETS`), on every problem: tidy rows with regret.  ``stored``: the rows of an
    earlier run on the same problems (``open_loop.csv``, ``--resume``); a (problem, solver)
    found there is not solved again (its time is the earlier run's), every regret is
    recomputed over all rows.  Stored rows of other problems: a ConfigError."""
    budgets = BUDGETS if budgets is None else budgets
    jobs = [(name, None) for name in solvers] + [(name, k) for name, ks in budgets.items() for k in ks]
    done: dict[tuple[int, str], dict[str, Any]] = {}
    for r in stored or ():
        i = int(r["problem"])
        if i >= len(problems) or (r["env"], r["step"], r["role"]) != (problems[i]["env"], problems[i]["step"],
                                                                    problems[i]["role"]):
            raise ConfigError(f"the stored open loop's problem {i} (env {r['env']}, step {r['step']}, {r['role']}) "
                              "is not this problem set's: pass --fresh to start over")
        done[(i, str(r["solver"]))] = r
    todo = [(name, k) for name, k in jobs
            if any((i, _label(name, k)) not in done for i in range(len(problems)))]
    warm_up(problems, tuple(dict.fromkeys(name for name, _ in todo)))
    rows = []
    it = range(len(problems))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, unit="problem", desc="open loop")
    for i in it:
        pr = problems[i]
        mine = [dict(done[(i, _label(name, k))]) if (i, _label(name, k)) in done else
                {"problem": i, "env": pr["env"], "step": pr["step"], "role": pr["role"], **solve(pr, name, k)}
                for name, k in jobs]
        scores = [r["reference"] for r in mine if r["reference"] is not None]
        best = max(scores) if scores else None
        for r in mine:
            r["regret"] = None if r["reference"] is None or best is None else best - r["reference"]
        rows += mine
    return rows


def open_loop_summary(rows: list[dict[str, Any]], tol: float = 1e-2) -> list[dict[str, Any]]:
    """Per role and solver: median regret, share of problems within ``tol`` nats of the
    best, success rate and median time."""
    out = []
    for role in sorted({r["role"] for r in rows}):
        for name in dict.fromkeys(r["solver"] for r in rows):
            mine = [r for r in rows if r["role"] == role and r["solver"] == name]
            reg = [r["regret"] for r in mine if r["regret"] is not None]
            out.append({"role": role, "solver": name, "family": mine[0]["family"], "samples": mine[0]["samples"],
                        "problems": len(mine), "median_regret": statistics.median(reg) if reg else None,
                        "mean_regret": statistics.fmean(reg) if reg else None,
                        "within_tol": sum(g <= tol for g in reg) / len(mine),
                        "success_rate": sum(r["success"] for r in mine) / len(mine),
                        "median_time_ms": 1e3 * statistics.median(r["time_s"] for r in mine)})
    return out


def runs(base: Config, envs: int, solvers=CLOSED_LOOP_SOLVERS, per_role=PER_ROLE, spread_cells=SPREAD_CELLS,
         base_seed: int = 0) -> list[RunSpec]:
    """The closed loop: blind and SE with every solver on every robot, SE with solvers
    mixed by role, and SE with the cells of :data:`SPREAD_CELLS` (tagged with their name)."""
    base = base.replace(method="se", escorts=2)
    everyone = Study(name=NAME, base=base, envs=envs, base_seed=base_seed,
                     axes={"method": ["blind", "se"], "escorts": [2], "solver": list(solvers)})
    mixed = Study(name=NAME, base=base, envs=envs, base_seed=base_seed,
                  axes={"method": ["se"], "escorts": [2], "solver": list(per_role)})
    specs = everyone.runs() + (mixed.runs() if per_role else [])
    for cell, (solver, fields) in spread_cells.items():
        cfg = base
        for name, value in fields.items():
            cfg = set_field(cfg, name, value)
        for spec in Study(name=NAME, base=cfg, envs=envs, base_seed=base_seed,
                          axes={"method": ["se"], "escorts": [2], "solver": [solver]}).runs():
            spec.tags["solver"] = cell
            specs.append(spec)
    return specs


def summarise(records: list[dict[str, Any]]) -> tuple[list[dict], list[dict]]:
    """The closed loop: outcome rows per (method, solver) and McNemar tests against CEM."""
    ok = [r for r in records if r.get("status") == "ok"]
    groups: dict[tuple[str, str], dict[int, dict]] = {}
    for r in ok:
        groups.setdefault((r["tags"]["method"], r["tags"]["solver"]), {})[r["tags"]["env"]] = r
    summary, pairs = [], []
    for (method, solver), runs in sorted(groups.items()):
        n = len(runs)
        fail = sum(r["collided"] for r in runs.values())
        reach = sum(r["reached"] for r in runs.values())
        f_lo, f_hi = wilson(fail, n)
        summary.append({"method": method, "solver": solver, "envs": n, "failure_rate": fail / n,
                        "failure_lo": f_lo, "failure_hi": f_hi, "reach_rate": reach / n,
                        "solver_failures": sum(r["solver_failures"] for r in runs.values()),
                        "plan_time_median_ms": 1e3 * statistics.median(r["plan_time_median_s"]
                                                                       for r in runs.values())})
        base = groups.get((method, "cem"))
        if solver != "cem" and base:
            envs = sorted(set(base) & set(runs))
            t = mcnemar_exact([base[e]["collided"] for e in envs], [runs[e]["collided"] for e in envs])
            pairs.append({"method": method, "solver": solver, "envs": len(envs), "only_cem_failed": t["n10"],
                          "only_solver_failed": t["n01"], "p_mcnemar": t["p"]})
    return summary, pairs


def format_open_loop(summary) -> str:
    return "\n".join(markdown_table(
        ["role", "solver", "problems", "median regret", "mean regret", "within 0.01 of best", "success",
         "median time"],
        [[r["role"], r["solver"], r["problems"], f"{r['median_regret']:.3g}", f"{r['mean_regret']:.3g}",
          f"{100 * r['within_tol']:.0f}%", f"{100 * r['success_rate']:.0f}%", f"{r['median_time_ms']:.1f} ms"]
         for r in summary]))


def format_closed_loop(summary, pairs) -> str:
    lines = markdown_table(
        ["method", "solver", "envs", "failure rate [95% CI]", "reach rate", "solver failures",
         "planning time per robot-step"],
        [[r["method"], r["solver"], r["envs"], rate_ci(r, "failure"),
          f"{r['reach_rate']:.2f}", r["solver_failures"], f"{r['plan_time_median_ms']:.0f} ms"] for r in summary])
    lines += ["", *markdown_table(
        ["method", "solver vs cem", "envs", "only cem failed", "only solver failed", "McNemar p"],
        [[r["method"], r["solver"], r["envs"], r["only_cem_failed"], r["only_solver_failed"],
          f"{r['p_mcnemar']:.3g}"] for r in pairs])]
    return "\n".join(lines)


def format_tables(open_summary, summary=None, pairs=None) -> str:
    """The open-loop table, then (if there is a closed loop) its outcome and paired tables."""
    text = format_open_loop(open_summary)
    return text if summary is None else text + "\n\n" + format_closed_loop(summary, pairs)


OPEN_LOOP_COLUMNS: dict[str, tuple[type, ...]] = {
    "problem": (int,), "env": (int,), "step": (int,), "role": (str,), "solver": (str,), "family": (str,),
    "samples": (int, type(None)), "success": (bool,), "time_s": (int, float), "reference": (int, float, type(None))}
"""The columns of ``open_loop.csv`` that ``--resume`` reuses, with their types."""


def read_open_loop(path: Path) -> list[dict[str, Any]]:
    """The rows of an earlier run's ``open_loop.csv`` (``--resume``): a damaged file, or a row
    without one of :data:`OPEN_LOOP_COLUMNS` of its type, is a ConfigError naming the file and
    what to do."""
    fix = "delete it to solve the open loop again, or pass --fresh to start over"
    rows = read_csv(path, fix)
    for i, row in enumerate(rows, 1):
        for name, types in OPEN_LOOP_COLUMNS.items():
            value = row.get(name)
            if (isinstance(value, bool) and bool not in types) or not isinstance(value, types) or \
                    (name == "problem" and isinstance(value, int) and value < 0):
                raise ConfigError(f"{path}: row {i} is not a row of the open loop ({name} {value!r}) (a damaged CSV "
                                  f"file: {fix})")
    return rows


def run(args) -> int:
    """``escortopt study solvers``: the open loop (not a sweep: every solver on one problem
    set, in this process), then the closed-loop sweep; their tables and the figure."""
    from .figures import draw_solver_pareto

    n_problems, envs = (FULL_PROBLEMS, FULL_ENVS) if args.full else (args.problems, args.envs)
    if n_problems < 1 or envs < 1:
        raise ConfigError(f"problems and envs must be integers >= 1, got {n_problems} and {envs}")
    base = load_config(args.config)
    out = Path(args.out)
    with open_store(args, NAME) as store:  # fails early (a bad store, a running sweep), held to the end
        csv_path = out / "open_loop.csv"
        stored = read_open_loop(csv_path) if args.resume and csv_path.is_file() else None  # before any work
        try:
            print(f"open loop: collecting {n_problems} problems from closed-loop episodes ...")
            problems = problem_set(base, n_problems)
            if stored is not None:
                print(f"open loop: reusing {len(stored)} stored rows of {csv_path}")
            rows = open_loop(problems, progress=not args.quiet, stored=stored)
            open_summary = open_loop_summary(rows)
        except Interrupted as exc:
            raise Interrupted(exc.signum, f"interrupted ({signal.Signals(exc.signum).name}) during the open loop: "
                                          f"nothing of it written to {out}") from None
        # a SIGINT or SIGTERM while its files are written stops the study once they are in place
        with signals_deferred(f"the open loop was written to {out}; --resume goes on with the closed loop"):
            write_csv(rows, csv_path)
            write_csv(open_summary, out / "open_loop_summary.csv")
            png = draw_solver_pareto(open_summary, out / "solvers.png")
        print(format_open_loop(open_summary))
        if not args.skip_closed:
            records = list(run_specs(args, runs(base, envs, base_seed=args.base_seed), store).values())
            closed, pairs = summarise(records)
            write_csv(closed, out / "closed_loop_summary.csv")
            write_csv(pairs, out / "closed_loop_pairwise.csv")
            print(format_closed_loop(closed, pairs))
    print(f"wrote {out / 'open_loop.csv'}, {out / 'open_loop_summary.csv'}, {png}"
          + ("" if args.skip_closed else f", {out / 'closed_loop_summary.csv'}, {out / 'closed_loop_pairwise.csv'}"))
    return 0

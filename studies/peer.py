"""``escortopt peer``: iLQR beside a real peer, crocoddyl's SolverBoxFDDP
(:mod:`escortopt.solvers.crocoddyl_peer`), and IPOPT, on the same PA problems from the same starts.

The problems: the bench's PA problem (:func:`escortopt.studies.bench.bench_context` with one escort:
PA alone, T = 20, N = 20, the PA at the left edge of the object region) on the
environments of seeds 0 .. ``problems`` - 1.  Each is solved from two starts:

* ``warm``: IPOPT's solution with its last control reset (the shifted plan a
  receding-horizon re-solve starts from, as in ``escortopt bench``'s ``ilqr_pa_warm``);
* ``cold``: the neutral plan (zero turn rate).

Solvers, each from the same start on the same parameters: ``ilqr`` ([solvers.ilqr]
defaults: full DDP), ``ilqr-gn`` (the same with ``ddp = false``: Gauss-Newton, crocoddyl's
model of the dynamics), ``crocoddyl`` (SolverBoxFDDP, its default ``th_stop`` 1e-9, 100
iterations as iLQR's ``max_iter``) and ``ipopt`` (from the warm start with its warm-start
options, ``solvers.ipopt.warm_start``; from the cold start with its defaults).  Each
repeat times one solve of each solver in turn (interleaved: the same load for all), the
parameters packed inside the timed part for every solver.  Every plan is scored on IPOPT's
evaluation of the PA's reward; the regret of a solver is the best reward any of them
reached on that problem and start minus its own.

Printed: one line per problem, start and solver (median ms, iterations, converged, reward,
regret), then per start and solver the median time over problems, the mean regret, the
number converged, and the median over problems of the per-pair time ratio to crocoddyl.
crocoddyl is an optional extra: without it the command is one line, exit status 2.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import replace
from typing import Any

import numpy as np

SOLVERS = ("ilqr", "ilqr-gn", "crocoddyl", "ipopt")


def _solvers(ctx, plan: np.ndarray, lam: np.ndarray | None, warm: bool) -> tuple[dict[str, Any], Any]:
    """One timed closure per solver, each re-solving the PA's problem from ``plan`` (each
    returns the controls it reached, its iterations and whether it converged), and the peer."""
    from escortopt.solvers.crocoddyl_peer import CrocoddylPA
    from escortopt.solvers.ilqr import IlqrSolver, built_functions
    from escortopt.solvers.ipopt_mpc import IpoptSolver
    from escortopt.solvers.symbolic_reward import reward_key, reward_values

    from .bench import with_warm_ipopt

    cfg = ctx.config
    gn_cfg = cfg.replace(solvers=cfg.solvers.replace(ilqr=replace(cfg.solvers.ilqr, ddp=False)))
    ipopt_ctx = with_warm_ipopt(ctx) if warm else ctx
    ilqr, ilqr_gn = IlqrSolver(cfg, np.random.default_rng(0)), IlqrSolver(gn_cfg, np.random.default_rng(0))
    ipopt = IpoptSolver(ipopt_ctx.config, np.random.default_rng(0))
    key = reward_key(ctx, 0)
    peer = CrocoddylPA(key, max_iter=cfg.solvers.ilqr.max_iter)
    layout = built_functions(key).reward  # the PA's parameter layout (the same for every solver)

    def robot(solver, c):
        def run():
            solver.start(c, 0, None)
            if isinstance(solver, IpoptSolver):
                solver.set_initial_guess(plan, lam if warm else None)
            else:
                solver.set_initial_guess(plan)
            solver.improve({})
            out = solver.finish()
            return out.controls, out.stats.iterations, bool(out.stats.success)
        return run

    def crocoddyl():
        p = layout.pack(reward_values(ctx, 0, {}, cfg.solvers.ilqr.sharpness))
        r = peer.solve(ctx.states[0], p, plan)
        return r.U, r.iterations, r.converged
    return {"ilqr": robot(ilqr, ctx), "ilqr-gn": robot(ilqr_gn, ctx), "crocoddyl": crocoddyl,
            "ipopt": robot(ipopt, ipopt_ctx)}, peer


def compare(problems: int = 5, repeats: int = 5, verbose: bool = True) -> dict[str, Any]:
    """Run the comparison (see the module docstring); returns its rows and summary."""
    from escortopt.solvers.crocoddyl_peer import import_crocoddyl
    from escortopt.solvers.ipopt_mpc import IpoptSolver
    from escortopt.solvers.symbolic_reward import vec

    from .bench import _as_shifted, bench_context, quartiles, with_warm_ipopt

    croc = import_crocoddyl()  # before any work: one line if it is missing
    rows: list[dict[str, Any]] = []
    pair_ratios: dict[tuple[str, str], list[float]] = {}
    for seed in range(problems):
        ctx = bench_context(escorts=1, samples=1000, seed=seed)
        warm_ctx = with_warm_ipopt(ctx)
        ref = IpoptSolver(warm_ctx.config, np.random.default_rng(0))
        ref.start(warm_ctx, 0, None)
        ref.improve({})
        solution = ref.finish().controls
        nu = solution.shape[1]
        assert ref.multipliers is not None and ref.p is not None
        lam = _as_shifted(ref.multipliers.reshape((-1, nu), order="F")).ravel(order="F")
        for start, plan in (("warm", _as_shifted(solution)), ("cold", np.zeros_like(solution))):
            fns, peer = _solvers(ctx, plan, lam, start == "warm")
            peer.check_stagewise(ctx.states[0], ref.p, plan, ref.problem.value(vec(plan), ref.p))
            times: dict[str, list[float]] = {name: [] for name in fns}
            last: dict[str, tuple] = {}
            for i in range(repeats + 1):  # the first round warms up (builds, caches)
                for name, fn in fns.items():
                    t0 = time.perf_counter()
                    last[name] = fn()
                    if i:
                        times[name].append(time.perf_counter() - t0)
            rewards = {name: ref.problem.value(vec(U), ref.p) for name, (U, _, _) in last.items()}
            best = max(rewards.values())
            for name in fns:
                _, iterations, converged = last[name]
                rows.append({"seed": seed, "start": start, "solver": name,
                             "median_ms": 1e3 * statistics.median(times[name]), "iterations": iterations,
                             "converged": converged, "reward": rewards[name], "regret": best - rewards[name]})
                pair_ratios.setdefault((start, name), []).append(statistics.median(
                    [a / b for a, b in zip(times[name], times["crocoddyl"], strict=True)]))
    summary = []
    for start in ("warm", "cold"):
        for name in SOLVERS:
            own = [r for r in rows if r["start"] == start and r["solver"] == name]
            ratios = pair_ratios[(start, name)]
            q1, q3 = quartiles(ratios)
            summary.append({"start": start, "solver": name,
                            "median_ms": statistics.median(r["median_ms"] for r in own),
                            "mean_regret": statistics.fmean(r["regret"] for r in own),
                            "max_regret": max(r["regret"] for r in own),
                            "median_iterations": statistics.median(r["iterations"] for r in own),
                            "converged": sum(r["converged"] for r in own), "problems": len(own),
                            "ratio_vs_crocoddyl": statistics.median(ratios), "ratio_q1": q1, "ratio_q3": q3})
    result = {"crocoddyl": croc.__version__, "problems": problems, "repeats": repeats, "rows": rows,
              "summary": summary}
    if verbose:
        print(format_result(result))
    return result


def format_result(result: dict[str, Any]) -> str:
    """The rows and the summary as text."""
    lines = [f"crocoddyl {result['crocoddyl']}; PA alone, T=20, N=20; {result['problems']} problems, median of "
             f"{result['repeats']} interleaved repeats", "",
             f"{'seed':>4} {'start':<5} {'solver':<10}{'ms':>9}{'iter':>6} {'conv':<5}{'reward':>18}{'regret':>10}"]
    for r in result["rows"]:
        lines.append(f"{r['seed']:>4} {r['start']:<5} {r['solver']:<10}{r['median_ms']:>9.2f}{r['iterations']:>6} "
                     f"{'yes' if r['converged'] else 'no':<5}{r['reward']:>18.9f}{r['regret']:>10.1e}")
    lines += ["", f"{'start':<5} {'solver':<10}{'median ms':>10}{'x crocoddyl':>12}{'(quartiles)':>16}"
              f"{'mean regret':>12}{'max regret':>11}{'iter':>6}{'converged':>10}"]
    for s in result["summary"]:
        lines.append(f"{s['start']:<5} {s['solver']:<10}{s['median_ms']:>10.2f}{s['ratio_vs_crocoddyl']:>12.4f}"
                     f"{'':>3}{s['ratio_q1']:.4f}-{s['ratio_q3']:.4f}{s['mean_regret']:>12.1e}{s['max_regret']:>11.1e}"
                     f"{s['median_iterations']:>6g}{s['converged']:>6}/{s['problems']}")
    return "\n".join(lines)


def write_json(result: dict[str, Any], path: str) -> None:
    with open(path, "w") as fh:
        json.dump(result, fh, indent=2)

"""``escortopt study ...``: the sweep-backed studies (Fig. 3, Fig. 4, estimators).

Every study writes under its ``--out`` directory: ``results.jsonl`` (the store: one
record per finished run), tidy CSV tables and the figure drawn from them.
"""

from __future__ import annotations

from pathlib import Path

from escortopt.params import METHODS, ConfigError, load_config

from .runner import add_engine_args, int_list, method_list, open_store, run_specs
from .store import flatten, write_csv
from .tables import markdown_table, rate_ci


def cmd_fig3(args) -> int:
    from .figures import draw_fig3
    from .fig3 import FULL_ENVS, fig3_study, summarise

    envs = FULL_ENVS if args.full else args.envs
    if envs < 1:
        raise ConfigError(f"envs must be an integer >= 1, got {envs}")
    study = fig3_study(load_config(args.config), envs=envs, escorts=args.escorts, methods=args.methods,
                       base_seed=args.base_seed)
    with open_store(args, study.name) as store:
        records = list(run_specs(args, study.runs(), store).values())
    summary, pairwise = summarise(records, args.escorts, args.methods)
    out = Path(args.out)
    write_csv([flatten(r) for r in records], out / "runs.csv")
    write_csv(summary, out / "summary.csv")
    write_csv(pairwise, out / "pairwise.csv")
    png = draw_fig3(summary, out / "fig3.png")
    print(format_fig3(summary, pairwise))
    print(f"wrote {out / 'runs.csv'}, {out / 'summary.csv'}, {out / 'pairwise.csv'}, {png}")
    return 0


def format_fig3(summary, pairwise) -> str:
    """Markdown tables of the Fig. 3 summary and the paired tests."""
    lines = markdown_table(
        ["escorts", "method", "envs", "failure rate [95% CI]", "reach rate [95% CI]", "time to goal (median)"],
        [[r["escorts"], r["method"], r["envs"], rate_ci(r, "failure"),
          rate_ci(r, "reach"),
          f"{r['time_to_goal_median']:.0f} s" if r["time_to_goal_median"] is not None else "-"]
         for r in summary if r["envs"]])
    lines += [""] + markdown_table(
        ["escorts", "a", "b", "a failed", "b failed", "only a", "only b", "McNemar p"],
        [[r["escorts"], r["a"], r["b"], f"{r['a_failures']}/{r['envs']}", f"{r['b_failures']}/{r['envs']}",
          r["only_a_failed"], r["only_b_failed"], f"{r['p_mcnemar']:.3g}"] for r in pairwise])
    return "\n".join(lines)


FIG4_METHODS = ("blind", "mi-ucb", "se", "si")  # the paper's row order
FIG4_TIMES = (10.0, 20.0, 30.0, 40.0)


def fig4_episodes(records) -> dict:
    """method -> stored episode dict, in the paper's row order."""
    by_method = {r["tags"]["method"]: r["episode"] for r in records if r.get("status") == "ok" and "episode" in r}
    return {m: by_method[m] for m in FIG4_METHODS if m in by_method}


def cmd_fig4(args) -> int:
    import json

    from .plots import draw_snapshot_grid
    from .sweep import Study

    if args.env < 0:
        raise ConfigError(f"env must be an integer >= 0, got {args.env}")
    base = load_config(args.config)
    study = Study(name="fig4", base=base, axes={"method": list(FIG4_METHODS), "escorts": [2]}, envs=args.env + 1,
                  base_seed=args.base_seed, keep_episode=True)
    specs = [s for s in study.runs() if s.tags["env"] == args.env]
    with open_store(args, study.name) as store:
        episodes = fig4_episodes(run_specs(args, specs, store).values())
    out = Path(args.out)
    for m, ep in episodes.items():
        (out / "episodes").mkdir(parents=True, exist_ok=True)
        (out / "episodes" / f"{m}.json").write_text(json.dumps(ep))
        ttg = f", {ep['time_to_goal']:.0f} s" if ep["time_to_goal"] is not None else ""
        print(f"{m:>7}: {ep['outcome']}{ttg}")
    png = draw_snapshot_grid(episodes, list(FIG4_TIMES), out / "fig4.png")
    print(f"wrote {out / 'episodes'}/*.json, {png}")
    return 0


def cmd_estimators(args) -> int:
    from . import estimators as est
    from .figures import draw_estimator_bias

    study = est.estimator_study(load_config(args.config), envs=args.envs, base_seed=args.base_seed)
    with open_store(args, study.name) as store:
        records = list(run_specs(args, study.runs(), store).values())
    bias, outcome, pairs = est.summarise(records)
    out = Path(args.out)
    write_csv(bias, out / "bias.csv")
    write_csv(outcome, out / "outcomes.csv")
    write_csv(pairs, out / "pairwise.csv")
    write_csv([flatten(r) for r in records], out / "runs.csv")
    png = draw_estimator_bias(bias, out / "estimators.png")
    print(format_estimators(est.bias_summary(bias), outcome, pairs))
    print(f"wrote {out / 'bias.csv'}, {out / 'outcomes.csv'}, {out / 'pairwise.csv'}, {png}")
    return 0


def format_estimators(summary: dict, outcome, pairs) -> str:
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
    lines += [""] + markdown_table(
        ["method", "envs", "only closed failed", "only exact failed", "McNemar p"],
        [[r["method"], r["envs"], r["only_closed_failed"], r["only_exact_failed"], f"{r['p_mcnemar']:.3g}"]
         for r in pairs])
    return "\n".join(lines)


def cmd_solvers(args) -> int:
    from . import solvers as ss
    from .figures import draw_solver_pareto

    n_problems, envs = (100, 50) if args.full else (args.problems, args.envs)
    if n_problems < 1 or envs < 1:
        raise ConfigError(f"problems and envs must be integers >= 1, got {n_problems} and {envs}")
    base = load_config(args.config)
    out = Path(args.out)
    with open_store(args, "solvers") as store:  # fails early (a bad store, a running sweep), held to the end
        print(f"open loop: collecting {n_problems} problems from closed-loop episodes ...")
        problems = ss.problem_set(base, n_problems)
        rows = ss.open_loop(problems, progress=not args.quiet)
        summary = ss.open_loop_summary(rows)
        write_csv(rows, out / "open_loop.csv")
        write_csv(summary, out / "open_loop_summary.csv")
        png = draw_solver_pareto(summary, out / "solvers.png")
        print(format_open_loop(summary))
        if not args.skip_closed:
            records = list(run_specs(args, ss.closed_loop_runs(base, envs, base_seed=args.base_seed), store).values())
            closed, pairs = ss.closed_loop_summary(records)
            write_csv(closed, out / "closed_loop_summary.csv")
            write_csv(pairs, out / "closed_loop_pairwise.csv")
            print(format_closed_loop(closed, pairs))
    print(f"wrote {out / 'open_loop.csv'}, {out / 'open_loop_summary.csv'}, {png}"
          + ("" if args.skip_closed else f", {out / 'closed_loop_summary.csv'}, {out / 'closed_loop_pairwise.csv'}"))
    return 0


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
    lines += [""] + markdown_table(
        ["method", "solver vs cem", "envs", "only cem failed", "only solver failed", "McNemar p"],
        [[r["method"], r["solver"], r["envs"], r["only_cem_failed"], r["only_solver_failed"],
          f"{r['p_mcnemar']:.3g}"] for r in pairs])
    return "\n".join(lines)


def cmd_comms(args) -> int:
    from . import comms as cs
    from .figures import draw_comms

    envs = 100 if args.full else args.envs
    if envs < 1:
        raise ConfigError(f"envs must be an integer >= 1, got {envs}")
    base = load_config(args.config)
    with open_store(args, "comms") as store:
        records = list(run_specs(args, cs.comms_runs(base, envs, args.base_seed), store).values())
    rows, tests = cs.summarise(records)
    out = Path(args.out)
    write_csv(rows, out / "summary.csv")
    write_csv(tests, out / "pairwise.csv")
    png = draw_comms(rows, out / "comms.png", base.planner.rounds)
    print(format_comms(rows, tests))
    print(f"wrote {out / 'summary.csv'}, {out / 'pairwise.csv'}, {png}")
    return 0


def format_comms(rows, tests) -> str:
    lines = markdown_table(
        ["method", "loss", "delay [exchanges]", "envs", "failure rate [95% CI]", "reach rate"],
        [[r["method"], f"{r['loss']:g}", r["delay"], r["envs"],
          rate_ci(r, "failure"), f"{r['reach_rate']:.2f}"] for r in rows])
    lines += [""] + markdown_table(
        ["method", "loss", "delay", "envs", "only perfect failed", "only degraded failed", "McNemar p"],
        [[t["method"], f"{t['loss']:g}", t["delay"], t["envs"], t["only_perfect_failed"], t["only_degraded_failed"],
          f"{t['p_mcnemar']:.3g}"] for t in tests])
    return "\n".join(lines)


def cmd_vehicles(args) -> int:
    from . import vehicles as vs
    from .figures import draw_vehicles

    envs, n_problems = (vs.FULL_ENVS, 100) if args.full else (args.envs, args.problems)
    if envs < 1 or n_problems < 1:
        raise ConfigError(f"envs and problems must be integers >= 1, got {envs} and {n_problems}")
    base = load_config(args.config)
    out = Path(args.out)
    open_summary = None
    with open_store(args, "vehicles") as store:
        records = list(run_specs(args, vs.closed_loop_runs(base, envs, base_seed=args.base_seed), store).values())
        summary, pairs = vs.summarise(records)
        write_csv(summary, out / "summary.csv")
        write_csv(pairs, out / "pairwise.csv")
        if not args.skip_open:
            print(f"open loop: {n_problems} problems of bicycle robots ...")
            rows, open_summary = vs.open_loop(base, n_problems, progress=not args.quiet)
            write_csv(rows, out / "open_loop.csv")
            write_csv(open_summary, out / "open_loop_summary.csv")
    png = draw_vehicles(summary, out / "vehicles.png")
    print(vs.format_tables(summary, pairs, open_summary))
    print(f"wrote {out / 'summary.csv'}, {out / 'pairwise.csv'}, {png}")
    return 0


def add_study_parser(sub) -> None:
    study = sub.add_parser("study", help="run a sweep-backed study (fig3, fig4, estimators, solvers, comms, vehicles)")
    ssub = study.add_subparsers(dest="study", required=True)

    f3 = ssub.add_parser("fig3", help="PA failure rate per method and team size (paper Fig. 3)")
    f3.add_argument("--envs", type=int, default=10, help="environments per cell (default: 10, the paper's)")
    f3.add_argument("--full", action="store_true", help="100 environments per cell")
    f3.add_argument("--escorts", type=int_list, default=[1, 2, 3], help="team sizes (default: 1,2,3)")
    f3.add_argument("--methods", type=method_list, default=list(METHODS), help="methods (default: all four)")
    add_engine_args(f3, "out/fig3")
    f3.set_defaults(func=cmd_fig3)

    f4 = ssub.add_parser("fig4", help="4 x 4 snapshot grid, every method on one environment (paper Fig. 4)")
    f4.add_argument("--env", "--seed", dest="env", type=int, default=0,
                    help="environment index, as in fig3 (default: 0)")
    add_engine_args(f4, "out/fig4")
    f4.set_defaults(func=cmd_fig4)

    so = ssub.add_parser("solvers", help="every solver on the same problems: open loop and closed loop")
    so.add_argument("--problems", type=int, default=50, help="open-loop problems (default: 50)")
    so.add_argument("--envs", type=int, default=5, help="closed-loop environments per cell (default: 5)")
    so.add_argument("--full", action="store_true", help="100 problems and 50 environments per cell")
    so.add_argument("--skip-closed", action="store_true", help="only the open-loop part")
    add_engine_args(so, "out/solvers")
    so.set_defaults(func=cmd_solvers)

    co = ssub.add_parser("comms", help="PA failure rate as messages are lost or delayed (SE, MI-UCB, 2 escorts)")
    co.add_argument("--envs", type=int, default=10, help="environments per point (default: 10)")
    co.add_argument("--full", action="store_true", help="100 environments per point")
    add_engine_args(co, "out/comms")
    co.set_defaults(func=cmd_comms)

    ve = ssub.add_parser("vehicles", help="bicycle PA against the unicycle PA (blind, SE, MI-UCB, 1-3 escorts)")
    ve.add_argument("--envs", type=int, default=10, help="environments per cell (default: 10)")
    ve.add_argument("--problems", type=int, default=30, help="open-loop bicycle problems (default: 30)")
    ve.add_argument("--full", action="store_true", help="100 environments per cell and 100 open-loop problems")
    ve.add_argument("--skip-open", action="store_true", help="only the closed-loop part")
    add_engine_args(ve, "out/vehicles")
    ve.set_defaults(func=cmd_vehicles)

    es = ssub.add_parser("estimators", help="closed-form versus exact avoid probability: bias and outcomes")
    es.add_argument("--envs", type=int, default=6, help="environments (default: 6; 100 for the full study)")
    add_engine_args(es, "out/estimators")
    es.set_defaults(func=cmd_estimators)

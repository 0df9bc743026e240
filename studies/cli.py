"""The ``escortopt`` command line.

    escortopt run [--method M] [--escorts N] [--seed S] [--solver S] [--decentralised processes] [--centralised]
                  [--config FILE] [--out DIR] [--gif]
    escortopt bench [--repeats R] [--json FILE] [--markdown FILE] [--scaling] [--breakdown] [--drawing]
    escortopt peer [--problems N] [--repeats R] [--json FILE]
                   (iLQR beside crocoddyl's box-FDDP and IPOPT; crocoddyl is an optional extra)
    escortopt calibrate [--seeds N] [--workers W] [--engine local|dask] [--resume | --fresh] [--out DIR]
    escortopt config [--config FILE]      (every parameter as commented TOML)
    escortopt repair STORE_OR_DIR         (set a damaged store's bad lines aside, then --resume)
    escortopt export [--out DIR] [--config FILE] [--horizon T] [--objects N] [--escorts B] [--c] [--describe]
                     (CasADi files, C code and manifest.json)
    escortopt study fig3|fig4|estimators|solvers|comms|vehicles|calibrate [its options]
                    [--workers W] [--engine local|dask --address H:P] [--resume | --fresh] [--out DIR]
                    (each study is the module studies/<name>.py; ``calibrate`` is ``study calibrate``)

Bad input (an unknown method, a negative variance, a horizon below 1, ...) is reported
as ``error: <field> must be ...`` before any work, with exit status 2 and no traceback;
so is a file named on the command line that cannot be used (a config that is missing, not
a regular file, over 16 MiB or not TOML, an output directory that cannot be written or that
another ``escortopt run`` is writing, a store of another study or one that another sweep
holds: see :mod:`escortopt.studies.files`), an option outside its range (``--envs``,
``--workers``, ``--base-seed``, ...: :func:`_out_of_range`), and options that cannot be used
as given (``--resume`` with ``--fresh``, an empty ``--out`` or one with a name too long for
its file system: :func:`_bad_option`).  SIGINT or SIGTERM stops any command with one line
``interrupted (SIGTERM): ...`` and exit status 128 + the signal's number
(:func:`escortopt.studies.sweep.interrupts_raise`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import signal
import sys
import warnings
from pathlib import Path

from escortopt.methods import METHODS
from escortopt.params import MAX_SEED, ConfigError, load_config

from .files import check_output_dir, check_output_file, run_lock, write_outputs
from .runner import add_engine_args

STUDIES = ("fig3", "fig4", "estimators", "solvers", "pa_failures", "collisions", "comms", "vehicles", "samplers",
           "search", "moving", "protect", "calibrate", "compare")
"""The studies, one line each: ``escortopt study <name>`` runs the module
``studies/<name>.py`` (its ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args)``;
every one but ``solvers`` a :class:`escortopt.studies.runner.StudyModule`, whose sweep and outputs
:func:`escortopt.studies.runner.run_study` runs; see docs/adding-a-study.md)."""


def parse_solver(text: str):
    """'cem' (every robot) or 'pa=ipopt,ea=cem' (per role), checked against the registry."""
    from escortopt.solvers import parse_solver_spec

    try:
        return parse_solver_spec(text)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _episode(cfg, progress: bool, solver="cem", processes: bool = False, centralised: bool = False):
    """Run one episode (any solver per role; each robot in its own process if asked; or
    the centralised IPOPT planner), with an optional progress bar over steps."""
    from escortopt import run_episode
    from escortopt.solvers import CentralisedIpopt, DecentralisedTeam, ProcessTeam

    team = CentralisedIpopt() if centralised else (ProcessTeam if processes else DecentralisedTeam)(solver)
    if not progress:
        return run_episode(cfg, team)
    from tqdm import tqdm

    bar = tqdm(total=round(cfg.task.time_limit / cfg.dynamics.dt), unit="step",
               desc=f"{cfg.method} x{cfg.escorts} seed {cfg.seed}", file=sys.stderr)

    def on_step(k, n):
        bar.total = n
        bar.update(1)

    try:
        result = run_episode(cfg, team, on_step=on_step)
        if bar.total and bar.n < bar.total:  # it ended before its time limit: the bar ends full, saying why
            bar.total = bar.n
            bar.set_postfix_str(f"{result.outcome} at step {bar.n}", refresh=False)
            bar.refresh()
        return result
    finally:
        bar.close()


def cmd_run(args) -> int:
    cfg = load_config(args.config, method=args.method, escorts=args.escorts, seed=args.seed)
    solver = parse_solver(args.solver)
    if args.centralised and (args.solver != "cem" or args.decentralised != "in-process"):
        raise ConfigError("--centralised plans every robot in one IPOPT problem: it takes no --solver "
                          "or --decentralised")
    out = check_output_dir(args.out)
    from .sweep import Interrupted, signals_deferred

    with run_lock(out):  # one run at a time into a directory; refused here, before any work
        from escortopt.simulation import ScenarioWarning, scenario_warnings

        notes = scenario_warnings(cfg)  # a start or goal inside a true object: said once, before the episode
        for note in notes:
            print(f"warning: {note}", file=sys.stderr)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ScenarioWarning)  # (the episode's own copy of the same)
                result = _episode(cfg, progress=not args.quiet, solver=solver,
                                  processes=args.decentralised == "processes", centralised=args.centralised)
        except Interrupted as exc:
            raise Interrupted(exc.signum, f"interrupted ({signal.Signals(exc.signum).name}) during the episode: "
                                          f"nothing written to {out}") from None
        data = {"solver": "centralised-ipopt" if args.centralised else solver,
                "decentralised": "no (centralised)" if args.centralised else args.decentralised, "warnings": notes,
                **result.to_dict()}
        from . import plots

        # the figures first and episode.json last: each to a temporary name, then renamed into place
        writers = {"episode.png": lambda p: plots.draw_episode(data, p)}
        if args.gif:
            writers["episode.gif"] = lambda p: plots.write_gif(data, p)
        writers["episode.json"] = lambda p: p.write_text(json.dumps(data, allow_nan=False))  # strict JSON
        written = [out / "episode.json", out / "episode.png"] + ([out / "episode.gif"] if args.gif else [])
        # a SIGINT or SIGTERM while the outputs are written stops the command once they are in place
        with signals_deferred(f"the episode was written ({', '.join(str(p) for p in written)})"):
            write_outputs(out, writers, stale=() if args.gif else ("episode.gif",))
    ttg = f"{data['time_to_goal']:.0f} s" if data["time_to_goal"] is not None else "-"
    clr = f"{data['min_clearance']:.2f} m" if data["min_clearance"] is not None else "-"
    med = data["planning_time_s"]["median_per_robot"]
    print(f"{cfg.method}, {cfg.escorts} escort(s), seed {cfg.seed}: {data['outcome']} "
          f"(time to goal {ttg}, min clearance {clr}, information gained {data['information_gain']:.1f} nats, "
          f"median planning time per robot {', '.join(f'{1e3 * m:.0f} ms' for m in med)})")
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench

    for path in (args.json, args.markdown):
        if path is not None:
            check_output_file(path)
    run_bench(repeats=args.repeats, json_path=args.json, scaling=args.scaling, markdown_path=args.markdown,
              breakdown=args.breakdown, drawing=args.drawing)
    return 0


def cmd_peer(args) -> int:
    from escortopt.solvers.crocoddyl_peer import import_crocoddyl

    from .peer import compare, write_json

    if args.json is not None:
        check_output_file(args.json)
    import_crocoddyl()  # one line (a ConfigError) before any work if it is missing
    result = compare(problems=args.problems, repeats=args.repeats)
    if args.json is not None:
        write_json(result, args.json)
    return 0


def cmd_config(args) -> int:
    from escortopt.params import to_toml

    print(to_toml(load_config(args.config)))
    return 0


def cmd_export(args) -> int:
    from escortopt.export import MAX_HORIZON, describe, export_models

    cfg = load_config(args.config)
    if args.describe:
        print(describe(cfg), end="")
        return 0

    for name, most in (("horizon", MAX_HORIZON), ("objects", None), ("escorts", None)):
        value = getattr(args, name)
        if value is not None and (value < 1 or (most is not None and value > most)):
            bounds = ">= 1" if most is None else f"in [1, {most}] (planner.horizon's range)"
            print(f"error: --{name} must be an integer {bounds}, got {value}", file=sys.stderr)
            return 2
    if args.escorts is None and cfg.escorts < 1:
        raise ConfigError(f"--escorts must be an integer >= 1 (the config's escorts is {cfg.escorts}: the escort "
                          "rewards are built for B >= 1 escorts)")
    if args.objects is None and cfg.scenario.n_objects < 1:
        raise ConfigError(f"--objects must be an integer >= 1 (the config's scenario.n_objects is "
                          f"{cfg.scenario.n_objects}: the rewards are built for N >= 1 objects)")
    check_output_dir(args.out)
    written = export_models(args.out, args.horizon, args.objects, args.escorts, c_code=args.c, config=cfg)
    print(f"wrote {len(written)} files to {args.out}: " + ", ".join(p.name for p in written))
    return 0


def cmd_rerun(args) -> int:
    from .rerun import candidates, rerun

    if args.seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0, got {args.seed}")
    solvers = set(args.solver) if args.solver else None
    for store in args.stores:
        if not Path(store).is_file():
            raise ConfigError(f"store {store!r} is not a file")
        if not candidates(store, solvers):
            which = f" of solver {', '.join(sorted(solvers))}" if solvers else ""
            raise ConfigError(f"store {store!r}: no successful records{which} to re-run")
    total = same = 0
    for store in args.stores:
        rows = rerun(store, args.sample, args.seed, solvers)
        for row in rows:
            total += 1
            same += not row["differs"]
            tags = ", ".join(f"{k}={v}" for k, v in row["tags"].items())
            print(f"{'identical' if not row['differs'] else 'DIFFERS: ' + ', '.join(row['differs'])}  "
                  f"{row['study']} {row['solver']} {tags}")
            if row["target"] is None:
                print("  its compiled target was not recorded")
            elif row["target"]:
                print(f"  made on another compiled target (results agree to rounding, not bit for bit): "
                      f"{'; '.join(row['target'])}")
            if row["versions"]:
                print(f"  made with other versions than these: {'; '.join(row['versions'])}")
    print(f"{same} of {total} re-run records identical")
    return 0 if same == total else 1


def cmd_repair(args) -> int:
    """Set a damaged store's bad lines aside (:meth:`~escortopt.studies.store.ResultStore.set_aside_bad_lines`),
    holding its lock: ``--resume`` then re-runs the runs they held."""
    from .files import store_lock
    from .store import ResultStore, StoreError, stored_results

    target = Path(args.store)
    path = target if target.is_file() else stored_results(target)
    if not path.is_file():
        raise ConfigError(f"{str(target)!r}: no store there (a results.jsonl, or a study directory holding one)")
    if path.suffix == ".gz":
        raise StoreError(path, None, "is compressed (read-only): gunzip it, then repair the plain store")
    store = ResultStore(path)
    with store_lock(store):
        moved, kept = store.set_aside_bad_lines()
    if not moved:
        print(f"{path}: nothing to repair ({kept} records, every line valid)")
        return 0
    lines = ", ".join(str(n) for n, _ in moved)
    print(f"{path}: set {len(moved)} bad line{'s' if len(moved) > 1 else ''} aside "
          f"(line{'s' if len(moved) > 1 else ''} {lines}) in {store.side_path}; {kept} records kept; "
          "--resume re-runs the runs they held")
    for n, problem in moved:
        print(f"  line {n} {problem}")
    return 0


def add_study_command(sub, module) -> None:
    """A study's command: its own options (``module.add_arguments``), then the engine and
    store options every study has; it runs ``module.run(args)``."""
    p = sub.add_parser(module.NAME, help=module.HELP)
    module.add_arguments(p)
    add_engine_args(p, f"out/{module.NAME}")
    p.set_defaults(func=module.run)


def version() -> str:
    """``escortopt 0.1.0``, with the git commit when it runs from a checkout of itself."""
    from importlib import metadata

    from escortopt.provenance import git_commit

    try:
        text = f"escortopt {metadata.version('escortopt')}"
    except metadata.PackageNotFoundError:  # (not installed: run from the source tree)
        text = "escortopt (not installed)"
    commit = git_commit()
    return f"{text} (git {commit})" if commit else text


class _Version(argparse.Action):
    """``--version``: :func:`version` printed, exit status 0 (computed only when asked)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version())
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="escortopt", description=__doc__.split("\n\n")[0].replace("``", ""))
    parser.add_argument("--version", action=_Version,
                        help="print the version (and the git commit of a checkout) and exit")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run one closed-loop episode and draw it")
    run.add_argument("--method", choices=METHODS, default=None, help="escort method (default: se)")
    run.add_argument("--escorts", type=int, default=None,
                     help="number of escorts (default: 2; 0 for blind)")
    run.add_argument("--seed", type=int, default=None, help="environment and planner seed (default: 0)")
    run.add_argument("--config", default=None, help="TOML file overriding any parameter")
    run.add_argument("--out", default="out", help="output directory (default: out)")
    run.add_argument("--solver", default="cem",
                     help="solver of every robot (cem, ipopt, scp, ilqr, cem+ipopt, cem+ilqr, cma-es, icem, mppi, "
                          "predictive-sampling) or per role: pa=ipopt,ea=cem")
    run.add_argument("--decentralised", choices=("in-process", "processes"), default="in-process",
                     help="run every robot's planner in this process (default) or in a process of its own")
    run.add_argument("--centralised", action="store_true",
                     help="plan every robot together in one IPOPT problem (escortopt.solvers.joint), "
                          "not one planner per robot")
    run.add_argument("--gif", action="store_true", help="also write an animation episode.gif")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)

    bench = sub.add_parser("bench", help="time the planner hot path")
    bench.add_argument("--repeats", type=int, default=15, help="timed repeats per figure (default: 15)")
    bench.add_argument("--json", default=None, help="also write the figures to this JSON file")
    bench.add_argument("--markdown", default=None, help="also write them as markdown tables (the README's)")
    bench.add_argument("--breakdown", action="store_true", help="also time each hot-path entry point of the step")
    bench.add_argument("--scaling", action="store_true",
                       help="also time the step against objects, escorts, horizon and samples")
    bench.add_argument("--drawing", action="store_true",
                       help="also time escortopt run's figure of an episode with 2,000 objects on a 1,000 m map, "
                            "against the episode's planning time")
    bench.set_defaults(func=cmd_bench)

    peer = sub.add_parser("peer", help="iLQR beside crocoddyl's box-FDDP and IPOPT on the same PA problems "
                                       "(needs the optional crocoddyl: docs/solvers.md)")
    peer.add_argument("--problems", type=int, default=5, help="PA problems: environments 0 .. N-1 (default: 5)")
    peer.add_argument("--repeats", type=int, default=5, help="timed interleaved repeats per solve (default: 5)")
    peer.add_argument("--json", default=None, help="also write the rows and summary to this JSON file")
    peer.set_defaults(func=cmd_peer)

    add_study_command(sub, importlib.import_module(f"{__package__}.calibrate"))  # also 'study calibrate'
    modules = [importlib.import_module(f"{__package__}.{name}") for name in STUDIES]
    study = sub.add_parser("study", help=f"run a sweep-backed study ({', '.join(m.NAME for m in modules)})")
    studies = study.add_subparsers(dest="study", required=True)
    for module in modules:
        add_study_command(studies, module)

    exp = sub.add_parser("export", help="write the symbolic models as CasADi files (and, with --c, C code)")
    exp.add_argument("--out", default="out/export", help="output directory (default: out/export)")
    exp.add_argument("--config", default=None,
                     help="TOML file whose values the manifest gives as the inputs' defaults (default: the defaults)")
    exp.add_argument("--horizon", type=int, default=None, help="horizon T (default: the config's planner.horizon, 20)")
    exp.add_argument("--objects", type=int, default=None,
                     help="number of objects N (default: the config's scenario.n_objects, 20)")
    exp.add_argument("--escorts", type=int, default=None, help="number of escorts B (default: the config's escorts, 2)")
    c_code = exp.add_mutually_exclusive_group()
    c_code.add_argument("--c", action="store_true",
                        help="also write the generated C code (escortopt_models.c / .h): 9 MB at the default sizes, "
                             "840 MB and over a minute to compile; the .casadi files and manifest.json are 34 MB")
    c_code.add_argument("--no-c", action="store_true", help="no C code (the default)")
    exp.add_argument("--describe", action="store_true",
                     help="print every exported function's inputs and outputs with shapes, units, bounds, config "
                          "fields and defaults (Markdown, the manifest's table) and exit")
    exp.set_defaults(func=cmd_export)

    rr = sub.add_parser("rerun", help="re-run a sample of stored runs and check the results are identical")
    rr.add_argument("stores", nargs="+", help="result stores (results.jsonl or .jsonl.gz)")
    rr.add_argument("--sample", type=int, default=10, help="records re-run per store (default: 10)")
    rr.add_argument("--seed", type=int, default=0, help="seed of the sample (default: 0)")
    rr.add_argument("--solver", action="append", default=None,
                    help="only records of this solver spec (repeatable; e.g. centralised-ipopt, pa=ipopt,ea=cem)")
    rr.set_defaults(func=cmd_rerun)

    rp = sub.add_parser("repair", help="set a damaged store's bad lines aside in <store>.bad (then --resume)")
    rp.add_argument("store", help="a result store (results.jsonl) or a study directory holding one")
    rp.set_defaults(func=cmd_repair)

    conf = sub.add_parser("config", help="print every parameter as a commented TOML file")
    conf.add_argument("--config", default=None, help="start from this TOML file instead of the defaults")
    conf.set_defaults(func=cmd_config)
    return parser


MAX_ENVS = 10_000
"""Most environments (``--envs`` per cell, ``--seeds``, ``--leftover``, ``--mppi-weights``) or open-loop
``--problems`` a command takes: 100 times the paper's full study (100 per cell).  A run spec
costs about 6 KB and 1 ms to build, so Fig. 3's 10 cells at 10,000 are 100,000 runs
(0.6 GB, 90 s before the first); 100,000,000 would fill the memory before any run."""

MAX_WORKERS = 256
"""Most local worker processes on any machine (each about 200 MB: docs/speed.md)."""


def max_workers() -> int:
    """The ``--workers`` bound: 4 x this machine's CPUs (the runs are CPU-bound: more
    processes than that add memory, not speed), at most :data:`MAX_WORKERS`."""
    return min(4 * (os.cpu_count() or 1), MAX_WORKERS)


def _out_of_range(args) -> str | None:
    """The first integer option of ``args`` outside its range, as an error line; None if all are in range."""
    cpus = os.cpu_count() or 1
    ranges: dict[str, tuple[int, int | None, str]] = {
        "repeats": (1, None, ""), "sample": (1, None, ""),
        "envs": (1, MAX_ENVS, ""), "seeds": (1, MAX_ENVS, ""), "problems": (1, MAX_ENVS, ""),
        "leftover": (0, MAX_ENVS, ""), "mppi_weights": (0, MAX_ENVS, ""),
        "workers": (1, max_workers(), f" (4 x this machine's {cpus} CPUs, at most {MAX_WORKERS})"),
    }
    seeds = getattr(args, "seeds", None)
    if seeds is not None and 1 <= seeds <= MAX_ENVS:  # calibrate's seeds are base_seed .. base_seed + seeds - 1
        ranges["base_seed"] = (0, MAX_SEED - (seeds - 1), f" with --seeds {seeds}" if seeds > 1 else "")
    else:
        ranges["base_seed"] = (0, MAX_SEED, "")
    for name, (lo, hi, why) in ranges.items():
        value = getattr(args, name, None)
        if value is not None and not (lo <= value and (hi is None or value <= hi)):
            bounds = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            return f"--{name.replace('_', '-')} must be an integer {bounds}{why}, got {value}"
    return None


def _name_max(path: Path) -> int:
    """The longest file name (bytes) the file system of ``path`` (its nearest existing ancestor) takes."""
    for where in (path, *path.parents):
        try:
            if where.exists():
                return os.pathconf(where, "PC_NAME_MAX")
        except (OSError, ValueError):  # (a name too long for it, say): its parent then
            continue
    return 255


def _bad_option(args) -> str | None:
    """The first option of ``args`` that cannot be used as given (``--resume`` with
    ``--fresh``; an ``--out`` that is empty or has a component longer than its file system
    takes), as an error line; None if there is none."""
    if getattr(args, "resume", False) and getattr(args, "fresh", False):
        return "--resume and --fresh cannot be given together: --resume continues the store, --fresh discards it"
    out = getattr(args, "out", None)
    if out is None:
        return None
    if str(out) == "":
        return "--out must name a directory, got ''"
    path = Path(out).absolute()
    limit = _name_max(path)
    longest = max((len(os.fsencode(part)) for part in path.parts), default=0)
    if longest > limit:
        return (f"--out must have no path component over {limit} bytes (the file system's longest name), "
                f"got one of {longest}")
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    bad = _out_of_range(args) or _bad_option(args)
    if bad is not None:
        print(f"error: {bad}", file=sys.stderr)
        return 2
    from escortopt import codegen

    from .sweep import Interrupted, interrupts_raise

    try:
        codegen.mode()  # a bad ESCORTOPT_CODEGEN is refused here, before any work
        with interrupts_raise():  # SIGINT or SIGTERM outside a sweep: Interrupted too
            return args.func(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:  # stopped by SIGINT or SIGTERM: what it kept, in one line
        print(exc, file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted (SIGINT)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The Dec-CEM bench step of two builds, timed in turn: a development tool that tells whether
a change made the step faster or slower.  Run from the repository's root as::

    python tools/bench_builds.py DIR [--rounds R] [--steps S]
    python tools/bench_builds.py DIR --stepwise [--pairs N]

with DIR another checkout of escortopt (e.g. a git worktree of an earlier commit).  Both
builds run in processes of their own (their own imports and numba caches); the first form
runs one process per build and round (:func:`compare_builds`), the second keeps one
worker per build and asks the two in turn for one step each (:func:`compare_builds_stepwise`).
A DIR that is not a checkout is one line ``error: ...`` and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

from escortopt.params import ConfigError
from escortopt.studies.bench import ratio_spread

HERE = str(Path(__file__).resolve().parents[1])
"""This checkout: the repository holding this file."""


def checkout(path: str) -> str:
    """``path`` resolved, if it is a checkout of escortopt (a directory holding escortopt/)."""
    resolved = Path(path).resolve()
    if not (resolved / "escortopt" / "__init__.py").is_file():
        raise ConfigError(f"{str(resolved)!r} is not a checkout of escortopt (a directory holding escortopt/)")
    return str(resolved)


CHECKOUT_IMPORTS = (
    "import os, tomllib\n"
    "import escortopt\n"
    "if 'package-dir' in tomllib.load(open('pyproject.toml', 'rb'))['tool'].get('setuptools', dict()):\n"
    "    escortopt.__path__.append(os.getcwd())  # this checkout's solvers/ and studies/, as escortopt's\n"
    "    from escortopt.studies.bench import bench_context\n"
    "    from escortopt.solvers import DecentralisedTeam\n"
    "else:  # a checkout from before they were installed under the escortopt name\n"
    "    from studies.bench import bench_context\n"
    "    from solvers import DecentralisedTeam\n")
"""The bench context and the team planner, imported from the checkout the process runs in
(its working directory, also its PYTHONPATH): the installed escortopt.solvers and
escortopt.studies would be another checkout's."""


STEP_CODE = (CHECKOUT_IMPORTS + "import statistics, time, numpy as np\n"
             "c = bench_context()\n"
             "p = DecentralisedTeam('cem')\n"
             "p.reset(c.team, c.config, np.random.SeedSequence(0))\n"
             "for _ in range(2):\n    p.plan(c)\n"
             "t = []\n"
             "for _ in range({steps}):\n"
             "    t0 = time.perf_counter()\n    p.plan(c)\n    t.append(time.perf_counter() - t0)\n"
             "print(statistics.median(t))\n")
"""What one round of :func:`compare_builds` runs in each checkout: the bench's Dec-CEM step."""


def compare_builds(other: str, rounds: int = 6, steps: int = 8) -> dict[str, Any]:
    """The Dec-CEM bench step of another checkout of escortopt (``other``, e.g. a git worktree
    of an earlier commit) and of this one, interleaved: each round runs one process per build
    (its own imports and numba caches) that times ``steps`` steps after 2 warm-ups and
    reports their median.  Returns both builds' per-round medians (ms) and the median and
    quartiles of the per-round ratio this / other."""
    other = checkout(other)
    out: dict[str, list[float]] = {"other": [], "this": []}
    for _ in range(rounds):
        for name, path in (("other", other), ("this", HERE)):
            env = {**os.environ, "PYTHONPATH": path, "OPENBLAS_NUM_THREADS": "1"}
            res = subprocess.run([sys.executable, "-c", STEP_CODE.format(steps=steps)], cwd=path, env=env,
                                 capture_output=True, text=True, check=True)
            out[name].append(1e3 * float(res.stdout.strip().splitlines()[-1]))
    ratio, q1, q3 = ratio_spread(out["this"], out["other"])
    return {"other": other, "other_ms": out["other"], "this_ms": out["this"], "ratio": ratio, "ratio_q1": q1,
            "ratio_q3": q3}


STEP_WORKER = (CHECKOUT_IMPORTS + "import sys, time, numpy as np\n"
               "c = bench_context()\n"
               "p = DecentralisedTeam('cem')\n"
               "p.reset(c.team, c.config, np.random.SeedSequence(0))\n"
               "for _ in range(3):\n    p.plan(c)\n"
               "print('ready', flush=True)\n"
               "for _ in sys.stdin:\n"
               "    t0 = time.perf_counter()\n    p.plan(c)\n    print(time.perf_counter() - t0, flush=True)\n")
"""One worker of :func:`compare_builds_stepwise`: the bench's Dec-CEM step, one timed step per line read."""


def compare_builds_stepwise(other: str, pairs: int = 60) -> dict[str, Any]:
    """:func:`compare_builds` step by step: one long-lived worker process per build (its own
    imports and numba caches, warmed up by 3 steps) and the two asked in turn for one timed
    step each (other, this, this, other, ...), so that the machine's load, which moves on
    the scale of a process's second or two, falls on both steps of a pair alike.  Returns
    both builds' step times (ms) and the median and quartiles of the per-pair ratio
    this / other."""
    other = checkout(other)
    workers = {}
    for name, path in (("other", other), ("this", HERE)):
        env = {**os.environ, "PYTHONPATH": path, "OPENBLAS_NUM_THREADS": "1"}
        w = subprocess.Popen([sys.executable, "-c", STEP_WORKER], cwd=path, env=env, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        assert w.stdin is not None and w.stdout is not None
        if w.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the step worker of {path} did not start")
        workers[name] = w
    out: dict[str, list[float]] = {"other": [], "this": []}
    try:
        for i in range(pairs):
            for name in (("other", "this") if i % 2 == 0 else ("this", "other")):
                w = workers[name]
                w.stdin.write("step\n")  # type: ignore[union-attr]
                w.stdin.flush()  # type: ignore[union-attr]
                out[name].append(1e3 * float(w.stdout.readline()))  # type: ignore[union-attr]
    finally:
        for w in workers.values():
            w.stdin.close()  # type: ignore[union-attr]
            w.wait()
    ratio, q1, q3 = ratio_spread(out["this"], out["other"])
    return {"other": other, "other_ms": out["other"], "this_ms": out["this"], "ratio": ratio, "ratio_q1": q1,
            "ratio_q3": q3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="time the Dec-CEM bench step of another checkout and of this one, "
                                                 "in turn")
    parser.add_argument("other", metavar="DIR", help="another checkout of escortopt (e.g. a git worktree)")
    parser.add_argument("--rounds", type=int, default=15, help="rounds, one process per build each (default: 15)")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per process (default: 8)")
    parser.add_argument("--stepwise", action="store_true",
                        help="instead: one worker per build, asked in turn for one timed step each")
    parser.add_argument("--pairs", type=int, default=60, help="pairs of steps with --stepwise (default: 60)")
    args = parser.parse_args(argv)
    try:
        for name in ("rounds", "steps", "pairs"):
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name} must be an integer >= 1, got {getattr(args, name)}")
        if args.stepwise:
            r = compare_builds_stepwise(args.other, pairs=args.pairs)
            what = f"{len(r['this_ms'])} pairs of steps in turn"
        else:
            r = compare_builds(args.other, rounds=args.rounds, steps=args.steps)
            what = f"{len(r['this_ms'])} rounds interleaved"
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"Dec-CEM bench step, {what}: {r['other']} median {statistics.median(r['other_ms']):.1f} ms, "
          f"this checkout {statistics.median(r['this_ms']):.1f} ms; this / other "
          f"{'per pair' if args.stepwise else 'per round'} {r['ratio']:.3f} "
          f"(quartiles {r['ratio_q1']:.3f}-{r['ratio_q3']:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``escortopt calibrate``: do the defaults make the paper's setting meaningful?

On environments (seeds) ``0..seeds-1``: a PA with no objects, a PA that knows the true
objects (prior variance 1e-6: the oracle), the blind PA, and MI-UCB / SI / SE with the
default 2 escorts; the outcome counts per case are the calibration table of docs/model.md.

A study like the others: each case is a :class:`~escortopt.studies.sweep.Study` (its scenario
overrides as grid axes), run by the sweep runner into the store under ``--out``, so it
resumes (``--resume``), runs on ``--workers`` processes or a Dask cluster.  Its
environments are the plain seeds ``base_seed + e`` (``plain_seeds``), the seeds
``escortopt run --seed`` takes, so any row can be replayed as one episode.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
from typing import Any

from escortopt.params import Config, load_config

from .runner import Outputs, Plan, study_command
from .sweep import RunSpec, Study
from .tables import markdown_table, seconds

NAME = "calibrate"
HELP = "outcome per method over seeds (the calibration table of docs/model.md)"
CASES: tuple[tuple[str, str, int, dict[str, Any]], ...] = (  # label, method, escorts, overrides (grid axes)
    ("no objects", "blind", 0, {"scenario.n_objects": 0}),
    ("known objects (oracle)", "blind", 0, {"scenario.prior_variance": 1e-6}),
    ("blind", "blind", 0, {}),
    ("mi-ucb, 2 escorts", "mi-ucb", 2, {}),
    ("si, 2 escorts", "si", 2, {}),
    ("se, 2 escorts", "se", 2, {}),
)
OUTCOMES = ("reached", "collided", "timeout")


def add_arguments(p) -> None:
    p.add_argument("--seeds", type=int, default=10,
                   help="environments (seeds) 0..N-1, or from --base-seed on (default: 10)")


def runs(base: Config | None = None, seeds: int = 10, base_seed: int = 0) -> list[RunSpec]:
    """Every case on seeds ``base_seed .. base_seed + seeds - 1``, tagged with its case.

    Two cases that are the same run (a config without objects makes 'blind' the 'no
    objects' run) give two specs of one key: the run is made once and counted in both."""
    specs = []
    for label, method, escorts, overrides in CASES:
        study = Study(name=NAME, base=base or Config(), envs=seeds, base_seed=base_seed, plain_seeds=True,
                      axes={"method": [method], "escorts": [escorts], **{k: [v] for k, v in overrides.items()}})
        specs += [dataclasses.replace(s, tags={"case": label, **s.tags}) for s in study.runs()]
    return specs


def summarise(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per case: the outcome counts of its successful runs, the median time to
    goal of those that reached it, and the number of runs that failed (errors)."""
    rows = []
    for label, *_ in CASES:
        mine = [r for r in records if r["tags"].get("case") == label]
        ok = [r for r in mine if r.get("status") == "ok"]
        ttg = [r["time_to_goal"] for r in ok if r["time_to_goal"] is not None]
        rows.append({"case": label, "episodes": len(ok), **{o: sum(r["outcome"] == o for r in ok) for o in OUTCOMES},
                     "median_time_to_goal_s": statistics.median(ttg) if ttg else None,
                     "errors": len(mine) - len(ok)})
    return rows


def format_tables(rows: list[dict[str, Any]], seeds: range, command: str) -> str:
    """The README's calibration table, headed by the seeds and the command that made it."""
    lines = [f"Outcomes over environments (seeds) {seeds[0]}..{seeds[-1]}; `{command}`:", ""]
    lines += markdown_table(
        ["case", "reached", "collided", "timeout", "median time to goal"],
        [[r["case"], *(f"{r[o]}/{r['episodes']}" for o in OUTCOMES), seconds(r["median_time_to_goal_s"])]
         for r in rows])
    failed = [f"{r['case']}: {r['errors']}" for r in rows if r["errors"]]
    if failed:
        lines += ["", f"Runs that failed (not counted above; their errors are in the store): {', '.join(failed)}"]
    return "\n".join(lines)


def command(args) -> str:
    """The command line that reproduces the table (as the README quotes it)."""
    return (f"escortopt calibrate --seeds {args.seeds}" + (f" --base-seed {args.base_seed}" if args.base_seed else "")
            + (f" --config {args.config}" if args.config else ""))


def plan(args) -> Plan:
    """The sweep of ``escortopt calibrate``: every case on ``--seeds`` seeds."""
    base = load_config(args.config)
    return Plan(lambda: runs(base, args.seeds, args.base_seed))


def records_of(specs: list[RunSpec], by_key: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Every spec's record with the spec's tags: two cases of one run are each their own case."""
    return [{**by_key[s.key], "tags": s.tags} for s in specs if s.key in by_key]


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The table, printed and written (``calibration.md``, ``calibration.json``) next to the store."""
    rows = summarise(records)
    text = format_tables(rows, range(args.base_seed, args.base_seed + args.seeds), command(args))
    return Outputs(texts={"calibration.md": text + "\n",
                          "calibration.json": json.dumps({"seeds": args.seeds, "base_seed": args.base_seed,
                                                          "rows": rows}, indent=2)},
                   printed=[text])


run = study_command(__name__)

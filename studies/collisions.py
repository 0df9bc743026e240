"""``escortopt study collisions``: what the PA hit in a stored study, and whether any escort
ever looked at it.

For every collision in a store (by default the stored Fig. 3 study), the run is repeated
from its own configuration and solver with its episode kept.  The repeat must give every
stored outcome field bit for bit (checked with :func:`escortopt.studies.rerun.compare`: outcome,
time to goal, clearance, information gain, steps...; a store that kept no episodes has no
trajectories to compare); a repeat that differs is counted and left out.  From the episode's measurement record
(``object_measurements``: every object's measurements at every step, taken from the
sensor's output, not inferred from the belief's variance) each collision gets:

- the object hit: the true object nearest the PA's last step;
- whether any escort ever measured it, and how often;
- how far its prior mean lay from the truth, how far its belief mean lay when the PA hit
  it, and the belief's standard deviation then.

One table row per method and team size.  It tells whether detection-aware escorts
(``escortopt study search``) target the real cause: an object that was never measured because its prior
mean was far from where it is.
"""

from __future__ import annotations

import math
import os
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from escortopt import Config, Team
from escortopt.motion import moving_clearance
from escortopt.params import ConfigError
from escortopt.simulation import step_path

from .keys import run_key
from .rerun import compare, solver_spec
from .runner import Outputs, Plan, study_command
from .store import ResultStore, stored_results
from .sweep import RunSpec
from .tables import markdown_table

NAME = "collisions"
HELP = "every collision of a stored study: the object hit, whether it was ever measured, how wrong its belief was"
DEFAULT_STORE = Path("paper_figs/results/fig3")


def add_arguments(p) -> None:
    p.add_argument("--of", type=Path, default=DEFAULT_STORE,
                   help=f"the study directory or store whose collisions to analyse (default: {DEFAULT_STORE})")
    p.add_argument("--where", action="append", default=[], metavar="TAG=VALUE",
                   help="only the stored runs with this tag value (repeatable; e.g. --where variant=both "
                        "--where escorts=1 for the search study); a record field if no such tag, and TAG= for "
                        "the runs without either")


def where(records: list[dict[str, Any]], conditions: list[str]) -> list[dict[str, Any]]:
    """The records whose tags match every ``TAG=VALUE`` (values compared as text); a name
    that is not a tag of a record is looked up among its fields (``solver=cem``), and an
    empty value matches the records with neither (``team=``: the search study's Dec-CEM
    runs, whose team is their default)."""
    wanted = []
    for c in conditions:
        if "=" not in c:
            raise ConfigError(f"--where must be TAG=VALUE, got {c!r}")
        wanted.append(tuple(c.split("=", 1)))
    def value(r, k):
        v = r.get("tags", {}).get(k, r.get(k))
        return "" if v is None else str(v)

    return [r for r in records if all(value(r, k) == v for k, v in wanted)]


def runs(records: list[dict[str, Any]]) -> list[RunSpec]:
    """The collided runs of a store again, with their episodes kept (tags gain ``of``, the
    stored key)."""
    specs = []
    for r in records:
        if r.get("status") == "ok" and r.get("collided"):
            config = Config.from_dict(r["config"]).to_dict()  # as this version writes it (see current_key)
            specs.append(RunSpec(run_key(config, r["solver"], True), NAME, {**r["tags"], "of": r["key"]}, config,
                                 r["solver"], True))
    return specs


def collided_pa(record: dict[str, Any], team: Team) -> int:
    """The robot index of the PA that collided in a kept episode (the first PA if the
    record does not say)."""
    outcomes = record["episode"].get("pa_outcomes") or []
    return team.principals[outcomes.index("collided") if "collided" in outcomes else 0]


def hit_object(record: dict[str, Any]) -> int:
    """The index of the true object nearest the collided PA over its last step of a kept
    episode, as the episode's own collision check measures it: against the objects where
    they stand, or in a moving world against each object's segment over that step (from
    ``true_positions`` at its start to ``final_true_positions``)."""
    cfg = Config.from_dict(record["config"])
    team = Team.from_config(cfg)
    pa = collided_pa(record, team)
    rec = record["episode"]["record"]
    last = len(rec["time"]) - 1
    model = team.models[pa]
    state, u = np.asarray(rec["states"][last][pa], float), np.asarray(rec["controls"][last][pa], float)
    if rec.get("true_positions"):
        d = moving_clearance(step_path(model, state, u), np.asarray(rec["true_positions"][last], float),
                             np.asarray(rec["final_true_positions"], float), cfg.dynamics.dt,
                             cfg.task.collision_radius)
    else:
        d = model.clearance(state, u, cfg.dynamics.dt, np.asarray(rec["true_objects"], float))
    return int(np.argmin(d))


def _truth(rec: dict[str, Any], step: int) -> np.ndarray:
    """Where the true objects stood at the start of ``step`` (N, 2): their fixed positions,
    or in a moving world that step's ``true_positions``."""
    return np.asarray(rec["true_positions"][step] if rec.get("true_positions") else rec["true_objects"], float)


def object_facts(record: dict[str, Any], hit: int) -> dict[str, Any]:
    """What a kept episode says of object ``hit``: whether it was ever measured (from the
    measurement record) and how often, and how far its prior and final belief means lay
    from the truth at those times (the first and the last step's start: in a moving world
    where the object then was), with the final belief's std."""
    rec = record["episode"]["record"]
    counts = np.asarray(rec["object_measurements"], int)[:, hit]
    last = len(rec["belief_mean"]) - 1
    return {"measured": bool(counts.sum() > 0), "measurements": int(counts.sum()),
            "prior_error_m": float(np.linalg.norm(np.asarray(rec["belief_mean"][0][hit]) - _truth(rec, 0)[hit])),
            "belief_error_m": float(np.linalg.norm(np.asarray(rec["belief_mean"][last][hit])
                                                   - _truth(rec, last)[hit])),
            "belief_std_m": math.sqrt(rec["belief_var"][last][hit])}


def facts(record: dict[str, Any]) -> dict[str, Any]:
    """One collision: the object hit, its measurements, its prior and final belief errors."""
    hit = hit_object(record)
    cell = {k: record["tags"][k] for k in ("variant", "estimator") if k in record["tags"]}
    return {**{k: record["tags"][k] for k in ("method", "escorts", "env")}, "solver": solver_spec(record["solver"]),
            **cell, "object": hit, **object_facts(record, hit)}


def _median(xs) -> float | None:
    xs = list(xs)
    return statistics.median(xs) if xs else None


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per method, team size and solver: collisions, never-measured ones, median errors.
    (A store with other sweep axes would pool them; the solver is kept apart.)"""
    out = []

    def group(r):
        return r["method"], r["escorts"], r["solver"], r.get("variant", ""), r.get("estimator", "")

    for key in sorted({group(r) for r in rows}, key=lambda k: (k[0] != "blind", k)):
        method, escorts, solver, variant, estimator = key
        mine = [r for r in rows if group(r) == key]
        never = [r for r in mine if not r["measured"]]
        cell = {"variant": variant, "estimator": estimator} if variant else {}
        out.append({"method": method, "escorts": escorts, "solver": solver, **cell, "collisions": len(mine),
                    "never_measured": len(never),
                    "median_prior_error_never_m": _median(r["prior_error_m"] for r in never),
                    "median_prior_error_measured_m": _median(r["prior_error_m"] for r in mine if r["measured"]),
                    "median_belief_error_at_hit_m": _median(r["belief_error_m"] for r in mine),
                    "median_belief_std_at_hit_m": _median(r["belief_std_m"] for r in mine)})
    return out


def escort_totals(rows: list[dict[str, Any]], prior_variance: float) -> str:
    """One sentence over the collisions of teams with escorts: how many hit a never-measured
    object, and how far those objects' prior means lay from the truth, beside the prior's
    own median error (the Rayleigh median s sqrt(2 ln 2) of an isotropic Gaussian)."""
    mine = [r for r in rows if r["escorts"] > 0]
    never = [r["prior_error_m"] for r in mine if not r["measured"]]
    typical = math.sqrt(prior_variance) * math.sqrt(2 * math.log(2))
    median = f"{statistics.median(never):.1f} m" if never else "-"
    return (f"With escorts: {len(never)} of {len(mine)} collisions hit an object never measured; its prior mean lay "
            f"{median} from the truth (median), against {typical:.1f} m for a typical object (the prior's median).")


def format_tables(summary: list[dict[str, Any]]) -> str:
    def m(x):
        return "-" if x is None else f"{x:.1f}"

    several = len({r["solver"] for r in summary}) > 1  # a solver column only when it tells them apart
    cells = any("variant" in r for r in summary)  # the search study's variants
    return "\n".join(markdown_table(
        ["method", "escorts", *(["solver"] if several else []), *(["variant", "estimator"] if cells else []),
         "collisions", "hit object never measured",
         "its prior error (median)", "prior error when measured (median)", "belief error at the hit (median)",
         "belief std at the hit (median)"],
        [[r["method"], r["escorts"], *([r["solver"]] if several else []),
          *([r.get("variant", ""), r.get("estimator", "")] if cells else []), r["collisions"], r["never_measured"],
          m(r["median_prior_error_never_m"]), m(r["median_prior_error_measured_m"]),
          m(r["median_belief_error_at_hit_m"]), m(r["median_belief_std_at_hit_m"])] for r in summary]))


def plan(args) -> Plan:
    """The collided runs of ``--of`` again (:func:`runs`), the stored records kept by key.  The
    study directory ``--out`` must not be the one ``--of`` reads (its store and tables would
    be this study's)."""
    read_from = args.of if args.of.is_dir() else args.of.parent
    if os.path.realpath(args.out) == os.path.realpath(read_from):
        raise ConfigError(f"--out {args.out} is the directory of --of {args.of}: this study writes its own store "
                          "and tables there; give another --out")
    source = args.of if args.of.is_file() else stored_results(args.of)
    if not source.is_file():
        raise ConfigError(f"--of {args.of}: no store there (results.jsonl or results.jsonl.gz)")
    stored = where(list(ResultStore(source).latest().values()), args.where)
    if not any(r.get("status") == "ok" and r.get("collided") for r in stored):
        raise ConfigError(f"--of {args.of}: no collisions in {source}")
    return Plan(lambda: runs(stored), {r["key"]: r for r in stored})


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The repeats that gave every stored outcome field, tabulated; exit status 1 if any did not."""
    by_key = plan.context
    same = [r for r in records if r.get("status") == "ok" and r["tags"]["of"] in by_key
            and not compare(by_key[r["tags"]["of"]], r)]
    rows = [facts(r) for r in sorted(same, key=lambda r: (r["tags"]["method"], r["tags"]["escorts"], r["tags"]["env"]))]
    summary = summarise(rows)
    printed = [format_tables(summary)]
    if rows:
        printed.append(escort_totals(rows, Config.from_dict(same[0]["config"]).scenario.prior_variance))
    printed.append(f"{len(same)} of {len(records)} repeated collisions gave every stored outcome field bit for bit"
                   + ("" if len(same) == len(records) else " (the others are left out)"))
    return Outputs(csvs={"collisions.csv": rows, "summary.csv": summary}, printed=printed,
                   status=0 if len(same) == len(records) else 1)


run = study_command(__name__)

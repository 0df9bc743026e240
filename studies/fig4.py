"""Fig. 4: snapshots of one environment, every method (blind, MI-UCB, SE, SI) with 2 escorts.

The runs are environment ``env`` of the Fig. 3 study (the same seeds), with their whole
episodes kept in the store; the figure is a 4 x 4 grid of the methods at t = 10, 20,
30 and 40 s, drawn from the stored episodes alone.
"""

from __future__ import annotations

import json
from typing import Any

from escortopt.params import Config, ConfigError, load_config

from .runner import Outputs, Plan, study_command
from .sweep import RunSpec, Study

NAME = "fig4"
HELP = "4 x 4 snapshot grid, every method on one environment (paper Fig. 4)"
METHODS = ("blind", "mi-ucb", "se", "si")  # the paper's row order
TIMES = (10.0, 20.0, 30.0, 40.0)


def add_arguments(p) -> None:
    p.add_argument("--env", "--seed", dest="env", type=int, default=0,
                   help="environment index, as in fig3 (default: 0)")


def runs(base: Config | None = None, env: int = 0, base_seed: int = 0) -> list[RunSpec]:
    """Every method on environment ``env`` of the Fig. 3 study, its episode kept."""
    if env < 0:
        raise ConfigError(f"env must be an integer >= 0, got {env}")
    study = Study(name=NAME, base=base or Config(), axes={"method": list(METHODS), "escorts": [2]}, envs=env + 1,
                  base_seed=base_seed, keep_episode=True)
    return [s for s in study.runs() if s.tags["env"] == env]


def episodes(records) -> dict[str, dict[str, Any]]:
    """method -> stored episode dict, in the paper's row order."""
    by_method = {r["tags"]["method"]: r["episode"] for r in records if r.get("status") == "ok" and "episode" in r}
    return {m: by_method[m] for m in METHODS if m in by_method}


def summarise(records) -> list[dict[str, Any]]:
    """One row per method (the paper's order): its outcome and time to goal."""
    return [{"method": m, "outcome": ep["outcome"], "time_to_goal": ep["time_to_goal"],
             "min_clearance": ep["min_clearance"]} for m, ep in episodes(records).items()]


def format_tables(rows) -> str:
    """One line per method: ``    se: reached, 43 s``."""
    return "\n".join(f"{r['method']:>7}: {r['outcome']}"
                     + (f", {r['time_to_goal']:.0f} s" if r["time_to_goal"] is not None else "") for r in rows)


def plan(args) -> Plan:
    """The runs of ``escortopt study fig4``: every method on environment ``--env``."""
    return Plan(runs(load_config(args.config), args.env, args.base_seed))


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The episodes as JSON files, one line per method and the figure."""
    from .plots import draw_snapshot_grid

    eps = episodes(records)
    return Outputs(texts={f"episodes/{m}.json": json.dumps(ep) for m, ep in eps.items()},
                   figure=lambda path: draw_snapshot_grid(eps, list(TIMES), path),
                   printed=[format_tables(summarise(records))], wrote=["episodes/*.json"])


run = study_command(__name__)

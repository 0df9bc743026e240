"""The samplers study's Dec-CEM and fast-team SE episodes re-run one after the other, and
their planning times compared: a development tool that re-measures the study's planning
time ratio on a machine of one's own.  Run from the repository's root as::

    python tools/team_episodes.py [--envs N] [--store FILE]

It re-runs the first N environments (default 10) with 1-3 escorts from the store (default:
the committed samplers store), checks each re-run against its record, and prints per team
size both planning times per robot-step, their ratio and the per-environment ratio with
its quartiles.  A missing store, or one of another study, is one line ``error: ...`` and
exit status 2.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

from escortopt.params import ConfigError
from escortopt.studies.bench import ratio_spread
from escortopt.studies.files import check_store
from escortopt.studies.rerun import compare
from escortopt.studies.samplers import FAST_CELLS, REFERENCE
from escortopt.studies.store import ResultStore
from escortopt.studies.sweep import run_one

STORE = "paper_figs/results/samplers/results.jsonl.gz"
"""The samplers study's committed store (relative to the repository's root)."""


def team_episodes(store: str, envs: int = 10, cell: str | None = None, method: str = "se",
                  escorts=(1, 2, 3)) -> list[dict[str, Any]]:
    """The samplers study's planning times re-measured on its own episodes: the stored
    records of Dec-CEM and of ``cell`` (default: the study's first fast cell) for ``method``
    on the first ``envs`` environments with each team size, re-run one after the other
    (Dec-CEM, the cell, Dec-CEM, ...) in this process.  Each re-run is compared with
    its record (:func:`escortopt.studies.rerun.compare`: identical means the stored outcomes, and the
    study's McNemar tests, still hold).  Per team size: the planning time per robot-step of
    both (the median over the episodes of each episode's median, as the study reports it),
    their ratio, and the median and quartiles of the per-environment ratio."""
    cell = cell or FAST_CELLS[0]
    records = [r for r in ResultStore(store).latest().values() if r.get("status") == "ok"]
    by: dict[tuple[str, int, int], dict] = {}
    for r in records:
        t = r["tags"]
        if t.get("method") == method and t.get("cell") in (REFERENCE, cell):
            by[(t["cell"], t["escorts"], t["env"])] = r
    rows = []
    for b in escorts:
        common = sorted(e for (c, n, e) in by if c == REFERENCE and n == b and (cell, b, e) in by)[:envs]
        if not common:
            raise ConfigError(f"the store {store!r} has no {REFERENCE} and {cell} records of {method} with {b} escorts")
        times: dict[str, list[float]] = {REFERENCE: [], cell: []}
        identical = 0
        for e in common:
            for c in (REFERENCE, cell):
                r = by[(c, b, e)]
                spec = {"key": r["key"], "study": r["study"], "tags": r["tags"], "solver": r["solver"],
                        "config": r["config"], "keep_episode": False}
                new = run_one(spec)
                identical += not compare(r, new)
                times[c].append(new["plan_time_median_s"])
        ref_ms, cell_ms = (1e3 * statistics.median(times[c]) for c in (REFERENCE, cell))
        med, q1, q3 = ratio_spread(times[cell], times[REFERENCE])
        rows.append({"escorts": b, "envs": len(common), "cell": cell, "reference_ms": ref_ms, "cell_ms": cell_ms,
                     "ratio_of_medians": cell_ms / ref_ms, "ratio_per_env": med, "ratio_q1": q1, "ratio_q3": q3,
                     "identical": identical, "reruns": 2 * len(common)})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="re-run the samplers study's Dec-CEM and fast-team SE episodes on "
                                                 "its first N environments with 1-3 escorts, one after the other, "
                                                 "and print their planning times (per robot-step) and ratio; each "
                                                 "re-run checked against its record")
    parser.add_argument("--envs", type=int, default=10, help="environments per team size (default: 10)")
    parser.add_argument("--store", default=STORE, help=f"the samplers study's store (default: {STORE})")
    args = parser.parse_args(argv)
    try:
        if args.envs < 1:
            raise ConfigError(f"--envs must be an integer >= 1, got {args.envs}")
        if not Path(args.store).is_file():
            raise ConfigError(f"--store {args.store!r} is not a file")
        check_store(ResultStore(args.store), "samplers")
        rows = team_episodes(args.store, args.envs)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{'escorts':>7}{'envs':>6}{'Dec-CEM ms':>12}{'fast ms':>10}{'ratio':>8}  per environment [quartiles]"
          f"  re-runs identical")
    for r in rows:
        print(f"{r['escorts']:>7}{r['envs']:>6}{r['reference_ms']:>12.2f}{r['cell_ms']:>10.2f}"
              f"{r['ratio_of_medians']:>8.3f}  {r['ratio_per_env']:.3f} [{r['ratio_q1']:.3f}, {r['ratio_q3']:.3f}]"
              f"  {r['identical']} of {r['reruns']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

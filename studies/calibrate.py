"""``escortopt calibrate``: do the defaults make the paper's setting meaningful?

Runs, on environments ``0..seeds-1``, a PA with no objects, a PA that knows the true
objects (prior variance 1e-6: the oracle), the blind PA, and MI-UCB / SI / SE with the
default 2 escorts, and prints the outcome counts as a Markdown table (the README's
calibration table).  Episodes run in a process pool (spawn start method).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from escortopt.params import Config, load_config

from .files import check_output_dir

ROWS = (
    ("no objects", "blind", 0, {"n_objects": 0}),
    ("known objects (oracle)", "blind", 0, {"prior_variance": 1e-6}),
    ("blind", "blind", 0, {}),
    ("mi-ucb, 2 escorts", "mi-ucb", 2, {}),
    ("si, 2 escorts", "si", 2, {}),
    ("se, 2 escorts", "se", 2, {}),
)


def _one(args: tuple[str, dict]) -> tuple[str, str, float | None, float | None]:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from escortopt import run_episode
    from solvers import DecCEM

    label, cfg_dict = args
    r = run_episode(Config.from_dict(cfg_dict), DecCEM())
    clearance = r.min_clearance if r.min_clearance != float("inf") else None
    return label, r.outcome, r.time_to_goal, clearance


def calibration_jobs(base: Config, seeds: int) -> list[tuple[str, dict]]:
    jobs = []
    for label, method, escorts, scen in ROWS:
        for seed in range(seeds):
            cfg = base.replace(method=method, escorts=escorts, seed=seed,
                               scenario=replace(base.scenario, **scen))
            jobs.append((label, cfg.to_dict()))
    return jobs


def run_calibration(seeds: int = 10, workers: int = 2, out: Path = Path("out"),
                    config_path: str | None = None) -> list[dict]:
    from tqdm import tqdm

    base = load_config(config_path)
    check_output_dir(out)  # before the episodes, not after them
    jobs = calibration_jobs(base, seeds)
    results = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        for res in tqdm(pool.map(_one, jobs), total=len(jobs), unit="episode", desc="calibrate"):
            results.append(res)
    table = []
    for label, *_ in ROWS:
        mine = [r for r in results if r[0] == label]
        ttg = [r[2] for r in mine if r[2] is not None]
        row = {"case": label, "episodes": len(mine),
               **{o: sum(r[1] == o for r in mine) for o in ("reached", "collided", "timeout")},
               "median_time_to_goal_s": statistics.median(ttg) if ttg else None}
        table.append(row)
    cmd = f"escortopt calibrate --seeds {seeds}" + (f" --config {config_path}" if config_path else "")
    lines = [f"Outcomes over environments (seeds) 0..{seeds - 1}; `{cmd}`:", "",
             "| case | reached | collided | timeout | median time to goal |",
             "|---|---|---|---|---|"]
    for row in table:
        ttg = f"{row['median_time_to_goal_s']:.0f} s" if row["median_time_to_goal_s"] is not None else "-"
        lines.append(f"| {row['case']} | {row['reached']}/{row['episodes']} | {row['collided']}/{row['episodes']} "
                     f"| {row['timeout']}/{row['episodes']} | {ttg} |")
    text = "\n".join(lines)
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.md").write_text(text + "\n")
    (out / "calibration.json").write_text(json.dumps({"seeds": seeds, "rows": table}, indent=2))
    return table

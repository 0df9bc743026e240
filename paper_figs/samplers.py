"""Draw the samplers figure (icem, mppi, predictive-sampling against Dec-CEM) from the stored study.

    python paper_figs/samplers.py [paper_figs/results/samplers] [--out paper_figs/samplers.png]

Reads the study's result store (written by ``escortopt study samplers``), given as the study's
directory or the store in it (``results.jsonl`` or ``results.jsonl.gz``); never solves.
Prints the tables of docs/samplers.md.
"""

import argparse
from pathlib import Path

from escortopt.params import ConfigError
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.samplers import NAME, draw_samplers, format_tables, judging, summarise
from escortopt.studies.store import run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, NAME, HERE / "results" / NAME, HERE / "samplers.png")
    parser.add_argument("--base-seed", type=int, default=0, help="the judging run's base_seed (default: 0)")
    args = parser.parse_args()
    store, stored = study_records(args.study, NAME)
    records = judging(stored, args.base_seed)
    if not records:
        raise ConfigError(f"{store}: no records of study {NAME!r} on the environments of --base-seed {args.base_seed}")
    summary, pairs = summarise(records)
    print(format_tables(summary, pairs))
    print(f"wrote {draw_samplers(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

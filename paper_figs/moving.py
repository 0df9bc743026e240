"""Draw the moving-objects figure from the stored study, and print its tables and claims.

    python paper_figs/moving.py [paper_figs/results/moving] [--out paper_figs/moving.png]

Reads the study's result store (written by ``escortopt study moving``, see the Makefile's
``figures``), given as the study's directory or the store in it (``results.jsonl`` or
``results.jsonl.gz``); never solves.  Prints the tables and the claims of docs/moving.md,
every number from the store, and writes the tables as CSV files beside the store.
"""

import argparse
from pathlib import Path

from escortopt.studies.figures import draw_moving
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.moving import NAME, claims, format_tables, summarise
from escortopt.studies.store import run_script, write_csv

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, NAME, HERE / "results" / NAME, HERE / "moving.png")
    args = parser.parse_args()
    store, records = study_records(args.study, NAME)
    summary, pairs = summarise(records)
    directory = store.parent
    write_csv(summary, directory / "summary.csv")
    write_csv(pairs, directory / "pairwise.csv")
    print(format_tables(summary, pairs))
    print()
    print("\n".join(f"- {c}" for c in claims(summary, pairs)))
    print(f"wrote {draw_moving(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

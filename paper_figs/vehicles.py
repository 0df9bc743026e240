"""Draw the vehicles figure (bicycle PA against unicycle PA) from the stored vehicles study.

    python paper_figs/vehicles.py [paper_figs/results/vehicles] [--out paper_figs/vehicles.png]

Reads the study's result store and its open-loop table (written by ``escortopt study
vehicles``), given as the study's directory or the store in it (``results.jsonl`` or
``results.jsonl.gz``); never solves.  Prints the README's tables.
"""

import argparse
import csv
from pathlib import Path

from escortopt.studies.figures import draw_vehicles
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.store import run_script
from escortopt.studies.vehicles import format_tables, summarise

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, "vehicles", HERE / "results" / "vehicles", HERE / "vehicles.png")
    args = parser.parse_args()
    store, records = study_records(args.study, "vehicles")
    summary, pairs = summarise(records)
    open_path = store.parent / "open_loop_summary.csv"
    open_summary = None
    if open_path.exists():
        with open_path.open() as fh:
            open_summary = [{k: (float(v) if k not in ("role", "solver", "family") and v not in ("", None) else v)
                             for k, v in row.items()} for row in csv.DictReader(fh)]
            for r in open_summary:
                r["problems"] = int(r["problems"])
    print(format_tables(summary, pairs, open_summary))
    print(f"wrote {draw_vehicles(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

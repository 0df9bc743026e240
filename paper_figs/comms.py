"""Draw the communication-degradation figure from a stored comms study.

    python paper_figs/comms.py [paper_figs/results/comms] [--out paper_figs/comms.png]

Reads the study's result store (written by ``escortopt study comms``), given as the study's
directory or the store in it (``results.jsonl`` or ``results.jsonl.gz``); never solves.
"""

import argparse
from pathlib import Path

from escortopt.studies.comms import format_tables, summarise
from escortopt.studies.figures import draw_comms
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.store import run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, "comms", HERE / "results" / "comms", HERE / "comms.png")
    args = parser.parse_args()
    _store, records = study_records(args.study, "comms")
    rows, tests = summarise(records)
    rounds = records[0]["config"]["planner"]["rounds"]
    print(format_tables(rows, tests))
    print(f"wrote {draw_comms(rows, args.out, rounds)}")


if __name__ == "__main__":
    run_script(main)

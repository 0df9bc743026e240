"""Draw the protect study's figure from the stored study, and print its tables and claims.

    python paper_figs/protect.py [paper_figs/results/protect] [--out paper_figs/protect.png]

Reads the study's result store (written by ``escortopt study protect --full``, see the
Makefile's ``figures``), given as the study's directory or the store in it
(``results.jsonl`` or ``results.jsonl.gz``); never solves.  Prints the tables and the
claims of docs/protect.md, every number from the store, and writes the tables as CSV files
beside the store.
"""

from pathlib import Path

from escortopt.studies.files import tables_figure_script
from escortopt.studies.protect import NAME, claims, draw_protect, format_tables, summarise
from escortopt.studies.store import run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    tables_figure_script(__doc__, NAME, HERE / "results" / NAME, HERE / "protect.png", summarise, format_tables,
                         claims, draw_protect)


if __name__ == "__main__":
    run_script(main)

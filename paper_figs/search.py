"""Draw the search figure (escorts that search against the paper's) from the stored study.

    python paper_figs/search.py [paper_figs/results/search] [--out paper_figs/search.png]

Reads the study's result store (written by ``escortopt study search --full``), given as the
study's directory or the store in it (``results.jsonl`` or ``results.jsonl.gz``); never
solves.  Prints the tables of docs/search.md.
"""

import argparse
from pathlib import Path

from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.search import (
    COMPACT_LEGEND,
    NAME,
    against_fig3,
    compact_table,
    draw_search,
    format_tables,
    summarise,
)
from escortopt.studies.store import ResultStore, run_script, stored_results

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, NAME, HERE / "results" / NAME, HERE / "search.png")
    args = parser.parse_args()
    _store, records = study_records(args.study, NAME)
    summary, pairs = summarise(records)
    print(format_tables(summary, pairs))
    print()
    print(COMPACT_LEGEND)
    print(compact_table(summary, pairs))
    fig3 = stored_results(HERE / "results" / "fig3")
    if fig3.exists():
        n = against_fig3(records, list(ResultStore(fig3).latest().values()))
        print(f"paper cells on the Fig. 3 environments: {n['identical']} of {n['compared']} identical to the stored "
              f"Fig. 3 runs in every outcome field")
    print(f"wrote {draw_search(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

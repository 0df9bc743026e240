"""Draw Fig. 3 (PA failure rate per method and team size) from a stored Fig. 3 study.

    python paper_figs/fig3.py [paper_figs/results/fig3] [--out paper_figs/fig3.png]

Reads the study's result store (written by ``escortopt study fig3``), given as the study's
directory or the store in it (``results.jsonl`` or ``results.jsonl.gz``); never solves.
Also prints the summary, the paired McNemar tests and the paper's claims checked
against them, as Markdown tables.
"""

import argparse
from pathlib import Path

from escortopt.studies.fig3 import claims, format_claims, format_tables, summarise
from escortopt.studies.figures import draw_fig3
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.store import run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, "fig3", HERE / "results" / "fig3", HERE / "fig3.png")
    args = parser.parse_args()
    _store, records = study_records(args.study, "fig3")
    escorts = sorted({r["tags"]["escorts"] for r in records if r["tags"]["method"] != "blind"})
    methods = [m for m in ("blind", "mi-ucb", "si", "se") if any(r["tags"]["method"] == m for r in records)]
    summary, pairwise = summarise(records, escorts, methods)
    print(format_tables(summary, pairwise))
    if {"blind", "mi-ucb", "si", "se"} <= set(methods):
        print()
        print(format_claims(claims(summary, pairwise)))
    print(f"wrote {draw_fig3(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

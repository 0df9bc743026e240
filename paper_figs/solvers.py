"""Draw the solver-comparison figure from a stored solver study.

    python paper_figs/solvers.py [paper_figs/results/solvers] [--out paper_figs/solvers.png]

Reads the study's tables (``open_loop_summary.csv``, ``closed_loop_summary.csv``,
``closed_loop_pairwise.csv``, written by ``escortopt study solvers``) in the study's
directory, given as the directory or the store in it (``results.jsonl`` or
``results.jsonl.gz``); never solves.
"""

import argparse
from pathlib import Path

from escortopt.params import ConfigError
from escortopt.studies.figures import draw_solver_pareto
from escortopt.studies.files import add_figure_arguments, study_store
from escortopt.studies.solvers import format_tables
from escortopt.studies.store import read_csv, run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, "solvers", HERE / "results" / "solvers", HERE / "solvers.png")
    args = parser.parse_args()
    directory = args.study if args.study.is_dir() else study_store(args.study, "solvers").parent
    tables = directory / "open_loop_summary.csv"
    if not tables.is_file():
        raise ConfigError(f"{directory}: no open_loop_summary.csv in this directory (the tables "
                          "'escortopt study solvers --out DIR' writes)")
    summary = read_csv(tables)
    closed = directory / "closed_loop_summary.csv"
    if closed.exists():
        print(format_tables(summary, read_csv(closed), read_csv(directory / "closed_loop_pairwise.csv")))
    else:
        print(format_tables(summary))
    print(f"wrote {draw_solver_pareto(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

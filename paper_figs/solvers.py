"""Draw the solver-comparison figure from a stored solver study.

    python paper_figs/solvers.py [paper_figs/results/solvers] [--out paper_figs/solvers.png]

Reads the study's tables (``open_loop_summary.csv``, ``closed_loop_summary.csv``,
``closed_loop_pairwise.csv``, written by ``escortopt study solvers``); never solves.
"""

import argparse
from pathlib import Path

from escortopt.studies.figures import draw_solver_pareto
from escortopt.studies.solvers import format_tables
from escortopt.studies.store import read_csv, run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("study", nargs="?", type=Path, default=HERE / "results" / "solvers")
    parser.add_argument("--out", type=Path, default=HERE / "solvers.png")
    args = parser.parse_args()
    summary = read_csv(args.study / "open_loop_summary.csv")
    closed = args.study / "closed_loop_summary.csv"
    if closed.exists():
        print(format_tables(summary, read_csv(closed), read_csv(args.study / "closed_loop_pairwise.csv")))
    else:
        print(format_tables(summary))
    print(f"wrote {draw_solver_pareto(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

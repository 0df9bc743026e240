"""Draw the moving-objects figure from the stored study, and print its tables and claims.

    python paper_figs/moving.py [paper_figs/results/moving] [--out paper_figs/moving.png]

Reads the study's result store (written by ``escortopt study moving``, see the Makefile's
``figures``); never solves.  Prints the tables and the claims of docs/moving.md, every
number from the store.
"""

import argparse
from pathlib import Path

from escortopt.studies.figures import draw_moving
from escortopt.studies.moving import NAME, claims, format_tables, summarise
from escortopt.studies.store import ResultStore, run_script, stored_results, write_csv

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("study", nargs="?", type=Path, default=HERE / "results" / NAME)
    parser.add_argument("--out", type=Path, default=HERE / "moving.png")
    args = parser.parse_args()
    store = stored_results(args.study)
    records = [r for r in ResultStore(store).latest().values() if r.get("study") == NAME]
    if not records:
        raise SystemExit(f"error: no {NAME} records in {store}")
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

"""Draw the samplers figure (icem, mppi, predictive-sampling against Dec-CEM) from the stored study.

    python paper_figs/samplers.py [paper_figs/results/samplers] [--out paper_figs/samplers.png]

Reads the study's result store (written by ``escortopt study samplers``); never solves.
Prints the tables of docs/samplers.md.
"""

import argparse
from pathlib import Path

from escortopt.studies.samplers import NAME, draw_samplers, format_tables, judging, summarise
from escortopt.studies.store import ResultStore, run_script, stored_results

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("study", nargs="?", type=Path, default=HERE / "results" / NAME)
    parser.add_argument("--out", type=Path, default=HERE / "samplers.png")
    parser.add_argument("--base-seed", type=int, default=0, help="the judging run's base_seed (default: 0)")
    args = parser.parse_args()
    store = stored_results(args.study)
    records = judging([r for r in ResultStore(store).latest().values() if r.get("study") == NAME], args.base_seed)
    if not records:
        raise SystemExit(f"error: no {NAME} records in {store}")
    summary, pairs = summarise(records)
    print(format_tables(summary, pairs))
    print(f"wrote {draw_samplers(summary, args.out)}")


if __name__ == "__main__":
    run_script(main)

"""Draw the communication-degradation figure from a stored comms study.

    python paper_figs/comms.py [paper_figs/results/comms/results.jsonl[.gz]] [--out paper_figs/comms.png]

Reads the study's result store (written by ``escortopt study comms``); never solves.
"""

import argparse
from pathlib import Path

from escortopt.studies.comms import format_tables, summarise
from escortopt.studies.figures import draw_comms
from escortopt.studies.store import ResultStore, run_script, stored_results

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="?", type=Path, default=stored_results(HERE / "results" / "comms"))
    parser.add_argument("--out", type=Path, default=HERE / "comms.png")
    args = parser.parse_args()
    records = [r for r in ResultStore(args.results).latest().values() if r.get("study") == "comms"]
    if not records:
        raise SystemExit(f"error: no comms-study records in {args.results}")
    rows, tests = summarise(records)
    rounds = records[0]["config"]["planner"]["rounds"]
    print(format_tables(rows, tests))
    print(f"wrote {draw_comms(rows, args.out, rounds)}")


if __name__ == "__main__":
    run_script(main)

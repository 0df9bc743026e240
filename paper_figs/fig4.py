"""Draw Fig. 4 (4 x 4 snapshots: blind / MI-UCB / SE / SI at t = 10, 20, 30, 40 s) from a
stored Fig. 4 study.

    python paper_figs/fig4.py [paper_figs/results/fig4/results.jsonl] [--out paper_figs/fig4.png]

Reads the study's result store (written by ``escortopt study fig4``); never solves.
"""

import argparse
from pathlib import Path

from escortopt.studies import fig4
from escortopt.studies.plots import draw_snapshot_grid
from escortopt.studies.store import ResultStore, run_script, stored_results

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="?", type=Path, default=stored_results(HERE / "results" / "fig4"))
    parser.add_argument("--out", type=Path, default=HERE / "fig4.png")
    args = parser.parse_args()
    records = list(ResultStore(args.results).latest().values())
    episodes = fig4.episodes(records)
    if not episodes:
        raise SystemExit(f"error: no stored Fig. 4 episodes in {args.results}")
    print(fig4.format_tables(fig4.summarise(records)))
    print(f"wrote {draw_snapshot_grid(episodes, list(fig4.TIMES), args.out)}")


if __name__ == "__main__":
    run_script(main)

"""Draw Fig. 4 (4 x 4 snapshots: blind / MI-UCB / SE / SI at t = 10, 20, 30, 40 s) from a
stored Fig. 4 study.

    python paper_figs/fig4.py [paper_figs/results/fig4] [--out paper_figs/fig4.png]

Reads the study's result store (written by ``escortopt study fig4``), given as the study's
directory or the store in it (``results.jsonl`` or ``results.jsonl.gz``); never solves.
"""

import argparse
from pathlib import Path

from escortopt.params import ConfigError
from escortopt.studies import fig4
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.plots import draw_snapshot_grid
from escortopt.studies.store import run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, "fig4", HERE / "results" / "fig4", HERE / "fig4.png")
    args = parser.parse_args()
    store, records = study_records(args.study, "fig4")
    episodes = fig4.episodes(records)
    if not episodes:
        raise ConfigError(f"{store}: no stored episodes of study 'fig4' (every run failed)")
    print(fig4.format_tables(fig4.summarise(records)))
    print(f"wrote {draw_snapshot_grid(episodes, list(fig4.TIMES), args.out)}")


if __name__ == "__main__":
    run_script(main)

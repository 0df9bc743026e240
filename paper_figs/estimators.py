"""Draw the closed-form-versus-exact figure from a stored estimator study.

    python paper_figs/estimators.py [paper_figs/results/estimators] [--out paper_figs/estimators.png]

Reads the study's result store (written by ``escortopt study estimators``), given as the study's
directory or the store in it (``results.jsonl`` or ``results.jsonl.gz``), and scores the stored
planned trajectories with both estimators; it plans nothing.
"""

import argparse
from pathlib import Path

from escortopt.studies import estimators as est
from escortopt.studies.figures import draw_estimator_bias
from escortopt.studies.files import add_figure_arguments, study_records
from escortopt.studies.store import run_script

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_figure_arguments(parser, "estimators", HERE / "results" / "estimators", HERE / "estimators.png")
    args = parser.parse_args()
    _store, records = study_records(args.study, "estimators")
    bias, outcome, pairs = est.summarise(records)
    print(est.format_tables(bias, outcome, pairs))
    print(f"wrote {draw_estimator_bias(bias, args.out)}")


if __name__ == "__main__":
    run_script(main)

"""Draw the closed-form-versus-exact figure from a stored estimator study.

    python paper_figs/estimators.py [paper_figs/results/estimators/results.jsonl[.gz]] [--out paper_figs/estimators.png]

Reads the study's result store (written by ``escortopt study estimators``) and scores the
stored planned trajectories with both estimators; it plans nothing.
"""

import argparse
from pathlib import Path

from escortopt.studies import estimators as est
from escortopt.studies.figures import draw_estimator_bias
from escortopt.studies.store import ResultStore, run_script, stored_results

HERE = Path(__file__).resolve().parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="?", type=Path, default=stored_results(HERE / "results" / "estimators"))
    parser.add_argument("--out", type=Path, default=HERE / "estimators.png")
    args = parser.parse_args()
    records = [r for r in ResultStore(args.results).latest().values() if r.get("study") == "estimators"]
    if not records:
        raise SystemExit(f"error: no estimator-study records in {args.results}")
    bias, outcome, pairs = est.summarise(records)
    print(est.format_tables(bias, outcome, pairs))
    print(f"wrote {draw_estimator_bias(bias, args.out)}")


if __name__ == "__main__":
    run_script(main)

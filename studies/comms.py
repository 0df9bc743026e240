"""``escortopt study comms``: how gracefully does Dec-CEM degrade when messages are lost
or late?  (The paper claims it does, but never measures it.)

SE and MI-UCB with 2 escorts, on the same environments, as the independent message loss
goes 0, 0.25, 0.5, 0.75, 0.9, 1.0 (no delay) and as the delay grows (no loss); blind is
the reference a PA that hears nothing should fall back to.  A lost message is lost for
measurements too, so at loss 1 the PA plans on its prior, like blind, while the escorts
still measure for themselves.  Delays are in channel exchanges; a step has
``planner.rounds + 1`` of them (the rounds and the measurement exchange).
"""

from __future__ import annotations

from typing import Any

from escortopt.params import Config, load_config

from .runner import Outputs, Plan, envs_of, study_command
from .stats import mcnemar_exact, wilson
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci

NAME = "comms"
HELP = "PA failure rate as messages are lost or delayed (SE, MI-UCB, 2 escorts)"
FULL_ENVS = 100
LOSSES = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0)
DELAYS = (0, 1, 3, 6, 12)
METHODS = ("se", "mi-ucb")


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=10, help="environments per point (default: 10)")
    p.add_argument("--full", action="store_true", help="100 environments per point")


def runs(base: Config, envs: int, base_seed: int = 0) -> list[RunSpec]:
    """Each method along the loss axis and along the delay axis (the perfect channel once),
    and blind."""
    base = base.replace(method="se", escorts=2)
    loss = Study(NAME, base, axes={"method": list(METHODS), "escorts": [2], "comms.loss": list(LOSSES)},
                 envs=envs, base_seed=base_seed)
    delay = Study(NAME, base, axes={"method": list(METHODS), "escorts": [2], "comms.delay": list(DELAYS)},
                  envs=envs, base_seed=base_seed)
    blind = Study(NAME, base, axes={"method": ["blind"]}, envs=envs, base_seed=base_seed)
    specs: dict[str, RunSpec] = {}
    for s in loss.runs() + delay.runs() + blind.runs():
        specs.setdefault(s.key, s)
    return list(specs.values())


def summarise(records: list[dict[str, Any]]) -> tuple[list[dict], list[dict]]:
    """Failure rate per (method, loss, delay) and McNemar tests against the perfect channel."""
    ok = [r for r in records if r.get("status") == "ok"]
    cells: dict[tuple, dict[int, dict]] = {}
    for r in ok:
        c = r["config"]["comms"]
        cells.setdefault((r["tags"]["method"], c["loss"], c["delay"]), {})[r["tags"]["env"]] = r
    rows, tests = [], []
    for (method, loss, delay), runs in sorted(cells.items()):
        n, fail = len(runs), sum(r["collided"] for r in runs.values())
        lo, hi = wilson(fail, n)
        rows.append({"method": method, "loss": loss, "delay": delay, "envs": n, "failures": fail,
                     "failure_rate": fail / n, "failure_lo": lo, "failure_hi": hi,
                     "reach_rate": sum(r["reached"] for r in runs.values()) / n})
        ref = cells.get((method, 0.0, 0))
        if method != "blind" and ref is not None and (loss, delay) != (0.0, 0):
            envs = sorted(set(ref) & set(runs))
            t = mcnemar_exact([ref[e]["collided"] for e in envs], [runs[e]["collided"] for e in envs])
            tests.append({"method": method, "loss": loss, "delay": delay, "envs": len(envs),
                          "only_perfect_failed": t["n10"], "only_degraded_failed": t["n01"], "p_mcnemar": t["p"]})
    return rows, tests


def format_tables(rows, tests) -> str:
    lines = markdown_table(
        ["method", "loss", "delay [exchanges]", "envs", "failure rate [95% CI]", "reach rate"],
        [[r["method"], f"{r['loss']:g}", r["delay"], r["envs"], rate_ci(r, "failure"), f"{r['reach_rate']:.2f}"]
         for r in rows])
    lines += ["", *markdown_table(
        ["method", "loss", "delay", "envs", "only perfect failed", "only degraded failed", "McNemar p"],
        [[t["method"], f"{t['loss']:g}", t["delay"], t["envs"], t["only_perfect_failed"], t["only_degraded_failed"],
          f"{t['p_mcnemar']:.3g}"] for t in tests])]
    return "\n".join(lines)


def plan(args) -> Plan:
    """The sweep of ``escortopt study comms``; the config is kept for the figure."""
    envs = envs_of(args, FULL_ENVS)
    base = load_config(args.config)
    return Plan(lambda: runs(base, envs, args.base_seed), base)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The failure rates and the paired tests (CSV and printed) and the figure."""
    from .figures import draw_comms

    rows, tests = summarise(records)
    return Outputs(csvs={"summary.csv": rows, "pairwise.csv": tests},
                   figure=lambda path: draw_comms(rows, path, plan.context.planner.rounds),
                   printed=[format_tables(rows, tests)])


run = study_command(__name__)

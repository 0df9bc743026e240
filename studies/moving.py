"""``escortopt study moving``: the paper's next problem, objects that move.

Cells, on the Fig. 3 environments (``base_seed`` 0):

* **speed** ``objects.v_obj`` in :data:`SPEEDS` m/s ('cv' objects, white acceleration
  ``objects.q``); at 0 the objects stand still and the cell is Fig. 3's own configuration,
  so its runs have Fig. 3's keys (``--fig3`` copies the finished ones from that store: the
  same configuration gives the same run, which ``escortopt rerun`` on a sample shows);
* **method**: blind, MI-UCB, SI, SE, and SE with the detection-aware prediction
  (``se-detection``, which only the static belief supports);
* **belief**: the motion-aware one (``belief.motion = 'cv'``) and the static one (the
  paper's, blind to motion: the baseline that shows what modelling motion is worth);
* **team size** 1-3;
* **pursuers**: 2 pursuers among the 20 objects at 1 m/s (``objects.pursuers = 2``,
  ``v_p`` 1 m/s) with the cv objects at 1 m/s.

Per cell: failure and reach rates with Wilson 95% intervals, the belief's median NEES at
the episode's end (1 = consistent), revisits, and the PA's median planned P_avoid; paired
McNemar tests of the motion-aware belief against the static one (same method, team and
speed) and of each escort cell against blind at its speed.

Settings fixed before the final run (from the issue's prototype and the models' own
scales, not tuned on these environments): q = 0.01 m^2/s^3, v_p = 1 m/s (half the PA's
speed), the velocity prior v_obj^2 / 6 per axis, every planner setting Fig. 3's.
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from escortopt.params import Config, ConfigError, load_config

from .runner import Outputs, Plan, int_list, study_command
from .stats import paired_failures, wilson
from .store import flatten
from .sweep import RunSpec, Study
from .tables import markdown_table, rate_ci

NAME = "moving"
HELP = "objects that move: speeds, beliefs, methods, team sizes and pursuers"
SPEEDS = (0.0, 0.25, 0.5, 1.0)
METHODS = ("mi-ucb", "si", "se", "se-detection")
BELIEFS = ("cv", "static")
FULL_ENVS = 100
PURSUERS = {"objects.pursuers": 2, "objects.v_p": 1.0}
"""The pursuer cells' settings (with the cv objects at 1 m/s)."""


def _float_list(text: str) -> list[float]:
    import argparse

    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated speeds in m/s, got {text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"speeds must be >= 0 m/s, got {text!r}")
    return values


def _method_list(text: str) -> list[str]:
    import argparse

    values = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in values if v not in METHODS]
    if bad or not values:
        raise argparse.ArgumentTypeError(f"methods must be among {', '.join(METHODS)}, got {text!r}")
    return values


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=4, help="environments per cell (default: 4; --full: 100)")
    p.add_argument("--full", action="store_true", help="100 environments per cell")
    p.add_argument("--speeds", type=_float_list, default=list(SPEEDS),
                   help="bounds of the cv objects' initial speed v_obj, m/s (default: all)")
    p.add_argument("--escorts", type=int_list, default=[1, 2, 3], help="team sizes (default: 1,2,3)")
    p.add_argument("--methods", type=_method_list, default=list(METHODS), help=f"escort methods ({', '.join(METHODS)})")
    p.add_argument("--beliefs", default="cv,static", help="beliefs: cv, static or both (default: cv,static)")
    p.add_argument("--no-pursuers", action="store_true", help="leave out the pursuer cells")
    p.add_argument("--fig3", default="paper_figs/results/fig3/results.jsonl",
                   help="the Fig. 3 store whose finished runs are the speed-0 cells (default: the repo's)")


def _settings(speed: float, method: str, belief: str, pursuers: bool) -> dict[str, Any]:
    # in the order the fields are set, each step a valid configuration: the belief first
    out: dict[str, Any] = {"method": "se" if method == "se-detection" else method}
    if speed > 0 or pursuers:
        out.update({"belief.motion": belief, "objects.motion": "cv", "objects.v_obj": speed})
    if pursuers:
        out.update(PURSUERS)
    if method == "se-detection":
        out["planner.prediction"] = "detection"
    return out


def _cell(base: Config, speed: float, method: str, belief: str, escorts: int, envs: int, base_seed: int,
          pursuers: bool = False) -> list[RunSpec]:
    axes = {k: [v] for k, v in _settings(speed, method, belief, pursuers).items()}
    axes["escorts"] = [escorts]
    specs = Study(name=NAME, base=base, axes=axes, envs=envs, base_seed=base_seed).runs()
    for s in specs:
        env = s.tags["env"]
        s.tags.clear()
        s.tags.update(speed=speed, method=method, belief=belief, escorts=escorts,
                      pursuers=PURSUERS["objects.pursuers"] if pursuers else 0, env=env)
    return specs


def runs(base: Config | None = None, envs: int = 4, speeds=SPEEDS, escorts=(1, 2, 3), methods=METHODS,
         beliefs=BELIEFS, pursuers: bool = True, base_seed: int = 0) -> list[RunSpec]:
    """Every cell (module docstring).  Ordered so that a partial run is useful: one escort
    first, the fastest speed first, then the larger teams; environment by environment."""
    base = base or Config()
    specs: list[RunSpec] = []
    for v in speeds:
        for bel in (("static",) if v == 0 else beliefs):
            specs += _cell(base, v, "blind", bel, 0, envs, base_seed)
        for m in methods:
            for b in escorts:
                if v == 0:  # Fig. 3's cells (the beliefs are the same for static objects)
                    if m != "se-detection":
                        specs += _cell(base, v, m, "static", b, envs, base_seed)
                    continue
                for bel in beliefs:
                    if m == "se-detection" and bel == "cv":
                        continue  # refused by the config: the detection terms assume static objects
                    specs += _cell(base, v, m, bel, b, envs, base_seed)
    if pursuers:
        for bel in beliefs:
            specs += _cell(base, 1.0, "blind", bel, 0, envs, base_seed, True)
        for b in escorts:
            for bel in beliefs:
                specs += _cell(base, 1.0, "se", bel, b, envs, base_seed, True)
    return sorted(specs, key=lambda s: (s.tags["escorts"] > 1, s.tags["pursuers"] > 0, -s.tags["speed"],
                                        s.tags["env"], s.tags["escorts"]))


def import_fig3(store, fig3_path: str | Path, specs: list[RunSpec]) -> int:
    """Copy into ``store`` the finished Fig. 3 records whose run keys are among ``specs`` (the
    speed-0 cells: the same configuration, so the same run), with this study's tags.
    Returns how many were copied."""
    from .keys import current_key
    from .store import ResultStore

    path = Path(fig3_path)
    if not path.is_file():
        return 0
    wanted = {s.key: s for s in specs if s.tags["speed"] == 0}
    have = store.finished_keys() if store.path.exists() else set()
    n = 0
    for r in ResultStore(path).records():
        if r.get("status") != "ok":
            continue
        key = current_key(r)
        if key in wanted and key not in have:
            store.append({**r, "key": key, "study": NAME, "tags": wanted[key].tags, "copied_from": str(path)})
            have.add(key)
            n += 1
    return n


def _groups(records) -> dict[tuple, dict[int, dict]]:
    out: dict[tuple, dict[int, dict]] = {}
    for r in records:
        if r.get("status") == "ok":
            t = r["tags"]
            out.setdefault((t["pursuers"], t["speed"], t["escorts"], t["method"], t["belief"]), {})[t["env"]] = r
    return out


def _median(rs, field):
    vals = [r[field] for r in rs if r.get(field) is not None]
    return statistics.median(vals) if vals else None


def summarise(records) -> tuple[list[dict], list[dict]]:
    """Summary rows per cell and the paired tests (motion-aware against static belief; each
    escort cell against blind at its speed)."""
    groups = _groups(records)
    summary = []
    for key in sorted(groups):
        pursuers, speed, escorts, method, belief = key
        rs = list(groups[key].values())
        n, fail, reach = len(rs), sum(r["collided"] for r in rs), sum(r["reached"] for r in rs)
        lo, hi = wilson(fail, n)
        r_lo, r_hi = wilson(reach, n)
        summary.append({"pursuers": pursuers, "speed": speed, "escorts": escorts, "method": method, "belief": belief,
                        "envs": n, "failures": fail, "failure_rate": fail / n, "failure_lo": lo, "failure_hi": hi,
                        "reach_rate": reach / n, "reach_lo": r_lo, "reach_hi": r_hi,
                        "nees_final_median": _median(rs, "nees_final"), "revisits_mean":
                        statistics.mean(r.get("revisits") or 0 for r in rs) if speed > 0 or pursuers else None,
                        "pa_p_avoid_median": _median(rs, "pa_p_avoid_median"),
                        "pa_p_below_half_mean": statistics.mean(r["pa_p_below_half"] for r in rs)
                        if all(r.get("pa_p_below_half") is not None for r in rs) else None})
    pairs = []
    for key, by_env in groups.items():
        pursuers, speed, escorts, method, belief = key
        if method == "blind":
            continue
        if belief == "cv" and (ref := groups.get((pursuers, speed, escorts, method, "static"))):
            pairs.append({**_keyd(key), "against": "static belief", **paired_failures(ref, by_env)})
        blind = groups.get((pursuers, speed, 0, "blind", belief))
        if blind:
            pairs.append({**_keyd(key), "against": "blind", **paired_failures(blind, by_env)})
        if method == "se":  # the paper's comparisons of SE with the other methods, at every speed
            for other in ("mi-ucb", "si"):
                if ref := groups.get((pursuers, speed, escorts, other, belief)):
                    pairs.append({**_keyd(key), "against": other, **paired_failures(ref, by_env)})
    pairs.sort(key=lambda r: (r["pursuers"], r["against"], r["speed"], r["escorts"], r["method"], r["belief"]))
    return summary, pairs


def _keyd(key) -> dict[str, Any]:
    return dict(zip(("pursuers", "speed", "escorts", "method", "belief"), key, strict=True))


def _f(v, fmt=".2f") -> str:
    return "-" if v is None else format(v, fmt)


def format_tables(summary, pairs) -> str:
    """The README's tables: every cell, then the paired tests."""
    lines = markdown_table(
        ["pursuers", "v_obj", "escorts", "method", "belief", "envs", "failure rate [95% CI]", "reach rate [95% CI]",
         "NEES at end", "revisits", "PA's planned P_avoid", "steps with P_avoid < 1/2"],
        [[r["pursuers"], r["speed"], r["escorts"], r["method"], r["belief"], r["envs"], rate_ci(r, "failure"),
          rate_ci(r, "reach"), _f(r["nees_final_median"], ".3g"), _f(r["revisits_mean"]),
          _f(r["pa_p_avoid_median"], ".3f"), _f(r["pa_p_below_half_mean"])] for r in summary])
    lines += ["", *markdown_table(
        ["pursuers", "v_obj", "escorts", "cell", "against", "envs", "reference failed", "cell failed",
         "only reference", "only cell", "McNemar p"],
        [[r["pursuers"], r["speed"], r["escorts"], f"{r['method']} ({r['belief']} belief)", r["against"], r["envs"],
          r["ref_failures"], r["failures"], r["only_ref_failed"], r["only_cell_failed"], f"{r['p_mcnemar']:.3g}"]
         for r in pairs])]
    return "\n".join(lines)


def plan(args) -> Plan:
    """The sweep of ``escortopt study moving``."""
    beliefs = [b.strip() for b in args.beliefs.split(",") if b.strip()]
    if not beliefs or set(beliefs) - set(BELIEFS):
        raise ConfigError(f"--beliefs must be among {', '.join(BELIEFS)}, got {args.beliefs!r}")
    envs = FULL_ENVS if args.full else args.envs
    if envs < 1:
        raise ConfigError(f"envs must be an integer >= 1, got {envs}")
    base = load_config(args.config)
    return Plan(runs(base, envs, args.speeds, args.escorts, args.methods, beliefs, not args.no_pursuers,
                     args.base_seed))


def before_sweep(args, store, specs: list[RunSpec]) -> None:
    """The speed-0 cells' finished runs copied from ``--fig3`` (:func:`import_fig3`), which then count as done."""
    copied = import_fig3(store, args.fig3, specs) if 0 in args.speeds and args.base_seed == 0 else 0
    if copied:
        print(f"speed 0: {copied} finished runs copied from {args.fig3} (the same configurations)")
        args.resume = True  # the copied runs count as done


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The summary, the paired tests and every run (CSV), the tables and the claims printed, the figure."""
    from .figures import draw_moving

    summary, pairs = summarise(records)
    return Outputs(csvs={"summary.csv": summary, "pairwise.csv": pairs, "runs.csv": [flatten(r) for r in records]},
                   figure=lambda path: draw_moving(summary, path),
                   printed=[format_tables(summary, pairs), "\n".join(["", *claims(summary, pairs)])],
                   wrote=["summary.csv", "pairwise.csv"])


run = study_command(__name__)


def _row(summary, **match):
    return next((r for r in summary if all(r[k] == v for k, v in match.items())), None)


def _pair(pairs, **match):
    return next((r for r in pairs if all(r[k] == v for k, v in match.items())), None)


def claims(summary, pairs) -> list[str]:
    """The paper's claims and the issue's questions, re-tested at every speed and team size
    the store holds: one sentence each, every number from the summary rows."""
    out = []
    for pursuers in sorted({r["pursuers"] for r in summary}):
        for speed in sorted({r["speed"] for r in summary if r["pursuers"] == pursuers}):
            for b in sorted({r["escorts"] for r in summary if r["escorts"] > 0}):
                where = f"v_obj {speed:g} m/s" + (f", {pursuers} pursuers" if pursuers else "") + f", {b} escort(s)"
                for belief in (("static",) if speed == 0 and not pursuers else BELIEFS):
                    cells = [r for r in summary if (r["pursuers"], r["speed"], r["escorts"], r["belief"]) ==
                             (pursuers, speed, b, belief) and r["method"] != "blind"]
                    if not cells:
                        continue
                    best = min(cells, key=lambda r: (r["failure_rate"], r["method"]))
                    vs_blind = _pair(pairs, pursuers=pursuers, speed=speed, escorts=b, method=best["method"],
                                     belief=belief, against="blind")
                    text = (f"{where}, {belief} belief: the best method is {best['method']} "
                            f"({rate_ci(best, 'failure')})")
                    if vs_blind:
                        verdict = "significantly better than" if (vs_blind["p_mcnemar"] < 0.05 and
                                                                  vs_blind["failures"] < vs_blind["ref_failures"]) \
                            else "not significantly better than" if 2 * 0.5 ** (  # McNemar can reach 0.05
                                vs_blind["only_ref_failed"] + vs_blind["only_cell_failed"]) <= 0.05 \
                            else "too few environments to tell from"
                        text += (f", {verdict} blind ({vs_blind['ref_failures']} failures, "
                                 f"McNemar p {vs_blind['p_mcnemar']:.2g})")
                    se_mi = _pair(pairs, pursuers=pursuers, speed=speed, escorts=b, method="se", belief=belief,
                                  against="mi-ucb")
                    if se_mi:
                        text += (f"; SE {se_mi['failures']} against MI-UCB {se_mi['ref_failures']} failures "
                                 f"(p {se_mi['p_mcnemar']:.2g})")
                    out.append(text)
                cv = [r for r in summary if (r["pursuers"], r["speed"], r["escorts"], r["belief"]) ==
                      (pursuers, speed, b, "cv") and r["method"] != "blind"]
                if cv:
                    best = min(cv, key=lambda r: (r["failure_rate"], r["method"]))
                    vs = _pair(pairs, pursuers=pursuers, speed=speed, escorts=b, method=best["method"], belief="cv",
                               against="static belief")
                    st = _row(summary, pursuers=pursuers, speed=speed, escorts=b, method=best["method"],
                              belief="static")
                    if vs and st:
                        nees = f"{_f(best['nees_final_median'], '.3g')} against {_f(st['nees_final_median'], '.3g')}"
                        out.append(f"{where}: {best['method']} with the motion-aware belief fails "
                                   f"{best['failures']}/{best['envs']}, with the static one "
                                   f"{st['failures']}/{st['envs']} (McNemar p {vs['p_mcnemar']:.2g}); "
                                   f"median NEES at the end {nees}")
                se = _row(summary, pursuers=pursuers, speed=speed, escorts=b, method="se", belief="cv")
                if se and se["pa_p_avoid_median"] is not None:
                    out.append(f"{where}: under the motion-aware belief the PA's planned P_avoid has a median of "
                               f"{se['pa_p_avoid_median']:.3f} over SE's episodes, below 1/2 in "
                               f"{100 * se['pa_p_below_half_mean']:.0f}% of the steps (where SE's entropy reduction "
                               f"is negative for a look that raises it towards 1/2)")
    return out

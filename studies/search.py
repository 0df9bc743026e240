"""``escortopt study search``: escorts that search (issue 13).

The paper's escorts predict a measurement only where a planned pose is within range of
an object's belief MEAN, and a look that finds nothing changes nothing.  This study
crosses the two ideas of issue 13 with the paper's methods, on the Fig. 3 environments
extended (``base_seed`` 0; the first 100 are Fig. 3's):

* **variants** (:data:`VARIANTS`): ``paper``; ``detection`` (``planner.prediction =
  'detection'``: the probability that the object is within range, looks along a path
  correlated, the expected variance over detect and miss; :mod:`escortopt.prediction`);
  ``negative`` (``belief.negative_information``: a miss moment-matches the belief,
  full covariances); ``both``;
* SE, SI and MI-UCB with 1 escort on 400 environments, every variant; with 2 and 3
  escorts on 200, SE in every variant and SI and MI-UCB as the paper has them (the best
  paper method at that size is among them);
* the exact estimator with 1 escort for SE (paper, detection, both) on the first 100
  environments: an exact-estimator episode takes about 9 s, 15 times a closed-form one,
  so the full cross (12 cells x 400) would take about 12 hours on this machine;
* blind for reference;
* **the fast team** (:data:`FAST_TEAM`: the samplers study's ``mppi-200x1-1round``, MPPI
  with 200 samples, 1 iteration and 1 round on every robot, the team at under a third of
  Dec-CEM's planning time of issue 12), SE in the paper, detection and both variants with
  1-3 escorts on the same environments (issue 20: the safer planner at the paper's price).
  Its settings were fixed in the samplers study from a tuning run on other environments
  (``base_seed`` 1) and the variants' here before its cells ran; it is paired against its
  own paper variant, against the best paper method and against Dec-CEM with the same
  variant.  Its escorts turned out all but blind to their reward: MPPI weighs a sample by
  ``exp(reward / lambda)`` with lambda = 1 nat, and an escort's SE rewards over its 200
  samples span about 1.5 nats (the PA's about 25), so the weights' effective sample size
  is about 184 of 200 and the plan is nearly the samples' plain mean;
* **cheaper teams whose escorts do look at their reward** were then sought on other
  environments (``--tune``: :data:`TUNING_TEAMS`, SE with 1 escort, paper and detection,
  on ``base_seed`` 1) in seven rounds: escorts on a few CEM iterations beside the fast
  team's PA (failing two to three times as often), then Dec-CEM at 0.4 of its samples,
  then the one of those that kept the paper's failure and reach rates on 400 tuning
  environments, in a fourth round the PA at Dec-CEM's budget with only the escorts
  leaner (80, 60 or 40 samples), by a rule written down before its results were in, in a
  fifth those escorts with more elites, and in a sixth escorts that rank their samples by
  the paper's prediction and score only the best few with the detection-aware one
  (``solvers.cem.detection_screen``; it made them fail more often than the paper's), and in
  a seventh escorts that score their samples against the PA's mean plan
  (``solvers.cem.others = 'mean'``; 0.40-0.43 failures against the paper's 0.15);
* **the lean team** (:data:`LEAN_TEAM`: Dec-CEM with 100 samples, 10 elites and 4
  iterations a round, 2 rounds), the team the third round kept, fixed before its cells
  ran: SE in the paper, detection and both variants with 1-3 escorts, paired as the fast
  team;
* **the lean escorts** (:data:`LEAN_ESCORTS`: Dec-CEM with the PA at its defaults and
  the escorts at 40 samples and 4 elites), the team the fourth round's rule picked, fixed
  before its cells ran, with the same cells and pairings.

Per cell: failure and reach rates with Wilson 95% intervals; per cell a paired McNemar
test against the paper's version of its method (same estimator) and against the best
paper method at that team size (lowest failure rate among the paper cells with the
closed form).  Every setting of the new variants (:data:`escortopt.prediction.CUT_STD`,
the quadratures, the estimator's form) was fixed before this study ran; nothing was
tuned on these environments.
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from escortopt.params import Config, load_config

from .runner import open_store, run_specs
from .samplers import CELLS as SAMPLER_CELLS
from .samplers import FAST_CELLS
from .stats import paired_failures, wilson
from .store import flatten, write_csv
from .sweep import RunSpec, Study, env_seed, set_field
from .tables import markdown_table, rate_ci

NAME = "search"
HELP = "detection-aware prediction and negative information against the paper's escorts"
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {},
    "detection": {"planner.prediction": "detection"},
    "negative": {"belief.negative_information": True},
    "both": {"planner.prediction": "detection", "belief.negative_information": True},
}
"""Variant name -> the settings that differ from the paper's."""
METHODS = ("se", "si", "mi-ucb")
FULL_ENVS = {1: 400, 2: 200, 3: 200}
"""Environments per cell by team size (``--full``)."""
EXACT = ("se", ("paper", "detection", "both"), 100)
"""The exact-estimator cells: method, variants, environments (``--full``)."""
MULTI = {"se": tuple(VARIANTS), "si": ("paper",), "mi-ucb": ("paper",)}
"""With 2 and 3 escorts: the variants run per method."""
DEC_CEM = "dec-cem"
"""The ``team`` of the cells without that tag: the paper's planner, Dec-CEM at its defaults."""
FAST_TEAM = FAST_CELLS[0]
"""The samplers study's fast team (``mppi-200x1-1round``), as that study fixed it."""
LEAN_TEAM = "cem-100x4"
"""Dec-CEM at 0.4 of its samples a step (100 samples, 10 elites, 4 iterations a round, 2
rounds): the team the tuning rounds kept (see :data:`TUNING_TEAMS`), fixed before its
cells ran on the judging environments."""
LEAN_ESCORTS = "cem-escorts-40"
"""Dec-CEM with the PA at its defaults and the escorts at 40 samples (4 elites, 5
iterations a round, 2 rounds; ``solvers.cem.escort_samples``): the team the fourth tuning
round's rule picked (see :data:`TUNING_TEAMS`), fixed before its cells ran on the judging
environments."""


def _cem(**settings: Any) -> tuple[str, dict[str, Any]]:
    """Dec-CEM on every robot with these ``solvers.cem`` settings (in this order: a study sets
    them one at a time, and detection_screen is checked against the escorts' elites)."""
    return ("cem", {f"solvers.cem.{name}": value for name, value in settings.items()})


TEAMS: dict[str, tuple[str, dict[str, Any]]] = {
    FAST_TEAM: SAMPLER_CELLS[FAST_TEAM],
    LEAN_TEAM: _cem(samples=100, elites=10, iterations=4),
    LEAN_ESCORTS: _cem(escort_samples=40),
}
"""The cheap teams beside Dec-CEM: name -> (solver of every robot or per role, the settings
that differ from the config's)."""


def _mppi_pa_cem_escorts(samples: int, iterations: int) -> tuple[str, dict[str, Any]]:
    """The fast team's PA (MPPI 200 x 1) with escorts on ``iterations`` CEM iterations of
    ``samples`` (the best tenth the elites), one round."""
    return ("pa=mppi,ea=cem", {"solvers.mppi.samples": 200, "solvers.mppi.iterations": 1,
                               "solvers.cem.samples": samples, "solvers.cem.elites": samples // 10,
                               "solvers.cem.iterations": iterations, "planner.rounds": 1})


TUNING_SEED = 1
"""``base_seed`` of the tuning environments (``--tune``): not the ones that judge."""
TUNING_TEAMS: dict[str, tuple[str, dict[str, Any]]] = {
    DEC_CEM: ("cem", {}),
    FAST_TEAM: SAMPLER_CELLS[FAST_TEAM],
    "pa=mppi,ea=cem-200x1-1round": _mppi_pa_cem_escorts(200, 1),
    "pa=mppi,ea=cem-200x3-1round": _mppi_pa_cem_escorts(200, 3),
    "pa=mppi,ea=cem-100x3-1round": _mppi_pa_cem_escorts(100, 3),
    # second round (after the first: escorts on a few CEM iterations beside an MPPI PA fail
    # two to three times as often): Dec-CEM on every robot at 0.4 of its samples a step
    "cem-200x2": ("cem", {"solvers.cem.iterations": 2}),
    LEAN_TEAM: TEAMS[LEAN_TEAM],
    # fourth round (after the third: cem-100x4 keeps most of the gain, but at 1.79x the SE
    # step; its own paper cell fails more than Dec-CEM's): the PA at Dec-CEM's budget, only
    # the escorts leaner, at about 1.6x, 1.4x and 1.1x the SE step on the bench problem
    "cem-escorts-80": _cem(escort_samples=80),
    "cem-escorts-60": _cem(escort_samples=60),
    LEAN_ESCORTS: TEAMS[LEAN_ESCORTS],
    # fifth round (after the fourth's pick lost the gain on the judging environments: 4 elites
    # shrink an escort's distribution to 0.037 of the half-range by the end of a step, Dec-CEM's
    # 20 of 200 to 0.25, on 4 tuning environments): the escorts' elites kept at 10-20
    "cem-escorts-40x10": _cem(escort_samples=40, escort_elites=10),
    "cem-escorts-40x20": _cem(escort_samples=40, escort_elites=20),
    "cem-escorts-60x15": _cem(escort_samples=60, escort_elites=15),
    # sixth round (after the fifth: no leaner escort kept the gain): every escort sample ranked by
    # the paper's prediction, the detection-aware one only for the best few (at about 1.5x, 1.6x
    # and 1.9x the SE step on the bench problem)
    "cem-screen-10x5": _cem(escort_elites=5, detection_screen=10),
    "cem-screen-20x10": _cem(escort_elites=10, detection_screen=20),
    "cem-screen-40x20": _cem(escort_elites=20, detection_screen=40),
    # seventh round (after the sixth: an escort's reward varies far more with its paired joint
    # sample than with its own controls, so a few samples' ranking might be mostly that noise): every
    # own sample scored against the teammates' means, the escorts at 40 or 60 samples (about
    # 1.15x and 1.45x the SE step on the bench problem), and at Dec-CEM's 200 for reference
    "cem-escorts-40-means": _cem(others="mean", escort_samples=40),
    "cem-escorts-60-means": _cem(others="mean", escort_samples=60),
    "cem-means": _cem(others="mean"),
}
"""Teams tried with SE and 1 escort, paper and detection, on the tuning environments
(``--tune``), before any of them but the fast team ran on the judging ones.  A third
round (``--tune --envs 400 --teams dec-cem,cem-100x4``): the one team of the second that
kept the paper's failure rate and reach rate at 0.4 of Dec-CEM's samples, beside Dec-CEM,
on 400 tuning environments (60 cannot tell Dec-CEM's own 0.07 from its 0.13).  A fourth
(``--tune --envs 400 --teams cem-escorts-80,cem-escorts-60,cem-escorts-40``): the PA at
Dec-CEM's budget and only the escorts leaner.  The rule, fixed before its results were in: the cheapest of
the three whose detection cell fails significantly less than Dec-CEM's paper cell on the
same 400 environments (paired, p < 0.05), at most 0.03 more than Dec-CEM's detection cell,
and reaches the goal as often as Dec-CEM within 0.03.  A fifth (``--tune --envs 400 --teams
cem-escorts-40x10,cem-escorts-40x20,cem-escorts-60x15``), after the fourth's pick lost the
gain on the judging environments: the escorts' elites kept at 10-20, by the same rule (fewer
samples first, then the lower failure rate with the prediction).  A sixth (``--tune --envs 400
--teams cem-screen-10x5,cem-screen-20x10,cem-screen-40x20``): the escorts at Dec-CEM's 200
samples, ranked by the paper's prediction, the detection-aware one scored only for the best
10, 20 or 40 (``solvers.cem.detection_screen``), keeping 5, 10 or 20 of them.  The rule,
fixed before the round ran: the cheapest of the first two that passes round four's three
tests picks the team to judge; ``cem-screen-40x20`` (about 1.9x, dearer than the lean team)
is there only to tell whether screening keeps the gain at all, and is not a pick.  A seventh
(``--tune --envs 400 --teams cem-escorts-40-means,cem-escorts-60-means,cem-means``): every own
sample scored against the teammates' broadcast means (``solvers.cem.others = 'mean'``), the
escorts at 40 or 60 samples and, for reference, at Dec-CEM's 200.  The rule, fixed before the
round ran: the cheaper of the first two that passes round four's three tests picks the team
to judge; ``cem-means`` (about 3.5x) only tells whether the means keep the gain, and is not
a pick."""
TEAM_CELLS = ("se", ("paper", "detection", "both"))
"""The cheap teams' cells: method and variants, with 1-3 escorts on :data:`FULL_ENVS`."""


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=4, help="environments per cell (default: 4; --full for the study)")
    p.add_argument("--full", action="store_true",
                   help="400 environments with 1 escort, 200 with 2 and 3, 100 for the exact estimator")
    p.add_argument("--no-exact", action="store_true", help="leave out the exact-estimator cells")
    p.add_argument("--tune", action="store_true",
                   help=f"instead: the cheap teams tried (SE, 1 escort, paper and detection) on --envs environments "
                        f"of base_seed {TUNING_SEED}, not the judging ones")
    p.add_argument("--teams", type=lambda text: [t.strip() for t in text.split(",") if t.strip()], default=None,
                   metavar="T1,T2", help="with --tune: only these tuning teams (default: all)")
    p.add_argument("--mppi-weights", type=int, default=0, metavar="ENVS",
                   help="instead: the fast team's MPPI weights' effective sample size per role (SE, 1 escort, paper "
                        f"and detection) on ENVS environments of base_seed {TUNING_SEED}")
    p.add_argument("--leftover", type=int, default=0, metavar="ENVS",
                   help="instead: measure the mass a moment-matched miss leaves in the searched disc (SE, both, "
                        "1 escort) on ENVS environments")


def _cell_runs(base: Config, method: str, escorts: int, variant: str, estimator: str, envs: int,
               base_seed: int, team: str = DEC_CEM) -> list[RunSpec]:
    solver, fields = {**TUNING_TEAMS, **TEAMS}[team]  # (TUNING_TEAMS holds Dec-CEM's: no settings)
    axes: dict[str, list[Any]] = {"method": [method], "escorts": [escorts], "planner.estimator": [estimator],
                                  **{k: [v] for k, v in fields.items()},
                                  **{k: [v] for k, v in VARIANTS[variant].items()}}
    specs = Study(name=NAME, base=base, axes=axes, envs=envs, base_seed=base_seed, solver=solver).runs()
    for s in specs:
        s.tags.update(variant=variant, estimator=estimator)
        s.tags.pop("planner.estimator", None)
        if team != DEC_CEM:  # (the Dec-CEM cells' stored tags have no team: it is their default)
            s.tags["team"] = team
            for k in fields:
                s.tags.pop(k, None)
    return specs


def team_of(record: dict[str, Any]) -> str:
    """A record's team: its ``team`` tag, :data:`DEC_CEM` without one."""
    return record.get("tags", {}).get("team", DEC_CEM)


def runs(base: Config | None = None, envs: dict[int, int] | int = 4, exact_envs: int | None = 4,
         base_seed: int = 0) -> list[RunSpec]:
    """Every cell (see the module docstring), the cheap teams' included; ``envs`` per team
    size (or one number for all), ``exact_envs`` for the exact-estimator cells (None:
    none).  Interleaved environment by environment, so the cells share the machine's
    load: the one-escort cells first, then 2 and 3 escorts, then the exact estimator."""
    base = base or Config()
    per = envs if isinstance(envs, dict) else {b: envs for b in (1, 2, 3)}
    specs: list[RunSpec] = []
    for method in METHODS:
        for variant in VARIANTS:
            specs += _cell_runs(base, method, 1, variant, "closed", per[1], base_seed)
            for b in (2, 3):
                if variant in MULTI[method]:
                    specs += _cell_runs(base, method, b, variant, "closed", per[b], base_seed)
    method, variants = TEAM_CELLS
    for team in TEAMS:
        for variant in variants:
            for b in (1, 2, 3):
                specs += _cell_runs(base, method, b, variant, "closed", per[b], base_seed, team)
    if exact_envs:
        method, variants, _ = EXACT
        for variant in variants:
            specs += _cell_runs(base, method, 1, variant, "exact", exact_envs, base_seed)
    blind = Study(name=NAME, base=base, axes={"method": ["blind"]}, envs=max(per.values()), base_seed=base_seed).runs()
    for s in blind:
        s.tags.update(variant="paper", estimator="closed")
    specs += blind
    # the one-escort cells first (the target is there), then the larger teams, then the
    # exact estimator; within each, environment by environment (the cells share the load)
    return sorted(specs, key=lambda s: (s.tags["estimator"] == "exact", s.tags["escorts"] > 1, s.tags["env"],
                                        s.tags["escorts"]))


def tuning_runs(base: Config | None = None, envs: int = 60, teams=None) -> list[RunSpec]:
    """The :data:`TUNING_TEAMS` (or those of ``teams``) with SE and 1 escort, paper and
    detection, on ``envs`` environments of :data:`TUNING_SEED`, environment by environment."""
    teams = list(TUNING_TEAMS) if teams is None else list(teams)
    unknown = [t for t in teams if t not in TUNING_TEAMS]
    if unknown:
        from escortopt.params import ConfigError
        raise ConfigError(f"--teams: unknown team {unknown[0]!r}; the tuning teams are {', '.join(TUNING_TEAMS)}")
    specs = [s for team in teams for variant in ("paper", "detection")
             for s in _cell_runs(base or Config(), "se", 1, variant, "closed", envs, TUNING_SEED, team)]
    return sorted(specs, key=lambda s: s.tags["env"])


def _groups(records: list[dict[str, Any]]) -> dict[tuple[str, str, int, str, str], dict[int, dict]]:
    """(team, method, escorts, variant, estimator) -> {environment: record} of the runs that
    finished."""
    out: dict[tuple[str, str, int, str, str], dict[int, dict]] = {}
    for r in records:
        if r.get("status") == "ok":
            t = r["tags"]
            out.setdefault((team_of(r), t["method"], t["escorts"], t["variant"], t["estimator"]), {})[t["env"]] = r
    return out


def summarise(records: list[dict[str, Any]]) -> tuple[list[dict], list[dict]]:
    """Summary rows (team x method x team size x variant x estimator) and the paired tests
    (``reference``): against the same team's paper version of the method (same estimator
    and environments, ``paper``), against the best paper method of the team size
    (Dec-CEM, closed form, ``best``) and, for the cheap teams, against Dec-CEM with the
    same variant (``dec-cem``)."""
    groups = _groups(records)
    order = list(VARIANTS)
    summary: list[dict[str, Any]] = []
    for (team, method, escorts, variant, est), by_env in sorted(
            groups.items(), key=lambda g: (g[0][2], g[0][1] != "blind", g[0][0] != DEC_CEM, g[0][0], g[0][1],
                                           g[0][4], order.index(g[0][3]))):
        rs = list(by_env.values())
        n, fail, reach = len(rs), sum(r["collided"] for r in rs), sum(r["reached"] for r in rs)
        lo, hi = wilson(fail, n)
        r_lo, r_hi = wilson(reach, n)
        times = [r["plan_time_median_s"] for r in rs if r.get("plan_time_median_s") is not None]
        summary.append({"team": team, "method": method, "escorts": escorts, "variant": variant, "estimator": est,
                        "envs": n, "failures": fail, "failure_rate": fail / n, "failure_lo": lo, "failure_hi": hi,
                        "reach_rate": reach / n, "reach_lo": r_lo, "reach_hi": r_hi,
                        "plan_time_median_ms": 1e3 * statistics.median(times) if times else None})
    best: dict[int, str] = {}
    for b in sorted({r["escorts"] for r in summary if r["escorts"] > 0}):
        paper = [r for r in summary if r["escorts"] == b and r["variant"] == "paper" and r["estimator"] == "closed"
                 and r["team"] == DEC_CEM]
        if paper:
            best[b] = min(paper, key=lambda r: (r["failure_rate"], r["method"]))["method"]
    pairs = []

    def pair(cell, reference, against, ref):
        team, method, escorts, variant, est = cell
        pairs.append({"team": team, "method": method, "escorts": escorts, "variant": variant, "estimator": est,
                      "reference": reference, "against": against, **paired_failures(ref, groups[cell])})

    for cell in groups:
        team, method, escorts, variant, est = cell
        if method == "blind":
            continue
        suffix = "" if team == DEC_CEM else f", {team}"
        ref = groups.get((team, method, escorts, "paper", est))
        if variant != "paper" and ref:
            pair(cell, "paper", f"{method} paper ({est}{suffix})", ref)
        top = best.get(escorts)
        ref = groups.get((DEC_CEM, top, escorts, "paper", "closed")) if top else None
        if ref and cell != (DEC_CEM, top, escorts, "paper", "closed"):
            pair(cell, "best", f"best paper method ({top})", ref)
        ref = groups.get((DEC_CEM, method, escorts, variant, est))
        if team != DEC_CEM and ref:
            pair(cell, DEC_CEM, f"{method} {variant} ({est}, {DEC_CEM})", ref)
    kinds = ("paper", "best", DEC_CEM)
    pairs.sort(key=lambda r: (r["escorts"], r["team"] != DEC_CEM, r["team"], kinds.index(r["reference"]), r["against"],
                              r["method"], r["estimator"], order.index(r["variant"])))
    return summary, pairs


def _team_label(team: str) -> str:
    return "Dec-CEM" if team == DEC_CEM else team


def format_tables(summary, pairs) -> str:
    """The README's tables: outcomes per cell, then the paired tests."""
    lines = markdown_table(
        ["escorts", "team", "method", "variant", "estimator", "envs", "failure rate [95% CI]", "reach rate [95% CI]",
         "planning time per robot-step"],
        [[r["escorts"], _team_label(r["team"]), r["method"], r["variant"], r["estimator"], r["envs"],
          rate_ci(r, "failure"), rate_ci(r, "reach"),
          f"{r['plan_time_median_ms']:.1f} ms" if r["plan_time_median_ms"] else "-"]
         for r in summary])
    lines += ["", *markdown_table(
        ["escorts", "team", "cell", "against", "envs", "reference failed", "cell failed", "only reference",
         "only cell", "McNemar p"],
        [[r["escorts"], _team_label(r["team"]), f"{r['method']} {r['variant']} ({r['estimator']})", r["against"],
          r["envs"], r["ref_failures"], r["failures"], r["only_ref_failed"], r["only_cell_failed"],
          f"{r['p_mcnemar']:.3g}"]
         for r in pairs])]
    return "\n".join(lines)


def against_fig3(records: list[dict[str, Any]], fig3: list[dict[str, Any]]) -> dict[str, int]:
    """The paper cells (Dec-CEM, closed form) of this study on the environments the Fig. 3
    store also ran: every stored outcome field compared bit for bit
    (:func:`studies.rerun.compare`) -- the proof that the new options, off, leave the
    paper's planner as it was."""
    from .rerun import compare

    theirs = {(r["tags"]["method"], r["tags"]["escorts"], r["tags"]["env"]): r for r in fig3 if r.get("status") == "ok"}
    same = differ = 0
    for r in records:
        t = r.get("tags", {})
        if (r.get("status") != "ok" or t.get("variant") != "paper" or t.get("estimator") != "closed"
                or team_of(r) != DEC_CEM):
            continue
        other = theirs.get((t["method"], t["escorts"], t["env"]))
        if other is None:
            continue
        if compare(other, r):
            differ += 1
        else:
            same += 1
    return {"compared": same + differ, "identical": same, "different": differ}


COMPACT_LEGEND = ("failure rate [95% CI] (McNemar p against the same team's paper version of the method; [against "
                  "the best paper method at that team size]; {against Dec-CEM with the same variant})")
"""What :func:`compact_table`'s brackets mean."""


def compact_table(summary, pairs) -> str:
    """The README's table: per team size, team, method and estimator, each variant's
    failure rate [95% CI] with its McNemar p against the same team's paper version of the
    method (in brackets, against the best paper method of the team size; in braces, for
    the cheap teams, against Dec-CEM with the same variant)."""
    p_vs: dict[tuple, dict[str, float]] = {}
    for r in pairs:
        p_vs.setdefault((r["escorts"], r["team"], r["method"], r["variant"], r["estimator"]), {})[
            r["reference"]] = r["p_mcnemar"]
    rows = []
    for key in sorted({(r["escorts"], r["team"], r["method"], r["estimator"]) for r in summary
                       if r["method"] != "blind"}, key=lambda k: (k[0], k[1] != DEC_CEM, k[1], k[3], k[2])):
        b, team, method, est = key
        cells = []
        for v in VARIANTS:
            row = next((r for r in summary if (r["escorts"], r["team"], r["method"], r["estimator"], r["variant"]) ==
                        (b, team, method, est, v)), None)
            if row is None:
                cells.append("")
                continue
            p = p_vs.get((b, team, method, v, est), {})
            tail = []
            if "paper" in p:
                tail.append(f"p {p['paper']:.2g}")
            if "best" in p:
                tail.append(f"[{p['best']:.2g}]")
            if DEC_CEM in p:
                tail.append(f"{{{p[DEC_CEM]:.2g}}}")
            cells.append(f"{rate_ci(row, 'failure')}" + (f" ({', '.join(tail)})" if tail else ""))
        n = next(r["envs"] for r in summary if (r["escorts"], r["team"], r["method"], r["estimator"]) == key)
        rows.append([b, _team_label(team), method, est, n, *cells])
    return "\n".join(markdown_table(["escorts", "team", "method", "estimator", "envs", *VARIANTS], rows))


def mppi_effective_samples(envs: int = 10, base_seed: int = TUNING_SEED, base: Config | None = None) -> list[dict]:
    """How much the fast team's MPPI weighs its samples unevenly, per role: the effective
    sample size ``1 / sum w_k^2`` of every plan's last iteration (``effective_samples`` of its
    stats; 200 is an unweighted mean), over SE episodes with 1 escort, paper and detection,
    on ``envs`` environments of ``base_seed`` (the tuning ones by default)."""
    import numpy as np

    from escortopt.simulation import run_episode
    from solvers import DecentralisedTeam

    rows = []
    for variant in ("paper", "detection"):
        per_role: dict[str, list[float]] = {"pa": [], "escort": []}
        for spec in _cell_runs(base or Config(), "se", 1, variant, "closed", envs, base_seed, FAST_TEAM):
            cfg = Config.from_dict(spec.config)  # the cell's episode, as the study runs it
            result = run_episode(cfg, DecentralisedTeam(spec.solver))
            for step in result.plan_stats:
                for robot, st in enumerate(step):
                    if np.isfinite(st.get("effective_samples", np.nan)):
                        per_role["pa" if robot == 0 else "escort"].append(st["effective_samples"])
        for role, values in per_role.items():
            rows.append({"team": FAST_TEAM, "variant": variant, "role": role, "plans": len(values),
                         "samples": int(cfg.solvers.mppi.samples),
                         "effective_median": float(np.median(values)) if values else float("nan"),
                         "effective_q10": float(np.quantile(values, 0.1)) if values else float("nan")})
    return rows


def leftover_masses(envs: int = 10, base_seed: int = 0, method: str = "se", escorts: int = 1,
                    variant: str = "both", base: Config | None = None) -> dict[str, Any]:
    """How much a moment-matched miss leaves inside the disc just searched (issue 13's
    question whether a Gaussian mixture per object is needed).  Episodes of ``variant``
    (negative information on) run on ``envs`` environments; every miss update is wrapped
    to measure, for each object it updates, the mass of the matched Gaussian inside the
    disc (``detection.disc_mass``), against the exact posterior's ``(1 - p_D) P / Z``.
    Only updates of objects with at least 5% of their mass in the disc before the miss
    are counted (a far disc leaves nothing to discuss).  Returns the distribution."""
    import numpy as np

    import escortopt.detection as det
    from escortopt.simulation import run_episode
    from solvers import DecentralisedTeam

    cfg = (base or Config()).replace(method=method, escorts=escorts)
    for name, value in VARIANTS[variant].items():
        cfg = set_field(cfg, name, value)
    if not cfg.belief.negative_information:
        raise ValueError(f"variant {variant!r} has no negative information")
    before, after, exact = [], [], []
    original = det.miss_update

    def measured(mu, S, c, R, p_D=1.0):
        mean, cov = original(mu, S, c, R, p_D)
        mass0 = det.disc_mass(mu, S, c, R)
        big = mass0 >= 0.05
        if np.any(big):
            before.extend(np.atleast_1d(mass0)[big])
            after.extend(np.atleast_1d(det.disc_mass(mean[big], cov[big], c, R)))
            exact.extend(np.atleast_1d((1 - p_D) * mass0[big] / (1 - p_D * mass0[big])))
        return mean, cov

    det.miss_update = measured
    try:
        for e in range(envs):
            run_episode(cfg.replace(seed=env_seed(base_seed, e)), DecentralisedTeam("cem"))
    finally:
        det.miss_update = original
    left, ex = np.array(after), np.array(exact)
    q = (lambda a, p: float(np.quantile(a, p)) if len(a) else float("nan"))  # noqa: E731
    return {"envs": envs, "variant": variant, "method": method, "escorts": escorts, "updates": len(left),
            "mass_before_median": q(np.array(before), 0.5), "leftover_median": q(left, 0.5),
            "leftover_q90": q(left, 0.9), "leftover_max": q(left, 1.0), "exact_posterior_max": q(ex, 1.0)}


def _check_modes(args) -> None:
    """The command's modes (the sweep, ``--tune``, ``--mppi-weights``, ``--leftover``) one at
    a time, with only their own options: a ConfigError before any work otherwise."""
    from escortopt.params import ConfigError

    modes = [flag for flag, on in (("--tune", args.tune), ("--mppi-weights", args.mppi_weights),
                                   ("--leftover", args.leftover)) if on]
    if len(modes) > 1:
        raise ConfigError(f"{modes[0]} and {modes[1]} are separate runs: give one of them")
    if args.teams is not None and not args.tune:
        raise ConfigError("--teams chooses among the tuning teams: it needs --tune")
    if modes and (args.full or args.no_exact):
        flag = "--full" if args.full else "--no-exact"
        size = "--envs" if modes[0] == "--tune" else "its ENVS"
        raise ConfigError(f"{flag} is the judging sweep's: {modes[0]} runs on {size} environments without it")


def run(args) -> int:
    """``escortopt study search``: the sweep, its tables and the figure."""
    from .figures import draw_search

    _check_modes(args)
    base = load_config(args.config)
    if args.leftover:
        row = leftover_masses(args.leftover, args.base_seed, base=base)
        write_csv([row], Path(args.out) / "leftover.csv")
        print(", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
        return 0
    if args.mppi_weights:
        rows = mppi_effective_samples(args.mppi_weights, base=base)
        print("\n".join(markdown_table(["team", "variant", "role", "plans", "samples", "effective samples (median)",
                                        "10th percentile"],
                                       [[r["team"], r["variant"], r["role"], r["plans"], r["samples"],
                                         f"{r['effective_median']:.1f}", f"{r['effective_q10']:.1f}"] for r in rows])))
        return 0
    if args.full:
        envs: dict[int, int] | int = dict(FULL_ENVS)
        exact = None if args.no_exact else EXACT[2]
    else:
        if args.envs < 1:
            from escortopt.params import ConfigError
            raise ConfigError(f"envs must be an integer >= 1, got {args.envs}")
        envs, exact = args.envs, None if args.no_exact else args.envs
    specs = tuning_runs(base, args.envs, args.teams) if args.tune else runs(base, envs, exact, args.base_seed)
    out = Path(args.out)
    with open_store(args, NAME) as store:
        records = list(run_specs(args, specs, store).values())
    summary, pairs = summarise(records)
    write_csv(summary, out / "summary.csv")
    write_csv(pairs, out / "pairwise.csv")
    write_csv([flatten(r) for r in records], out / "runs.csv")
    png = draw_search(summary, out / "search.png")
    print(format_tables(summary, pairs))
    print(f"\n{COMPACT_LEGEND}")
    print(compact_table(summary, pairs))
    print(f"wrote {out / 'summary.csv'}, {out / 'pairwise.csv'}, {png}")
    return 0

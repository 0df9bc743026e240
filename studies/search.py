"""``escortopt study search``: escorts that search.

The paper's escorts predict a measurement only where a planned pose is within range of
an object's belief MEAN, and a look that finds nothing changes nothing.  This study
crosses the two ideas with the paper's methods, on the Fig. 3 environments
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
  Dec-CEM's planning time), SE in the paper, detection and both variants with
  1-3 escorts on the same environments (the safer planner at the paper's price).
  Its settings were fixed in the samplers study from a tuning run on other environments
  (``base_seed`` 1) and the variants' here before its cells ran; it is paired against its
  own paper variant, against the best paper method and against Dec-CEM with the same
  variant.  Its escorts turned out all but blind to their reward: MPPI weighs a sample by
  ``exp(reward / lambda)`` with lambda = 1 nat, and an escort's SE rewards over its 200
  samples span about 1.5 nats (the PA's about 25), so the weights' effective sample size
  is about 184 of 200 and the plan is nearly the samples' plain mean;
* **cheaper teams whose escorts do look at their reward**, sought on other environments
  (``--tune``: SE with 1 escort, paper and detection, on ``base_seed`` 1) in tuning rounds,
  each a data file of ``studies/search_rounds/`` (:data:`TUNING_ROUNDS`: its question, its
  teams and their settings, its environments, the rule it was judged by and what it found;
  ``--tune --round N`` runs round N);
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
import sys
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from escortopt.params import Config, ConfigError, load_config

from .runner import Outputs, Plan, run_study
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
rounds): the team tuning round 3 kept (:data:`TUNING_ROUNDS`), fixed before its cells ran on
the judging environments."""
LEAN_ESCORTS = "cem-escorts-40"
"""Dec-CEM with the PA at its defaults and the escorts at 40 samples (4 elites, 5
iterations a round, 2 rounds; ``solvers.cem.escort_samples``): the team tuning round 4's
rule picked (:data:`TUNING_ROUNDS`), fixed before its cells ran on the judging
environments."""
TUNING_SEED = 1
"""``base_seed`` of the tuning environments (``--tune``): not the ones that judge."""


@dataclass(frozen=True)
class TuningRound:
    """One tuning round, as its data file (``studies/search_rounds/round-N.toml``) states it."""

    number: int
    question: str
    """What the round asked (and what led to it)."""
    envs: int
    """Tuning environments per team (``base_seed`` :data:`TUNING_SEED`)."""
    teams: tuple[str, ...]
    """The round's teams, in the order they run."""
    new: dict[str, tuple[str, dict[str, Any]]]
    """The teams first tried in this round: name -> (solver of every robot or per role, the
    settings that differ from the config's, in the order they are set)."""
    rule: str = ""
    """How the round's pick was judged, where a rule was fixed before its results."""
    found: str = ""
    """What the round found."""
    retired: str | None = None
    """The git tag where a round whose settings are retired still runs (None: it runs here)."""


_ROUND_KEYS = {"question", "envs", "teams", "new", "rule", "found", "retired"}


def _team(name: str, entry: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """A round file's team: a cell of the samplers study (``samplers_cell``), or a solver and
    its settings."""
    if set(entry) == {"samplers_cell"}:
        return SAMPLER_CELLS[entry["samplers_cell"]]
    if set(entry) != {"solver", "settings"}:
        raise ValueError(f"tuning team {name!r}: give samplers_cell, or solver and settings; got {sorted(entry)}")
    return (entry["solver"], dict(entry["settings"]))


def load_rounds() -> tuple[TuningRound, ...]:
    """The tuning rounds of ``studies/search_rounds/``, in order."""
    files = [f for f in resources.files(__package__).joinpath("search_rounds").iterdir()
             if f.name.startswith("round-") and f.name.endswith(".toml")]
    rounds = []
    for f in sorted(files, key=lambda f: int(f.name[len("round-"):-len(".toml")])):
        data = tomllib.loads(f.read_text(encoding="utf-8"))
        if not _ROUND_KEYS >= set(data) >= {"question", "envs", "teams"}:
            raise ValueError(f"{f.name}: fields {sorted(data)}; expected {sorted(_ROUND_KEYS)}")
        new = {name: _team(name, entry) for name, entry in data.get("new", {}).items()}
        rounds.append(TuningRound(int(f.name[len("round-"):-len(".toml")]), data["question"], data["envs"],
                                  tuple(data["teams"]), new, data.get("rule", ""), data.get("found", ""),
                                  data.get("retired")))
    return tuple(rounds)


TUNING_ROUNDS = load_rounds()
"""The tuning rounds (``--tune``), each tried with SE and 1 escort, paper and detection, on
the tuning environments before any of its teams ran on the judging ones."""
TUNING_TEAMS: dict[str, tuple[str, dict[str, Any]]] = {
    name: team for r in TUNING_ROUNDS if r.retired is None for name, team in r.new.items()}
"""The teams of the tuning rounds that run at this version: name -> (solver, settings)."""
RETIRED_TEAMS: dict[str, TuningRound] = {name: r for r in TUNING_ROUNDS if r.retired for name in r.new}
"""The teams of the retired rounds (their settings run only at the round's git tag)."""
TEAMS: dict[str, tuple[str, dict[str, Any]]] = {
    FAST_TEAM: SAMPLER_CELLS[FAST_TEAM],
    LEAN_TEAM: TUNING_TEAMS[LEAN_TEAM],
    LEAN_ESCORTS: TUNING_TEAMS[LEAN_ESCORTS],
}
"""The cheap teams beside Dec-CEM: name -> (solver of every robot or per role, the settings
that differ from the config's)."""
TEAM_CELLS = ("se", ("paper", "detection", "both"))
"""The cheap teams' cells: method and variants, with 1-3 escorts on :data:`FULL_ENVS`."""


def add_arguments(p) -> None:
    p.add_argument("--envs", type=int, default=None,
                   help="environments per cell (default: 4, with --round the round's; --full for the study)")
    p.add_argument("--full", action="store_true",
                   help="400 environments with 1 escort, 200 with 2 and 3, 100 for the exact estimator")
    p.add_argument("--no-exact", action="store_true", help="leave out the exact-estimator cells")
    p.add_argument("--tune", action="store_true",
                   help=f"instead: the cheap teams tried (SE, 1 escort, paper and detection) on --envs environments "
                        f"of base_seed {TUNING_SEED}, not the judging ones")
    p.add_argument("--teams", type=lambda text: [t.strip() for t in text.split(",") if t.strip()], default=None,
                   metavar="T1,T2", help="with --tune: only these tuning teams (default: all)")
    p.add_argument("--round", type=int, default=None, metavar="N",
                   help="with --tune: tuning round N's teams on its environments (studies/search_rounds/round-N.toml)")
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
    if unknown and unknown[0] in RETIRED_TEAMS:
        r = RETIRED_TEAMS[unknown[0]]
        raise ConfigError(f"--teams: {unknown[0]!r} is a team of tuning round {r.number}, retired (it made the escorts "
                          f"less safe than the paper's planner): re-run it at git tag {r.retired}")
    if unknown:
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
    (:func:`escortopt.studies.rerun.compare`) -- the proof that the new options, off, leave the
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
    from escortopt.solvers import DecentralisedTeam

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
    """How much a moment-matched miss leaves inside the disc just searched (the
    question whether a Gaussian mixture per object is needed).  Episodes of ``variant``
    (negative information on) run on ``envs`` environments; every miss update is wrapped
    to measure, for each object it updates, the mass of the matched Gaussian inside the
    disc (``detection.disc_mass``), against the exact posterior's ``(1 - p_D) P / Z``.
    Only updates of objects with at least 5% of their mass in the disc before the miss
    are counted (a far disc leaves nothing to discuss).  Returns the distribution."""
    import numpy as np

    import escortopt.detection as det
    from escortopt.simulation import run_episode
    from escortopt.solvers import DecentralisedTeam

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


def tuning_round(number: int) -> TuningRound:
    """Tuning round ``number`` (``--tune --round``); a ConfigError for one that does not run here."""
    r = next((r for r in TUNING_ROUNDS if r.number == number), None)
    if r is None:
        raise ConfigError(f"--round: no tuning round {number}; the rounds are "
                          f"{', '.join(str(r.number) for r in TUNING_ROUNDS)}")
    if r.retired:
        raise ConfigError(f"--round: tuning round {number} is retired (it made the escorts less safe than the paper's "
                          f"planner): re-run it at git tag {r.retired}")
    return r


def _check_modes(args) -> None:
    """The command's modes (the sweep, ``--tune``, ``--mppi-weights``, ``--leftover``) one at
    a time, with only their own options: a ConfigError before any work otherwise."""
    modes = [flag for flag, on in (("--tune", args.tune), ("--mppi-weights", args.mppi_weights),
                                   ("--leftover", args.leftover)) if on]
    if len(modes) > 1:
        raise ConfigError(f"{modes[0]} and {modes[1]} are separate runs: give one of them")
    for flag, value in (("--teams", args.teams), ("--round", args.round)):
        if value is not None and not args.tune:
            raise ConfigError(f"{flag} chooses among the tuning teams: it needs --tune")
    if args.round is not None:
        tuning_round(args.round)
        if args.teams is not None or args.envs is not None:
            flag = "--teams" if args.teams is not None else "--envs"
            raise ConfigError(f"{flag} is the round's: --round {args.round} runs its teams on its environments")
    if modes and (args.full or args.no_exact):
        flag = "--full" if args.full else "--no-exact"
        size = "--envs" if modes[0] == "--tune" else "its ENVS"
        raise ConfigError(f"{flag} is the judging sweep's: {modes[0]} runs on {size} environments without it")


SEARCH_HATCH = {"paper": "", "detection": "//", "negative": "..", "both": "xx"}
SEARCH_TEAMS = {FAST_TEAM: ("fast team", "tab:cyan"), LEAN_TEAM: ("lean team", "tab:olive"),
                LEAN_ESCORTS: ("lean escorts", "tab:brown")}
"""The search study's teams beside Dec-CEM: team -> (label, colour); another team is
labelled with its name, in grey."""


def _search_groups(rows: list[dict[str, Any]]) -> list[tuple[str, str, str, list[dict[str, Any]]]]:
    """One panel's bar groups of :func:`draw_search`, in order: (method, estimator, team,
    its cells in :data:`VARIANTS` order), Dec-CEM's first, groups without cells left out."""
    present = {r.get("team", "dec-cem") for r in rows} - {"dec-cem"}
    teams = [t for t in SEARCH_TEAMS if t in present] + sorted(present - set(SEARCH_TEAMS))
    groups = [(m, est, "dec-cem") for m in ("se", "si", "mi-ucb") for est in ("closed", "exact")]
    groups += [(m, "closed", team) for team in teams for m in ("se", "si", "mi-ucb")]
    out = []
    for method, est, team in groups:
        cells = [r for v in VARIANTS for r in rows if r["method"] == method and r["estimator"] == est
                 and r["variant"] == v and r.get("team", "dec-cem") == team]
        if cells:
            out.append((method, est, team, cells))
    return out


def draw_search(summary: list[dict[str, Any]], path) -> Path:
    """Failure rate with 95% intervals per team size (one panel each): for every method its
    variants side by side (closed form; the exact-estimator cells, where run, as open
    bars after them; then the other teams' cells in their colours, :data:`SEARCH_TEAMS`),
    blind as a dashed line.  Drawn as :mod:`escortopt.studies.figures` draws (and writes) its figures."""
    import numpy as np
    from matplotlib.figure import Figure

    from escortopt.methods import METHOD_STYLE

    from .figures import save_figure

    sizes = sorted({r["escorts"] for r in summary if r["escorts"] > 0})
    panels = {b: _search_groups([r for r in summary if r["escorts"] == b]) for b in sizes}
    # each panel as wide as its bars (a bar about 0.21 in: the labels of the teams need the 1-escort panel wider)
    widths = [max(sum(len(cells) + 0.6 for *_, cells in panels[b]), 6.0) for b in sizes] or [1.0]
    fig = Figure(figsize=(max(0.21 * sum(widths) + 1.2, 4.6), 4.4))
    axes = np.atleast_1d(fig.subplots(1, max(len(sizes), 1), sharey=True, gridspec_kw={"width_ratios": widths}))
    blind = [r for r in summary if r["method"] == "blind"]
    for ax, b in zip(axes, sizes, strict=False):
        rows = [r for r in summary if r["escorts"] == b]
        x, labels, ticks = 0.0, [], []
        for method, est, team, cells in panels[b]:
            start = x
            label, color = ((METHOD_STYLE[method][0], METHOD_STYLE[method][1]) if team == "dec-cem" else
                            SEARCH_TEAMS.get(team, (team, "tab:gray")))
            for r in cells:
                y = r["failure_rate"]
                err = [[y - r["failure_lo"]], [r["failure_hi"] - y]]
                ax.bar(x, y, width=0.8, color=color if est == "closed" else "white", edgecolor=color,
                       hatch=SEARCH_HATCH[r["variant"]], alpha=0.85 if est == "closed" else 1.0,
                       label=r["variant"] if (b == sizes[0] and (method, est, team) == ("se", "closed", "dec-cem"))
                       else None)
                ax.errorbar(x, y, yerr=err, color="black", capsize=2, lw=0.8)
                x += 1
            ticks.append((start + x - 1) / 2)
            labels.append(METHOD_STYLE[method][0] + (" exact" if est == "exact" else "")
                          + ("" if team == "dec-cem" else f"\n{label}"))
            x += 0.6
        if blind:
            ax.axhline(blind[0]["failure_rate"], color="grey", ls="--", lw=1, label="blind" if b == sizes[0] else None)
        ax.set_xticks(ticks)
        ax.set_xticklabels(labels, fontsize=8)
        n = sorted({r["envs"] for r in rows})
        ax.set_title(f"{b} escort{'s' if b > 1 else ''} ({'/'.join(map(str, n))} environments)")
    axes[0].set_ylabel("PA failure rate (95% CI)")
    if len(sizes):
        axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Escorts that search: detection-aware prediction and negative information")
    fig.tight_layout()
    return save_figure(fig, path)


def plan(args) -> Plan:
    """The sweep of ``escortopt study search``: the judging cells, or with ``--tune`` (and
    ``--round``) the tuning teams."""
    base = load_config(args.config)
    n = 4 if args.envs is None else args.envs
    if args.full:
        envs: dict[int, int] | int = dict(FULL_ENVS)
        exact = None if args.no_exact else EXACT[2]
    else:
        if n < 1:
            raise ConfigError(f"envs must be an integer >= 1, got {n}")
        envs, exact = n, None if args.no_exact else n
    if args.round is not None:
        r = tuning_round(args.round)
        specs = tuning_runs(base, r.envs, r.teams)
    elif args.tune:
        specs = tuning_runs(base, n, args.teams)
    else:
        specs = runs(base, envs, exact, args.base_seed)
    return Plan(specs)


def outputs(args, plan: Plan, records: list[dict[str, Any]]) -> Outputs:
    """The summary, the paired tests and every run (CSV), the tables printed (the compact
    one too) and the figure."""
    summary, pairs = summarise(records)
    return Outputs(csvs={"summary.csv": summary, "pairwise.csv": pairs, "runs.csv": [flatten(r) for r in records]},
                   figure=lambda path: draw_search(summary, path),
                   printed=[format_tables(summary, pairs), f"\n{COMPACT_LEGEND}", compact_table(summary, pairs)],
                   wrote=["summary.csv", "pairwise.csv"])


def run(args) -> int:
    """``escortopt study search``: the sweep (:func:`escortopt.studies.runner.run_study`), or one of
    the measurements that are not sweeps (``--leftover``, ``--mppi-weights``: no store)."""
    _check_modes(args)
    if args.leftover:
        row = leftover_masses(args.leftover, args.base_seed, base=load_config(args.config))
        write_csv([row], Path(args.out) / "leftover.csv")
        print(", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
        return 0
    if args.mppi_weights:
        rows = mppi_effective_samples(args.mppi_weights, base=load_config(args.config))
        print("\n".join(markdown_table(["team", "variant", "role", "plans", "samples", "effective samples (median)",
                                        "10th percentile"],
                                       [[r["team"], r["variant"], r["role"], r["plans"], r["samples"],
                                         f"{r['effective_median']:.1f}", f"{r['effective_q10']:.1f}"] for r in rows])))
        return 0
    return run_study(sys.modules[__name__], args)

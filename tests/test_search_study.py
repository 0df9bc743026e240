"""``escortopt study search``: its cells, its pairing, its tables, its figure."""

import pytest

from escortopt.params import ConfigError
from escortopt.studies import cli, search
from escortopt.studies.store import ResultStore

TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 4.0\n')


def test_cells_are_the_issues_grid():
    specs = search.runs(envs={1: 3, 2: 2, 3: 2}, exact_envs=1)
    fast = [s for s in specs if search.team_of({"tags": s.tags}) == search.FAST_TEAM]
    specs = [s for s in specs if "team" not in s.tags]
    cells = {(s.tags["method"], s.tags["escorts"], s.tags["variant"], s.tags["estimator"]) for s in specs}
    one = {c for c in cells if c[1] == 1 and c[3] == "closed"}
    assert one == {(m, 1, v, "closed") for m in search.METHODS for v in search.VARIANTS}
    assert {c for c in cells if c[1] == 2} == {("se", 2, v, "closed") for v in search.VARIANTS} | {
        ("si", 2, "paper", "closed"), ("mi-ucb", 2, "paper", "closed")}
    assert {c for c in cells if c[3] == "exact"} == {("se", 1, v, "exact") for v in ("paper", "detection", "both")}
    assert ("blind", 0, "paper", "closed") in cells
    by = {}
    for s in specs:
        by.setdefault((s.tags["method"], s.tags["escorts"], s.tags["variant"], s.tags["estimator"]), []).append(s)
    assert len(by[("se", 1, "both", "closed")]) == 3 and len(by[("se", 3, "paper", "closed")]) == 2
    # the variants set exactly their fields; the environments are the same in every cell
    both = by[("se", 1, "both", "closed")][0].config
    assert both["planner"]["prediction"] == "detection" and both["belief"]["negative_information"] is True
    paper = by[("se", 1, "paper", "closed")][0].config
    assert paper["planner"]["prediction"] == "mean" and paper["belief"]["negative_information"] is False
    assert [s.config["seed"] for s in by[("se", 1, "both", "closed")]] == [
        s.config["seed"] for s in by[("mi-ucb", 1, "paper", "closed")]]
    # the one-escort cells come first, the exact ones last
    kinds = [(s.tags["estimator"] == "exact", s.tags["escorts"] > 1) for s in specs]
    assert kinds == sorted(kinds)
    # the fast team: the samplers study's cell as it fixed it, SE in three variants, 1-3 escorts,
    # on the same environments; its settings are not tags (the team names them)
    assert {(s.tags["method"], s.tags["escorts"], s.tags["variant"]) for s in fast} == {
        ("se", b, v) for b in (1, 2, 3) for v in ("paper", "detection", "both")}
    assert len(fast) == 3 * (3 + 2 + 2) and {s.solver for s in fast} == {"mppi"}
    one = [s for s in fast if s.tags["escorts"] == 1 and s.tags["variant"] == "both"]
    cfg = one[0].config
    assert (cfg["solvers"]["mppi"]["samples"], cfg["solvers"]["mppi"]["iterations"], cfg["planner"]["rounds"]) == (
        200, 1, 1)
    assert cfg["planner"]["prediction"] == "detection" and cfg["belief"]["negative_information"] is True
    assert [s.config["seed"] for s in one] == [s.config["seed"] for s in by[("se", 1, "both", "closed")]]
    assert set(one[0].tags) == set(by[("se", 1, "both", "closed")][0].tags) | {"team"}
    # the lean team: Dec-CEM at 0.4 of its samples, the same cells
    lean = [s for s in search.runs(envs={1: 3, 2: 2, 3: 2}, exact_envs=1)
            if search.team_of({"tags": s.tags}) == search.LEAN_TEAM]
    assert len(lean) == len(fast) and {s.solver for s in lean} == {"cem"}
    c = lean[0].config["solvers"]["cem"]
    assert (c["samples"], c["elites"], c["iterations"], lean[0].config["planner"]["rounds"]) == (100, 10, 4, 2)
    # the lean escorts: the PA at Dec-CEM's defaults, the escorts at 40 samples, the same cells
    escorts = [s for s in search.runs(envs={1: 3, 2: 2, 3: 2}, exact_envs=1)
               if search.team_of({"tags": s.tags}) == search.LEAN_ESCORTS]
    assert len(escorts) == len(fast) and {s.solver for s in escorts} == {"cem"}
    c = escorts[0].config["solvers"]["cem"]
    assert (c["samples"], c["elites"], c["iterations"], c["escort_samples"], c["escort_elites"]) == (
        200, 20, 5, 40, None)
    from escortopt.params import Config

    assert Config.from_dict(escorts[0].config).solvers.cem.budget(True) == (40, 4)
    assert [s.config["seed"] for s in escorts if s.tags["escorts"] == 1 and s.tags["variant"] == "both"] == [
        s.config["seed"] for s in by[("se", 1, "both", "closed")]]


def _rec(method, b, variant, env, collided, est="closed", team=None):
    tags = {"method": method, "escorts": b, "variant": variant, "estimator": est, "env": env}
    return {"status": "ok", "tags": {**tags, **({"team": team} if team else {})}, "collided": collided,
            "reached": not collided, "plan_time_median_s": 0.01}


def test_pairs_against_the_papers_method_and_the_best_paper_method():
    recs = [_rec("se", 1, "paper", e, e < 4) for e in range(10)]
    recs += [_rec("si", 1, "paper", e, e < 2) for e in range(10)]  # the best paper method: SI
    recs += [_rec("se", 1, "both", e, e == 9) for e in range(10)]
    summary, pairs = search.summarise(recs)
    rows = {(r["method"], r["variant"]): r for r in summary}
    assert rows[("si", "paper")]["failure_rate"] == 0.2 and rows[("se", "both")]["failures"] == 1
    got = {(r["method"], r["variant"], r["against"]): r for r in pairs}
    vs_paper = got[("se", "both", "se paper (closed)")]
    assert (vs_paper["only_ref_failed"], vs_paper["only_cell_failed"]) == (4, 1)
    vs_best = got[("se", "both", "best paper method (si)")]
    assert (vs_best["only_ref_failed"], vs_best["only_cell_failed"]) == (2, 1)
    assert ("si", "paper", "best paper method (si)") not in got  # not against itself
    assert "0.10 [" in search.compact_table(summary, pairs)
    assert {r["team"] for r in summary} == {search.DEC_CEM}


def test_the_fast_team_is_paired_with_its_own_paper_cell_the_best_paper_method_and_dec_cem():
    fast = search.FAST_TEAM
    recs = [_rec("se", 1, "paper", e, e < 4) for e in range(10)]
    recs += [_rec("si", 1, "paper", e, e < 2) for e in range(10)]
    recs += [_rec("se", 1, "detection", e, e < 1) for e in range(10)]
    recs += [_rec("se", 1, "paper", e, e < 5, team=fast) for e in range(10)]
    recs += [_rec("se", 1, "detection", e, e in (0, 8), team=fast) for e in range(10)]
    summary, pairs = search.summarise(recs)
    rows = {(r["team"], r["variant"]): r for r in summary if r["method"] == "se"}
    assert rows[(fast, "paper")]["failures"] == 5 and rows[(search.DEC_CEM, "paper")]["failures"] == 4
    got = {(r["team"], r["variant"], r["reference"]): r for r in pairs}
    own = got[(fast, "detection", "paper")]  # its own paper cell, not Dec-CEM's
    assert (own["ref_failures"], own["only_ref_failed"], own["only_cell_failed"]) == (5, 4, 1)
    best = got[(fast, "detection", "best")]
    assert (best["ref_failures"], best["only_cell_failed"]) == (2, 1) and best["against"] == "best paper method (si)"
    same = got[(fast, "detection", search.DEC_CEM)]
    assert (same["ref_failures"], same["only_ref_failed"], same["only_cell_failed"]) == (1, 0, 1)
    assert (search.DEC_CEM, "detection", search.DEC_CEM) not in got  # Dec-CEM is not paired with itself
    table = search.compact_table(summary, pairs)
    assert f"| 1 | {fast} | se | closed | 10 | 0.50 [" in table and "{1}" in table
    assert "| 1 | Dec-CEM | se | closed |" in table


def test_the_command_runs_stores_and_draws(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "search"
    assert cli.main(["study", "search", "--envs", "1", "--no-exact", "--config", str(config), "--out", str(out),
                     "--quiet", "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "| escorts | team | method | variant | estimator |" in text
    assert "| escorts | team | method | estimator | envs |" in text
    records = ResultStore(out / "results.jsonl").records()
    assert len(records) == 12 + 2 * 6 + 3 * 9 + 1 and all(r["status"] == "ok" for r in records)
    for team in (search.FAST_TEAM, search.LEAN_TEAM, search.LEAN_ESCORTS):
        assert sum(search.team_of(r) == team for r in records) == 9
    assert (out / "search.png").stat().st_size > 10_000 and (out / "pairwise.csv").exists()


def test_bad_envs_is_refused_before_any_work(tmp_path, capsys):
    assert cli.main(["study", "search", "--envs", "0", "--out", str(tmp_path / "s")]) != 0
    assert "--envs must be an integer in [1, 10000], got 0" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_against_fig3_counts_identical_and_different_runs():
    ours = [{**_rec("se", 1, "paper", 0, True), "outcome": "collided"},
            {**_rec("se", 1, "paper", 1, False), "outcome": "reached"},
            {**_rec("se", 1, "both", 0, False), "outcome": "reached"}]
    fig3 = [{**_rec("se", 1, "paper", 0, True), "outcome": "collided"},
            {**_rec("se", 1, "paper", 1, True), "outcome": "collided"}]
    assert search.against_fig3(ours, fig3) == {"compared": 2, "identical": 1, "different": 1}


def test_tuning_runs_are_on_other_environments_than_the_judging_ones():
    tune = search.tuning_runs(envs=2)
    assert {(search.team_of({"tags": s.tags}), s.tags["variant"]) for s in tune} == {
        (t, v) for t in search.TUNING_TEAMS for v in ("paper", "detection")}
    assert {s.tags["escorts"] for s in tune} == {1} and {s.tags["method"] for s in tune} == {"se"}
    judging = {s.config["seed"] for s in search.runs(envs=2, exact_envs=None)}
    assert not judging & {s.config["seed"] for s in tune}
    ranked = next(s for s in tune if search.team_of({"tags": s.tags}) == "pa=mppi,ea=cem-200x3-1round")
    assert ranked.solver == "pa=mppi,ea=cem"
    assert (ranked.config["solvers"]["cem"]["samples"], ranked.config["solvers"]["cem"]["elites"],
            ranked.config["solvers"]["cem"]["iterations"], ranked.config["planner"]["rounds"]) == (200, 20, 3, 1)


def test_the_tuning_rounds_are_data_and_the_retired_ones_name_their_tag(tmp_path, capsys):
    rounds = {r.number: r for r in search.TUNING_ROUNDS}
    assert sorted(rounds) == list(range(1, 8))
    assert [n for n, r in rounds.items() if r.retired] == [6, 7]
    assert {r.retired for r in rounds.values() if r.retired} == {"experiments/escort-screens"}
    assert rounds[3].teams == ("dec-cem", search.LEAN_TEAM) and rounds[3].envs == 400 and not rounds[3].new
    assert search.TEAMS[search.LEAN_TEAM] == rounds[2].new[search.LEAN_TEAM]  # the picks, as their rounds tried them
    assert search.TEAMS[search.LEAN_ESCORTS] == rounds[4].new[search.LEAN_ESCORTS]
    assert rounds[1].new[search.FAST_TEAM] == search.SAMPLER_CELLS[search.FAST_TEAM]
    assert set(search.TUNING_TEAMS) == {t for r in rounds.values() if not r.retired for t in r.teams}
    assert all(r.question and r.found for r in rounds.values()) and rounds[4].rule
    with pytest.raises(ConfigError, match=r"^--teams: 'cem-screen-20x10' is a team of tuning round 6, retired .* "
                                          r"re-run it at git tag experiments/escort-screens$"):
        search.tuning_runs(envs=1, teams=["cem-screen-20x10"])
    for argv, message in ((["--tune", "--round", "7"], "--round: tuning round 7 is retired"),
                          (["--tune", "--round", "9"], "--round: no tuning round 9; the rounds are 1, 2, 3"),
                          (["--round", "2"], "--round chooses among the tuning teams: it needs --tune"),
                          (["--tune", "--round", "2", "--envs", "3"], "--envs is the round's: --round 2 runs")):
        assert cli.main(["study", "search", *argv, "--out", str(tmp_path / "t")]) != 0
        assert message in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


def test_mppi_weights_are_measured_per_role(tmp_path):
    from escortopt.params import load_config

    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    rows = search.mppi_effective_samples(1, base=load_config(str(config)))
    assert {(r["variant"], r["role"]) for r in rows} == {(v, r) for v in ("paper", "detection")
                                                          for r in ("pa", "escort")}
    assert all(r["plans"] > 0 and 1.0 <= r["effective_q10"] <= r["effective_median"] <= r["samples"] == 200
               for r in rows)


def test_tuning_teams_are_checked_before_any_work(tmp_path, capsys):
    assert cli.main(["study", "search", "--tune", "--teams", "dec-cem,nope", "--out", str(tmp_path / "t")]) != 0
    assert "--teams: unknown team 'nope'" in capsys.readouterr().err
    assert cli.main(["study", "search", "--teams", "dec-cem", "--out", str(tmp_path / "t")]) != 0
    assert "it needs --tune" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()
    assert {search.team_of({"tags": s.tags}) for s in search.tuning_runs(envs=1, teams=["cem-100x4"])} == {
        "cem-100x4"}


@pytest.mark.parametrize("argv, message", [
    (["--tune", "--full"], "--full is the judging sweep's: --tune runs on --envs environments without it"),
    (["--leftover", "3", "--full"], "--full is the judging sweep's: --leftover runs on its ENVS environments"),
    (["--mppi-weights", "2", "--no-exact"], "--no-exact is the judging sweep's: --mppi-weights runs"),
    (["--leftover", "3", "--teams", "dec-cem"], "--teams chooses among the tuning teams: it needs --tune"),
    (["--tune", "--leftover", "3"], "--tune and --leftover are separate runs: give one of them"),
    (["--mppi-weights", "-1"], "--mppi-weights must be an integer in [0, 10000], got -1"),
    (["--leftover", "-2"], "--leftover must be an integer in [0, 10000], got -2")])
def test_the_modes_and_their_options_are_checked_before_any_work(tmp_path, capsys, argv, message):
    assert cli.main(["study", "search", *argv, "--out", str(tmp_path / "t")]) != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "t").exists()

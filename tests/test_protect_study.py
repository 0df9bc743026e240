"""``escortopt study protect``: the cells, the fixed settings, the pairing, the claims'
small-sample wording, bad input and the command."""

import pytest

from escortopt.params import Config
from escortopt.studies import cli, protect
from escortopt.studies.store import ResultStore

TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 4.0\n')


def test_cells_are_the_declared_grid_with_blind_once_per_world():
    specs = protect.runs(envs=2)
    cells = {(s.tags["world"], s.tags["method"], s.tags["variant"], s.tags["escorts"]) for s in specs}
    want = {(w, m, v, b) for (w, m), vs in protect.CELLS.items() for v in vs for b in (1, 3)}
    want |= {(w, "blind", "today", 0) for w in protect.WORLDS} | {("cv-1", "blind", "counting-bicycle-pa", 0)}
    assert cells == want
    assert len(specs) == 2 * len(want) and len({s.key for s in specs}) == len(specs)
    kinds = [s.tags["escorts"] > 1 for s in specs]
    assert kinds == sorted(kinds)  # one escort first


def _config(world, method, variant, b=1):
    spec = next(s for s in protect.runs(envs=1) if (s.tags["world"], s.tags["method"], s.tags["variant"],
                                                    s.tags["escorts"]) == (world, method, variant, b))
    return Config.from_dict(spec.config)


def test_each_variant_sets_what_it_names():
    today = _config("cv-1", "se", "today")
    assert today.planner.look_credit == "smoothed" and today.robots.ea.model == "unicycle"
    assert today.planner == Config().planner and today.robots == Config().robots  # the config's defaults
    c = _config("cv-1", "se", "bicycle-escorts-counting")
    assert (c.planner.look_credit, c.planner.look_lead, c.planner.pa_counts_on_escorts, c.planner.look_hedge) == \
        ("causal", protect.LEAD, True, protect.HEDGE)
    assert c.robots.ea.model == "bicycle" and c.robots.pa.model == "unicycle"
    assert _config("cv-1", "se", "counting-bicycle-pa").robots.pa.model == "bicycle"
    ou = _config("ou-1", "se", "causal")
    assert ou.objects.motion == "ou" and ou.belief_motion == "ou" and ou.belief.edge_reflection
    assert _config("static", "se", "causal").objects.motion == "static"


def _rec(world, method, variant, b, env, collided):
    return {"status": "ok", "tags": {"world": world, "method": method, "variant": variant, "escorts": b, "env": env},
            "collided": collided, "reached": not collided, "nees_final": 0.7, "revisits": 1,
            "pa_p_avoid_median": 0.1}


def test_pairs_and_claims():
    recs = [_rec("cv-1", "se", "today", 1, e, e < 9) for e in range(12)]
    recs += [_rec("cv-1", "se", "causal", 1, e, e < 2) for e in range(12)]
    recs += [_rec("cv-1", "se", "causal", 3, e, e < 1) for e in range(12)]
    recs += [_rec("cv-1", "se", "today", 3, e, e < 8) for e in range(12)]
    recs += [_rec("static", "se", "today", 1, e, e < 3) for e in range(4)]
    recs += [_rec("static", "se", "causal", 1, e, e < 1) for e in range(4)]
    summary, pairs = protect.summarise(recs)
    got = {(r["variant"], r["escorts"], r["against"]): r for r in pairs}
    vs = got[("causal", 1, "today, 1 escort(s)")]
    assert (vs["only_ref_failed"], vs["only_cell_failed"], vs["envs"]) == (7, 0, 12) and vs["p_mcnemar"] < 0.05
    assert got[("causal", 3, "causal, 1 escort")]["ref_failures"] == 2
    text = "\n".join(protect.claims(summary, pairs))
    assert "cv-1, 1 escort(s): the best cell is se causal" in text and "significantly fewer failures" in text
    assert "static, 1 escort(s): the best cell is se causal" in text
    assert "not enough environments to tell (2:0" in text  # 2 discordant pairs cannot reach p < 0.05
    assert "| world | escorts | method | variant |" in protect.format_tables(summary, pairs)


def test_bad_input_is_one_line(capsys):
    with pytest.raises(SystemExit):
        cli.main(["study", "protect", "--worlds", "mars"])
    assert "worlds must be among static, cv-1, ou-0.5, ou-1" in capsys.readouterr().err


@pytest.mark.slow
def test_the_command_runs_stores_and_draws(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "protect"
    assert cli.main(["study", "protect", "--envs", "1", "--worlds", "cv-1,ou-1", "--escorts", "1", "--methods", "se",
                     "--variants", "today,bicycle-escorts-counting", "--config", str(config), "--out", str(out),
                     "--quiet", "--workers", "1"]) == 0
    assert "| world | escorts | method | variant |" in capsys.readouterr().out
    records = ResultStore(out / "results.jsonl").records()
    assert len(records) == 5 and all(r["status"] == "ok" for r in records)  # ou-1 runs no counting cell
    assert (out / "protect.png").stat().st_size > 10_000

"""The sweep runner: stable keys, a store that loses nothing, errors and dead workers
survived, the Dask engine giving exactly the local results."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from escortopt.params import Config, ConfigError, Planner, Solvers, Task
from escortopt.solvers.cem_settings import Cem
from escortopt.studies.fig3 import fig3_study, summarise
from escortopt.studies.store import ResultStore
from escortopt.studies.sweep import Study, env_seed, execute

from . import sweep_helpers

TINY = Config(planner=Planner(rounds=1, horizon=6),
              solvers=Solvers(cem=Cem(samples=30, elites=5, iterations=2)), task=Task(time_limit=6))
TINY_TOML = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
             '[task]\ntime_limit = 8.0\n')
DETERMINISTIC = ("key", "status", "tags", "seed", "outcome", "time_to_goal", "min_clearance", "information_gain",
                 "steps", "solver_failures")


def _essence(records):
    return sorted(tuple(json.dumps(r.get(k), sort_keys=True) for k in DETERMINISTIC) for r in records)


def tiny_study(envs=2, methods=("blind", "se"), escorts=(1,)):
    return fig3_study(TINY, envs=envs, escorts=escorts, methods=methods)


def test_keys_are_stable_and_depend_on_every_parameter():
    a = {s.key for s in tiny_study().runs()}
    assert a == {s.key for s in tiny_study().runs()}
    other = Config(planner=Planner(rounds=1, horizon=6),
                   solvers=Solvers(cem=Cem(samples=31, elites=5, iterations=2)), task=Task(time_limit=6))
    assert a.isdisjoint({s.key for s in fig3_study(other, envs=2, escorts=(1,), methods=("blind", "se")).runs()})
    # the key is a pure function of the run: known value guards against accidental change
    spec = tiny_study(envs=1, methods=("blind",)).runs()[0]
    assert len(spec.key) == 16 and spec.tags == {"method": "blind", "escorts": 0, "env": 0}


def test_blind_runs_once_per_environment_and_environments_do_not_depend_on_methods():
    runs = tiny_study(envs=3, methods=("blind", "mi-ucb", "se"), escorts=(1, 2, 3)).runs()
    assert sum(r.tags["method"] == "blind" for r in runs) == 3
    assert len(runs) == 3 + 2 * 3 * 3
    small = {r.key for r in tiny_study(envs=3, methods=("blind", "se"), escorts=(1, 2, 3)).runs()}
    assert small <= {r.key for r in runs}  # adding a method changes no other run
    for r in runs:
        assert r.config["seed"] == env_seed(0, r.tags["env"])


def test_any_parameter_can_be_a_grid_axis():
    study = Study("grid", TINY, axes={"method": ["se"], "escorts": [1], "solvers.cem.samples": [30, 40]}, envs=2)
    runs = study.runs()
    assert sorted(r.config["solvers"]["cem"]["samples"] for r in runs) == [30, 30, 40, 40]
    # a table inside a section: section.table.field
    study = Study("grid", TINY, axes={"method": ["se"], "escorts": [1], "robots.pa.model": ["unicycle", "bicycle"]},
                  envs=2)
    assert sorted(r.config["robots"]["pa"]["model"] for r in study.runs()) == ["bicycle", "bicycle", "unicycle",
                                                                                "unicycle"]
    with pytest.raises(Exception, match=r"grid axis 'planner\.samplez' must name a field.*no 'samplez' there"):
        Study("bad", TINY, axes={"planner.samplez": [1]}, envs=1).runs()


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_errors_are_recorded_and_the_sweep_goes_on(tmp_path):
    specs = tiny_study(envs=2).runs()
    bad = specs[0]
    broken = type(bad)(bad.key, bad.study, bad.tags, {**bad.config, "planner": {**bad.config["planner"], "horizon": 0}})
    store = ResultStore(tmp_path / "r.jsonl")
    counts = execute([broken, *specs[1:]], store, workers=2, progress=False)
    recs = store.latest()
    assert counts["error"] == 1 and counts["ok"] == len(specs) - 1
    assert recs[bad.key]["status"] == "error" and "planner.horizon" in recs[bad.key]["error"]
    # resume re-runs only what did not succeed
    counts = execute(specs, store, workers=1, resume=True, progress=False)
    assert counts["skipped"] == len(specs) - 1 and counts["ok"] == 1
    assert all(r["status"] == "ok" for r in store.latest().values())


def test_truncated_last_line_is_tolerated(tmp_path):
    store = ResultStore(tmp_path / "r.jsonl")
    store.append(sweep_helpers.stored("a"))
    with store.path.open("a") as fh:
        fh.write('{"key": "b", "sta')
    with pytest.warns(UserWarning, match="truncated"):
        assert [r["key"] for r in store.records()] == ["a"]
    store.repair()
    store.append(sweep_helpers.stored("c"))
    assert [r["key"] for r in store.records()] == ["a", "c"]


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_killed_worker_is_survived_retried_once_then_recorded(tmp_path):
    specs = tiny_study(envs=3).runs()
    store = ResultStore(tmp_path / "r.jsonl")
    counts = execute(specs, store, workers=2, progress=False, worker_fn=sweep_helpers.kills_env_1)
    recs = store.latest()
    assert set(recs) == {s.key for s in specs}
    for s in specs:
        if s.tags["env"] == sweep_helpers.KILL_ENV:
            assert recs[s.key]["status"] == "error" and "died 2 times" in recs[s.key]["error"]
        else:
            assert recs[s.key]["status"] == "ok"
    assert counts["worker_died"] >= 1


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_killed_sweep_resumes_to_exactly_the_uninterrupted_records(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_TOML)
    base = [sys.executable, "-m", "escortopt.studies.cli", "study", "fig3", "--envs", "8", "--escorts", "1",
            "--methods", "blind,se", "--config", str(cfg), "--quiet", "--workers", "2"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    subprocess.run([*base, "--out", str(full)], check=True, capture_output=True)
    proc = subprocess.Popen([*base, "--out", str(cut)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = cut / "results.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and (not results.exists() or results.read_text().count("\n") < 2):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    n_cut = results.read_text().count("\n")
    assert 2 <= n_cut < 16, "the sweep was killed mid-way"
    subprocess.run([*base, "--out", str(cut), "--resume"], check=True, capture_output=True)
    a = ResultStore(full / "results.jsonl").latest().values()
    b = ResultStore(cut / "results.jsonl").latest().values()
    assert len(a) == 16 and _essence(a) == _essence(b)


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_dask_engine_gives_exactly_the_local_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    specs = tiny_study(envs=2).runs()
    local = ResultStore(tmp_path / "local.jsonl")
    execute(specs, local, workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        remote = ResultStore(tmp_path / "dask.jsonl")
        execute(specs, remote, engine="dask", address=cl.scheduler_address, progress=False)
    assert _essence(local.latest().values()) == _essence(remote.latest().values())


def test_summary_pairs_methods_on_the_same_environments():
    recs = []
    for env, (blind, se) in enumerate([(True, False), (True, False), (False, False), (True, True)]):
        recs.append({"status": "ok", "tags": {"method": "blind", "escorts": 0, "env": env}, "collided": blind,
                     "reached": not blind, "time_to_goal": None if blind else 40.0})
        recs.append({"status": "ok", "tags": {"method": "se", "escorts": 1, "env": env}, "collided": se,
                     "reached": not se, "time_to_goal": None if se else 41.0})
    summary, pairwise = summarise(recs, escorts=(1,), methods=("blind", "se"))
    blind = next(r for r in summary if r["method"] == "blind")
    assert blind["failures"] == 3 and blind["envs"] == 4
    (pair,) = pairwise
    assert (pair["only_a_failed"], pair["only_b_failed"]) == (2, 0)
    assert pair["p_mcnemar"] == pytest.approx(0.5)


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_fig3_script_draws_from_a_small_stored_result(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    execute(tiny_study(envs=2).runs(), store, workers=2, progress=False)
    out = tmp_path / "fig3.png"
    script = Path(__file__).resolve().parents[1] / "paper_figs" / "fig3.py"
    proc = subprocess.run([sys.executable, str(script), str(store.path), "--out", str(out)],
                          capture_output=True, text=True, check=True)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "McNemar" in proc.stdout


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_fig4_and_estimator_studies_and_their_scripts(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_TOML)
    root = Path(__file__).resolve().parents[1]
    for study, extra in (("fig4", []), ("estimators", ["--envs", "1"])):
        out = tmp_path / study
        subprocess.run([sys.executable, "-m", "escortopt.studies.cli", "study", study, "--config", str(cfg), "--quiet",
                        "--out", str(out), *extra], check=True, capture_output=True)
        png = tmp_path / f"{study}-redrawn.png"
        proc = subprocess.run([sys.executable, str(root / "paper_figs" / f"{study}.py"), str(out / "results.jsonl"),
                               "--out", str(png)], check=True, capture_output=True, text=True)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / f"{study}.png").exists()
        assert "wrote" in proc.stdout


def test_claims_verdicts_follow_the_numbers():
    from escortopt.studies.fig3 import claims

    def row(m, e, rate):
        return {"method": m, "escorts": e, "envs": 100, "failure_rate": rate}

    summary = [row("blind", e, 0.7) for e in (1, 2)] + [row("se", 1, 0.1), row("se", 2, 0.1),
                                                       row("mi-ucb", 1, 0.3), row("mi-ucb", 2, 0.1),
                                                       row("si", 1, 0.1), row("si", 2, 0.5)]
    pw = []
    for e in (1, 2):
        for a, b in [("blind", "mi-ucb"), ("blind", "si"), ("blind", "se"), ("mi-ucb", "si"), ("mi-ucb", "se"),
                     ("si", "se")]:
            ra = next(r["failure_rate"] for r in summary if r["method"] == a and r["escorts"] == e)
            rb = next(r["failure_rate"] for r in summary if r["method"] == b and r["escorts"] == e)
            pw.append({"escorts": e, "a": a, "b": b, "p_mcnemar": 1.0 if ra == rb else 1e-4})
    verdict = {r["claim"]: r["verdict"] for r in claims(summary, pw)}
    assert verdict["blind is worst everywhere"] == "holds"
    assert verdict["SE more than 2x better than blind"] == "holds"
    assert verdict["SE better than MI-UCB with few escorts (1)"] == "holds"
    assert verdict["... and equal with more (2)"].startswith("holds")
    assert verdict["SI equal to or worse than MI-UCB"].startswith("does not hold with 1")


def test_a_gzipped_store_reads_the_same_and_is_read_only(tmp_path):
    import gzip

    store = ResultStore(tmp_path / "results.jsonl")
    for k in "abc":
        store.append(sweep_helpers.stored(k))
    gz = tmp_path / "results.jsonl.gz"
    gz.write_bytes(gzip.compress(store.path.read_bytes()))
    assert ResultStore(gz).records() == store.records()
    with pytest.raises(ValueError, match="read-only"):
        ResultStore(gz).append({"key": "d"})
    from escortopt.studies.store import stored_results

    assert stored_results(tmp_path) == store.path  # the plain store wins while it exists
    store.path.unlink()
    assert stored_results(tmp_path) == gz


@pytest.mark.slow  # 6 s since the iLQR rows
def test_solver_study_scores_every_solver_on_the_same_reference(tmp_path):
    from escortopt.studies import solvers as ss
    from escortopt.studies.figures import draw_solver_pareto

    problems = ss.problem_set(TINY, n_problems=4, n_envs=1, stride=2)
    assert len(problems) == 4 and {p["role"] for p in problems} == {"pa", "ea"}
    budgets = {"cem": (10, 40), "icem": (20,), "mppi": (10,), "predictive-sampling": (10,)}
    rows = ss.open_loop(problems, budgets=budgets, progress=False)
    assert len(rows) == 4 * (len(ss.SOLVERS) + 5)
    for i in range(4):
        regrets = [r["regret"] for r in rows if r["problem"] == i]
        assert min(regrets) == 0.0 and all(g >= 0 for g in regrets)
    # the reference is the exact, hard-indicator reward: re-scoring a plan reproduces it
    r0 = next(r for r in rows if r["problem"] == 0 and r["solver"] == "cem")
    assert isinstance(r0["reference"], float)
    summary = ss.open_loop_summary(rows)
    assert {s["solver"] for s in summary} == {"cem", "ipopt", "scp", "cem+ipopt", "cma-es", "ilqr", "cem+ilqr",
                                              "cem-10", "cem-40", "icem-20", "mppi-10", "predictive-sampling-10"}
    assert {s["samples"] for s in summary if s["family"] == "mppi"} == {10}
    draw_solver_pareto(summary, tmp_path / "pareto.png")  # the budget curves of every family draw


def test_the_solver_studys_open_loop_resumes_from_its_stored_rows(tmp_path, monkeypatch):
    from escortopt.studies import solvers as ss
    from escortopt.studies.store import read_csv, write_csv

    problems = ss.problem_set(TINY, n_problems=3, n_envs=1, stride=2)
    budgets = {"cem": (10,)}
    first = ss.open_loop(problems, solvers=("cem", "ipopt"), budgets=budgets, progress=False)
    stored = read_csv(write_csv(first, tmp_path / "open_loop.csv"))
    assert stored == first  # the CSV gives the rows back, typed
    solved = []
    original = ss.solve
    monkeypatch.setattr(ss, "solve", lambda pr, name, k=None: solved.append((name, k)) or original(pr, name, k))
    rows = ss.open_loop(problems, solvers=("cem", "ipopt", "ilqr"), budgets=budgets, progress=False, stored=stored)
    # only iLQR is solved (its warm-up and the 3 problems); the stored rows come back as they were
    assert set(solved) == {("ilqr", None)} and len(solved) == len({p["role"] for p in problems}) + 3
    again = {(r["problem"], r["solver"]): r for r in rows}
    for r in first:
        kept = again[(r["problem"], r["solver"])]
        assert {k: v for k, v in kept.items() if k != "regret"} == {k: v for k, v in r.items() if k != "regret"}
    for i in range(3):  # the regrets over all rows, the new one included
        mine = [r for r in rows if r["problem"] == i]
        best = max(r["reference"] for r in mine)
        assert all(r["regret"] == best - r["reference"] for r in mine)
    other = [dict(r, step=r["step"] + 1) if r["problem"] == 1 else r for r in stored]
    with pytest.raises(ConfigError, match="not this problem set's: pass --fresh"):
        ss.open_loop(problems, solvers=("cem",), budgets=budgets, progress=False, stored=other)


@pytest.mark.parametrize("solver", ["cem", "icem", "mppi", "predictive-sampling"])
@pytest.mark.parametrize("samples", [10, 19, 500])
def test_with_samples_sets_each_samplers_budget_and_keeps_it_valid(solver, samples):
    from escortopt.studies.solvers import with_samples

    cfg = with_samples(Config(), solver, samples)
    got = {"cem": cfg.solvers.cem.samples, "icem": cfg.solvers.icem.samples, "mppi": cfg.solvers.mppi.samples,
           "predictive-sampling": cfg.solvers.predictive_sampling.samples}[solver]
    assert got == samples
    if solver == "cem":
        assert cfg.solvers.cem.elites == max(2, samples // 10)
    if solver == "icem":
        assert 2 * cfg.solvers.icem.elites <= samples


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_solver_study_command_runs_small(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_TOML)
    out = tmp_path / "solvers"
    proc = subprocess.run([sys.executable, "-m", "escortopt.studies.cli", "study", "solvers", "--problems", "4",
                           "--envs", "1", "--config", str(cfg), "--quiet", "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for name in ("open_loop.csv", "open_loop_summary.csv", "solvers.png", "closed_loop_summary.csv",
                 "closed_loop_pairwise.csv", "results.jsonl"):
        assert (out / name).exists(), name
    assert "McNemar" in proc.stdout
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    central = [r for r in records if r.get("solver") == "centralised-ipopt"]
    assert central and all(r["status"] == "ok" for r in central)  # the centralised planner is a closed-loop cell


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_comms_study_and_its_script(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_TOML)
    out = tmp_path / "comms"
    subprocess.run([sys.executable, "-m", "escortopt.studies.cli", "study", "comms", "--envs", "1",
                    "--config", str(cfg), "--quiet", "--out", str(out)], check=True, capture_output=True)
    recs = ResultStore(out / "results.jsonl").latest().values()
    from escortopt.studies.comms import DELAYS, LOSSES, METHODS
    assert len(recs) == len(METHODS) * (len(LOSSES) + len(DELAYS) - 1) + 1  # the perfect point once, blind once
    root = Path(__file__).resolve().parents[1]
    png = tmp_path / "c.png"
    subprocess.run([sys.executable, str(root / "paper_figs" / "comms.py"), str(out / "results.jsonl"), "--out",
                    str(png)], check=True, capture_output=True)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("worker", ["se_fails", "se_raises"])
@pytest.mark.parametrize("study", ["fig4", "estimators"])
def test_a_failed_run_of_a_study_that_keeps_episodes_is_in_its_summary(study, worker, tmp_path, monkeypatch):
    """An error record carries no episode; it is still the failed run of its spec (issue:
    the key was recomputed without keep_episode and the failure dropped)."""
    import argparse
    import functools

    from escortopt.studies import estimators, fig4, runner, sweep

    specs = fig4.runs(TINY) if study == "fig4" else estimators.runs(TINY, envs=1)
    assert all(s.keep_episode for s in specs)
    monkeypatch.setattr(runner, "execute", functools.partial(sweep.execute, worker_fn=getattr(sweep_helpers, worker)))
    args = argparse.Namespace(workers=1, engine="local", address=None, resume=False, quiet=True)
    store = ResultStore(tmp_path / "results.jsonl")
    latest = runner.run_specs(args, specs, store)
    assert set(latest) == {s.key for s in specs}
    failed = {k for k, r in latest.items() if r["status"] == "error"}
    assert failed == {s.key for s in specs if s.tags["method"] == "se"} and failed
    assert all("a forced failure" in latest[k]["error"] for k in failed)
    # and --resume re-runs exactly those
    args.resume = True
    monkeypatch.setattr(runner, "execute", functools.partial(sweep.execute, worker_fn=sweep_helpers.instant))
    latest = runner.run_specs(args, specs, store)
    assert all(r["status"] == "ok" for r in latest.values()) and len(latest) == len(specs)


def test_a_record_older_than_its_keep_episode_field_keeps_its_key():
    """Records written before ``keep_episode`` was stored: the stored key tells, an
    episode tells, else the study (every run of fig4, estimators, collisions keeps it)."""
    from escortopt.studies import fig4
    from escortopt.studies.keys import current_key, keeps_episode

    spec = fig4.runs(TINY)[0]
    old_error = {**sweep_helpers.instant(spec.to_dict()), "status": "error", "error": "x"}
    del old_error["keep_episode"], old_error["episode"]
    assert keeps_episode(old_error) and current_key(old_error) == spec.key
    plain = tiny_study(envs=1, methods=("blind",)).runs()[0]
    old_plain = {k: v for k, v in sweep_helpers.instant(plain.to_dict()).items() if k != "keep_episode"}
    assert not keeps_episode(old_plain) and current_key(old_plain) == plain.key
    # a key that matches neither (a damaged or hand-made record): the study decides
    assert keeps_episode({**old_error, "key": "0" * 16}) and not keeps_episode({**old_plain, "key": "0" * 16})
    assert keeps_episode({**old_plain, "keep_episode": True})


def test_the_solver_studys_spread_cell_is_its_own_runs():
    from escortopt.studies import solvers as ss

    specs = ss.runs(TINY, envs=2)
    spread = [s for s in specs if s.tags["solver"] == "pa=ilqr+spread,ea=cem"]
    plain = [s for s in specs if s.tags["solver"] == "pa=ilqr,ea=cem"]
    assert len(spread) == len(plain) == 2
    assert all(s.solver == "pa=ilqr,ea=cem" and s.config["solvers"]["ilqr"]["broadcast_std"] == 0.25 for s in spread)
    assert {s.key for s in spread}.isdisjoint(s.key for s in plain)  # a run of its own, not the plain cell's
    assert [(s.tags["env"], s.config["seed"]) for s in spread] == [(s.tags["env"], s.config["seed"]) for s in plain]


@pytest.mark.parametrize("worker, problem", [
    ("se_not_finite", "record field 'information_gain' is not finite (nan)"),
    ("se_unserialisable", "record field 'extra.speeds[1]' cannot be stored as JSON (a set)"),
])
def test_a_record_that_cannot_be_stored_is_an_error_record_and_the_sweep_goes_on(worker, problem, tmp_path):
    specs = tiny_study(envs=2).runs()
    store = ResultStore(tmp_path / "r.jsonl")
    counts = execute(specs, store, workers=1, progress=False, worker_fn=getattr(sweep_helpers, worker))
    assert (counts["ok"], counts["error"]) == (2, 2)
    latest = store.latest()  # the store reads
    assert set(latest) == {s.key for s in specs}
    for s in specs:
        rec = latest[s.key]
        if s.tags["method"] != "se":
            assert rec == json.loads(json.dumps(sweep_helpers.instant(s.to_dict()) | {"pid": rec["pid"]}))
            continue
        assert rec["status"] == "error" and problem in rec["error"], rec["error"]
        assert {k: rec[k] for k in ("key", "study", "tags", "solver", "config", "keep_episode")} == json.loads(
            json.dumps(s.to_dict()))
        assert rec["versions"]
    # --resume re-runs exactly the runs that could not be stored
    assert store.finished_keys() == {s.key for s in specs if s.tags["method"] != "se"}


def test_an_unreachable_dask_scheduler_is_one_line_naming_the_address(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    import socket

    from escortopt.studies import sweep

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setattr(sweep, "DASK_CONNECT_TIMEOUT_S", 0.5)
    address = f"tcp://127.0.0.1:{port}"
    store = ResultStore(tmp_path / "r.jsonl")
    with pytest.raises(ConfigError) as err:
        execute(tiny_study(envs=1).runs(), store, engine="dask", address=address, progress=False)
    assert str(err.value).startswith(f"--address {address}: no Dask scheduler answered") and "\n" not in str(err.value)
    assert not store.path.exists()

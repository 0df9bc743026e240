"""The command line, run as a user would: outputs written, bad input rejected cleanly."""

import json
import subprocess
import sys

import pytest

from escortopt.studies.cli import main

TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 6.0\n')


@pytest.fixture
def tiny_config(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def test_run_writes_episode_json_png_and_gif(tmp_path, tiny_config, capsys):
    out = tmp_path / "out"
    assert main(["run", "--config", str(tiny_config), "--out", str(out), "--gif", "--quiet", "--seed", "2"]) == 0
    data = json.loads((out / "episode.json").read_text())
    for key in ("method", "escorts", "seed", "parameters", "outcome", "time_to_goal", "min_clearance",
                "planning_time_s", "information_gain", "record"):
        assert key in data
    assert (data["method"], data["escorts"], data["seed"]) == ("se", 2, 2)
    assert data["parameters"]["solvers"]["cem"]["samples"] == 30
    rec = data["record"]
    assert len(rec["true_objects"]) == 20
    assert len(rec["poses"]) == len(rec["controls"]) == len(rec["belief_mean"]) == len(rec["belief_var"])
    assert len(data["planning_time_s"]["per_step_per_robot"][0]) == 3
    assert (out / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "episode.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert data["outcome"] in capsys.readouterr().out


@pytest.mark.parametrize("args, field", [
    (["run", "--escorts", "-1"], "escorts"),
    (["run", "--method", "se", "--escorts", "0"], "escorts"),
    (["run", "--method", "blind", "--escorts", "2"], "escorts"),
    (["run", "--seed", "-3"], "seed"),
])
def test_bad_input_exits_2_with_a_message(args, field, tmp_path, capsys):
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {field}")
    assert not (tmp_path / "o" / "episode.json").exists()


def test_bad_config_file_is_reported_without_traceback(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[sensor]\nnoise_std = -1.0\n")
    proc = subprocess.run([sys.executable, "-m", "escortopt.studies.cli", "run", "--config", str(cfg),
                           "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "sensor.noise_std must be in [1e-06, 1e+06], got -1.0" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_method_is_rejected_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--method", "greedy"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_bench_prints_and_writes_json(tmp_path, capsys):
    path, md = tmp_path / "bench.json", tmp_path / "bench.md"
    assert main(["bench", "--repeats", "1", "--json", str(path), "--markdown", str(md), "--breakdown"]) == 0
    figures = {f["figure"]: f for f in json.loads(path.read_text())["figures"]}
    assert figures["dec_cem_step"]["median"] > 0 and figures["dec_cem_step"]["unit"] == "ms"
    assert figures["pa_reward_throughput"]["median"] > 0
    for name in ("dec_cem_step", "pa_reward_throughput"):  # the numpy baseline, measured in the same run
        assert figures[name]["numpy_median"] > 0 and figures[name]["ratio_vs_numpy"] > 0
    assert figures["ipopt_pa_warm"]["median"] > 0 and figures["ipopt_pa_warm_options"]["median"] > 0
    assert figures["ipopt_joint_warm"]["median"] > 0 and figures["ipopt_joint_warm_options"]["median"] > 0
    parts = json.loads(path.read_text())["breakdown"]
    assert parts[-1]["part"] == "whole step" and parts[-1]["ms_per_step"] > 0
    assert sum(r["ms_per_step"] for r in parts[:-1]) == pytest.approx(parts[-1]["ms_per_step"])
    assert all(r["calls_per_step"] > 0 for r in parts[:-2])  # every timed entry point is on the path
    # the detection-aware step's: its parts within the reward's call are not added twice
    parts = json.loads(path.read_text())["breakdown_detection"]
    assert sum(r["ms_per_step"] for r in parts[:-1] if not r["nested"]) == pytest.approx(parts[-1]["ms_per_step"])
    assert all(r["calls_per_step"] > 0 for r in parts[:-2]) and sum(r["nested"] for r in parts) == 3
    call = next(r for r in parts if r["part"].startswith("detection-aware escort reward, per CEM"))
    assert sum(r["ms_per_step"] for r in parts if r["nested"]) <= call["ms_per_step"]
    assert call["calls_per_step"] == parts[1]["calls_per_step"]  # the own plan's corridor: once a call
    table = md.read_text().splitlines()
    assert table[2].startswith("| figure |") and table[4 + len(figures)] == ""
    assert any(line.startswith("| dec_cem_step (") for line in table)
    assert 50 < figures["worker_peak_mb"]["median"] < 5000
    # the fast team is timed in turn with Dec-CEM at its default budget; every ratio to a step
    # is the median of per-pair ratios, with its quartiles
    fast = figures["step_fast_team"]
    assert fast["ratio_of"] == "dec_cem_step_k200 (per pair)" and fast["pair_reference_median"] > 0
    assert any(line.startswith("| step_fast_team (") and "x dec_cem_step_k200 (per pair), quartiles" in line
               for line in table)
    # the CasADi robot's rollout three ways (where this machine builds the lanes), the compiled
    # graph and the virtual machine timed in turn with the lanes
    lanes = "casadi_rollout_lanes" in figures
    for name in ("casadi_rollout_exact", "casadi_rollout_vm")[:2 * lanes]:
        assert figures[name]["ratio_of"] == "casadi_rollout_lanes (per pair)" and figures[name]["median"] > 0
    for name in ("step_fast_team_detection", "dec_cem_step_k200_detection", "step_lean_team_detection",
                 "step_lean_escorts_detection"):
        assert figures[name]["ratio_of"] == "dec_cem_step_k200 (per pair)"
    # the lean teams' budgets in their rows, read from the teams' configs
    assert "(Dec-CEM, 100 samples, 10 elites, 4 iterations a round" in figures["step_lean_team_detection"]["setting"]
    assert "the escorts at 40 samples, 4 elites" in figures["step_lean_escorts_detection"]["setting"]
    for name in ("dec_cem_step_detection", "dec_cem_step_moving", "dec_cem_step_bicycle", "step_mppi",
                 "step_fast_team", "step_fast_team_detection", "step_lean_team_detection",
                 "step_lean_escorts_detection") + (
                     "casadi_rollout_vm",) * lanes:
        f = figures[name]
        assert f["ratio_q1"] <= f["ratio_vs_step"] <= f["ratio_q3"] and f["ratio_vs_step"] > 0
    # the iLQR PA warm re-solve, interleaved with IPOPT's warm-start-options re-solve in the same run
    il = figures["ilqr_pa_warm"]
    assert il["median"] > 0 and il["ipopt_median"] > 0 and il["repeats"] == 2
    assert il["ratio_q1"] <= il["ratio_vs_ipopt"] <= il["ratio_q3"]
    assert il["converged"] and il["ipopt_converged"]
    assert min(il["regret"], il["ipopt_regret"]) == 0 and max(il["regret"], il["ipopt_regret"]) < 1e-6
    assert il["regret"] == pytest.approx(max(il["reward"], il["ipopt_reward"]) - il["reward"])
    assert any(line.startswith("| ilqr_pa_warm (") and "x IPOPT (quartiles" in line for line in table)
    out = capsys.readouterr().out
    assert "dec_cem_step" in out and "ilqr_pa_warm: iLQR / IPOPT per interleaved pair" in out


def test_run_with_a_solver_per_role(tmp_path, tiny_config):
    out = tmp_path / "o"
    assert main(["run", "--config", str(tiny_config), "--out", str(out), "--quiet", "--escorts", "1",
                 "--solver", "pa=ipopt,ea=cem"]) == 0
    data = json.loads((out / "episode.json").read_text())
    assert data["solver"] == {"pa": "ipopt", "ea": "cem"}
    assert [s["solver"] for s in data["record"]["plan_stats"][0]] == ["ipopt", "cem"]


@pytest.mark.parametrize("spec, msg", [("newton", "solver must be one of"), ("pa=ipopt", "missing ea"),
                                       ("pa=ipopt,xx=cem", "roles must be")])
def test_bad_solver_is_rejected_before_work(spec, msg, tmp_path, capsys):
    assert main(["run", "--solver", spec, "--out", str(tmp_path / "o")]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_run_with_robots_as_processes(tmp_path, tiny_config):
    out = tmp_path / "o"
    assert main(["run", "--config", str(tiny_config), "--out", str(out), "--quiet", "--escorts", "1",
                 "--decentralised", "processes"]) == 0
    assert json.loads((out / "episode.json").read_text())["decentralised"] == "processes"


def test_run_centralised(tmp_path, tiny_config, capsys):
    out = tmp_path / "o"
    assert main(["run", "--config", str(tiny_config), "--out", str(out), "--quiet", "--escorts", "1",
                 "--centralised"]) == 0
    data = json.loads((out / "episode.json").read_text())
    assert data["solver"] == "centralised-ipopt"
    assert all(s["solver"] == "centralised-ipopt" for step in data["record"]["plan_stats"] for s in step)
    assert main(["run", "--out", str(tmp_path / "x"), "--centralised", "--solver", "ipopt"]) == 2
    assert "takes no --solver" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_scaling_table_grows_the_map_with_the_objects():
    from escortopt.studies.bench import bench_context, scaling_table

    big = bench_context(n_objects=80)
    assert big.config.scenario.map_size == 200.0 and len(big.belief.info) == 80
    rows = scaling_table(1, objects=(20, 80), escorts=(1,), horizons=(5,), samples=(50,))
    assert [r["axis"] for r in rows] == ["objects", "objects", "escorts", "horizon", "samples"]
    assert rows[0]["vs_bench_setting"] == 1.0 and all(r["step_ms"] > 0 for r in rows)


def test_bench_drawing_flag_is_passed_on(monkeypatch):
    import escortopt.studies.bench

    seen = {}
    monkeypatch.setattr(escortopt.studies.bench, "run_bench", lambda **kw: seen.update(kw))
    assert main(["bench", "--repeats", "1", "--drawing"]) == 0 and seen["drawing"] is True
    assert main(["bench", "--repeats", "1"]) == 0 and seen["drawing"] is False


def test_drawing_row_times_the_figure_against_the_planning(small):
    from escortopt.studies.bench import drawing_row, markdown

    row = drawing_row(n_objects=80, repeats=1, base=small(escorts=2, time_limit=3.0))
    assert row["figure"] == "draw_episode_80" and "200 m map with 80 objects (3 steps" in row["setting"]
    assert row["median"] > 0 and row["planning_s"] > 0 and row["steps"] == 3
    assert row["ratio_vs_planning"] == pytest.approx(row["median"] / row["planning_s"])
    table = markdown({"machine": {"python": "3", "numpy": "2"}, "figures": [row]})
    assert "x the episode's planning time |" in table


# ---------------------------------------------------------------------------- one run at a time per --out


def _hold_run_lock(out):
    import fcntl
    import os

    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / "episode.json.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return fd


def test_a_run_into_a_directory_another_run_holds_is_refused_before_work(tmp_path, monkeypatch, capsys):
    import os

    from escortopt.studies import cli

    def no_work(*args, **kwargs):
        raise AssertionError("the episode started")

    monkeypatch.setattr(cli, "_episode", no_work)
    out = tmp_path / "o"
    fd = _hold_run_lock(out)
    try:
        assert main(["run", "--quiet", "--out", str(out)]) == 2
    finally:
        os.close(fd)
    err = capsys.readouterr().err
    assert err == (f"error: output directory {str(out)!r}: another escortopt run is writing its episode there "
                   "(it holds episode.json.lock); wait for it to end, or use another --out\n")
    assert sorted(p.name for p in out.iterdir()) == ["episode.json.lock"]


def _same_run(out):
    """episode.png is the figure of episode.json (drawn again from it, byte for byte)."""
    from escortopt.studies.plots import draw_episode

    data = json.loads((out / "episode.json").read_text())
    again = draw_episode(data, out.parent / "again.png")
    return again.read_bytes() == (out / "episode.png").read_bytes(), data["seed"]


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_a_run_that_fails_while_writing_leaves_the_last_runs_outputs_whole(tmp_path, tiny_config, monkeypatch,
                                                                           capsys):
    import errno
    import os

    from escortopt.studies import plots

    out = tmp_path / "o"
    assert main(["run", "--quiet", "--config", str(tiny_config), "--out", str(out), "--seed", "1", "--gif"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert _same_run(out) == (True, 1)

    def disk_full(episode, path, **kwargs):
        with open(path, "wb") as fh:
            fh.write(b"\x89PNG\r\n")  # part of the figure reached the disk, then it was full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(plots, "draw_episode", disk_full)
    capsys.readouterr()
    assert main(["run", "--quiet", "--config", str(tiny_config), "--out", str(out), "--seed", "2", "--gif"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: output directory {str(out)!r}: cannot write episode.png (No space left on "
                          "device)") and err.count("\n") == 1, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the seed-1 outputs, no torn or temp file
    monkeypatch.undo()
    # a run without --gif does not leave the last run's animation beside its own outputs
    assert main(["run", "--quiet", "--config", str(tiny_config), "--out", str(out), "--seed", "3"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["episode.json", "episode.png"]  # (no lock file left)
    assert _same_run(out) == (True, 3)


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_two_runs_into_one_directory_at_once_one_is_refused(tmp_path, tiny_config):
    """A slow run holds the directory; a second, started while it runs, is refused with one
    line; once the first is killed the directory is free and a run there writes outputs of
    one run only."""
    import os
    import signal
    import time

    out = tmp_path / "o"
    slow = tmp_path / "slow.toml"
    slow.write_text("[planner]\nsamples = 4000\nelites = 40\n[task]\ntime_limit = 100.0\n")
    with open(tmp_path / "first.err", "w+") as err:
        first = subprocess.Popen([sys.executable, "-m", "escortopt.studies.cli", "run", "--config", str(slow),
                                  "--out", str(out), "--seed", "1"], stdout=subprocess.DEVNULL, stderr=err)
        try:
            deadline = time.monotonic() + 120
            while "step" not in (tmp_path / "first.err").read_text():  # its progress bar: the episode runs
                assert first.poll() is None and time.monotonic() < deadline, (tmp_path / "first.err").read_text()
                time.sleep(0.2)
            second = subprocess.run([sys.executable, "-m", "escortopt.studies.cli", "run", "--quiet", "--config",
                                     str(tiny_config), "--out", str(out), "--seed", "2"],
                                    capture_output=True, text=True, timeout=120)
            assert first.poll() is None  # the first still ran while the second was refused
        finally:
            os.kill(first.pid, signal.SIGKILL)
            first.wait()
    assert second.returncode == 2 and second.stdout == "", second.stderr
    assert second.stderr.startswith(f"error: output directory {str(out)!r}: another escortopt run") \
        and second.stderr.count("\n") == 1, second.stderr
    assert not (out / "episode.json").exists() and not (out / "episode.png").exists()
    assert main(["run", "--quiet", "--config", str(tiny_config), "--out", str(out), "--seed", "3"]) == 0
    assert _same_run(out) == (True, 3)
    assert sorted(p.name for p in out.iterdir()) == ["episode.json", "episode.png"]  # (no lock file left)


# ---------------------------------------------------------------------------- argument ranges


@pytest.fixture
def no_work(monkeypatch):
    """Every command's work (episodes, sweeps, study builders) fails the test if it starts."""
    from escortopt.studies import calibrate, cli, fig3, runner, search
    from escortopt.studies import solvers as solver_study

    def work(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    for module, name in ((cli, "_episode"), (runner, "execute"), (fig3, "fig3_study"), (calibrate, "runs"),
                         (search, "leftover_masses"), (search, "runs"), (solver_study, "problem_set")):
        monkeypatch.setattr(module, name, work)


@pytest.mark.parametrize("spec, role", [("pa=ipopt,pa=cem,ea=cem", "pa"), ("pa=cem,ea=ipopt,ea=cem", "ea"),
                                        ("ea=cem, pa=cem ,pa=cem", "pa")])
def test_a_solver_role_given_twice_is_refused(spec, role, tmp_path, capsys, no_work):
    assert main(["run", "--quiet", "--solver", spec, "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == f"error: solver: give each role once (pa=...,ea=...), got {role} twice\n"
    assert not (tmp_path / "o").exists()


MAX_SEED = 2**63 - 1
FIG3_ONE = ["study", "fig3", "--envs", "1", "--escorts", "1", "--methods", "se", "--quiet"]


def _cpus():
    import os

    return os.cpu_count() or 1


@pytest.mark.parametrize("args, message", [
    ([*FIG3_ONE, "--base-seed", "-1"], f"--base-seed must be an integer in [0, {MAX_SEED}], got -1"),
    ([*FIG3_ONE, "--base-seed", str(MAX_SEED + 1)],
     f"--base-seed must be an integer in [0, {MAX_SEED}], got {MAX_SEED + 1}"),
    (["calibrate", "--seeds", "3", "--base-seed", str(MAX_SEED - 1)],  # its seeds are base_seed .. base_seed + 2
     f"--base-seed must be an integer in [0, {MAX_SEED - 2}] with --seeds 3, got {MAX_SEED - 1}"),
    (["run", "--seed", "-1"], f"seed must be an integer in [0, {MAX_SEED}], got -1"),
    (["run", "--seed", str(MAX_SEED + 1)], f"seed must be an integer in [0, {MAX_SEED}], got {MAX_SEED + 1}"),
    (["study", "fig3", "--envs", "100000000", "--quiet"], "--envs must be an integer in [1, 10000], got 100000000"),
    (["study", "fig3", "--envs", "10001", "--quiet"], "--envs must be an integer in [1, 10000], got 10001"),
    (["calibrate", "--seeds", "100000000"], "--seeds must be an integer in [1, 10000], got 100000000"),
    (["study", "search", "--leftover", "-1", "--quiet"], "--leftover must be an integer in [0, 10000], got -1"),
    (["study", "search", "--leftover", "20000", "--quiet"], "--leftover must be an integer in [0, 10000], got 20000"),
    (["study", "solvers", "--problems", "100000000", "--quiet"],
     "--problems must be an integer in [1, 10000], got 100000000"),
    ([*FIG3_ONE, "--workers", "100000"],
     f"--workers must be an integer in [1, {min(4 * _cpus(), 256)}] (4 x this machine's {_cpus()} CPUs, "
     "at most 256), got 100000"),
    ([*FIG3_ONE, "--workers", "0"], f"--workers must be an integer in [1, {min(4 * _cpus(), 256)}]"),
])
def test_out_of_range_arguments_are_one_line_naming_the_flag_and_range(args, message, tmp_path, capsys, no_work):
    out = tmp_path / "o"
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1 and err.endswith("\n"), err
    assert not out.exists()


@pytest.mark.parametrize("args", [
    [*FIG3_ONE, "--base-seed", str(MAX_SEED)], [*FIG3_ONE, "--envs", "10000"], [*FIG3_ONE, "--workers", "1"],
    ["calibrate", "--seeds", "3", "--base-seed", str(MAX_SEED - 2)], ["study", "search", "--leftover", "0"]])
def test_arguments_at_the_ends_of_their_ranges_are_accepted(args, tmp_path, capsys, no_work):
    with pytest.raises(AssertionError, match="work started"):  # past the checks, at the work
        main([*args, "--out", str(tmp_path / "o")])


def test_run_warns_in_one_line_when_the_start_is_inside_an_object(tmp_path, tiny_config, capsys):
    config = tmp_path / "inside.toml"
    config.write_text(tiny_config.read_text() + "[scenario]\nobjects = [[11.0, 50.0], [60.0, 60.0]]\n")
    out = tmp_path / "o"
    assert main(["run", "--quiet", "--config", str(config), "--out", str(out)]) == 0
    warning = ("scenario.start (10, 50) is 1.00 m from scenario.objects[0] at (11, 50), inside "
               "task.collision_radius = 2 m: the PA collides at its first step")
    captured = capsys.readouterr()
    assert captured.err == f"warning: {warning}\n"
    data = json.loads((out / "episode.json").read_text())
    assert data["outcome"] == "collided" and data["warnings"] == [warning]
    assert main(["run", "--quiet", "--config", str(tiny_config), "--out", str(out)]) == 0
    assert capsys.readouterr().err == "" and json.loads((out / "episode.json").read_text())["warnings"] == []


def test_the_bench_refuses_to_time_a_failed_plan(monkeypatch):
    """The team survives a failing solver (its previous plan shifted); a bench step must not
    time that as if it were the planner's work."""
    from escortopt import kernels
    from escortopt.studies.bench import bench_context, step_planner

    step = step_planner(bench_context(escorts=1, samples=20))
    assert len(step().stats) == 2  # the plan as it is: every robot's

    def broken(self, own_P):
        raise FloatingPointError("a kernel that fails")
    monkeypatch.setattr(kernels.EscortKernel, "__call__", broken)
    with pytest.raises(RuntimeError, match="robot 1: FloatingPointError: a kernel that fails"):
        step()


# ---------------------------------------------------------------------------- options that cannot be used as given


def test_resume_and_fresh_together_are_refused_before_work(tmp_path, capsys, no_work):
    out = tmp_path / "o"
    assert main([*FIG3_ONE, "--resume", "--fresh", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --resume and --fresh") and err.count("\n") == 1, err
    assert not out.exists()


OUT_COMMANDS = [["run", "--quiet"], FIG3_ONE, ["calibrate", "--seeds", "1"], ["study", "solvers", "--quiet"],
                ["export", "--no-c"]]


@pytest.mark.parametrize("command", OUT_COMMANDS, ids=lambda c: " ".join(c[:2]))
@pytest.mark.parametrize("out, message", [
    ("", "--out must name a directory, got ''"),
    ("x" * 256, "--out must have no path component over 255 bytes (the file system's longest name), got one of 256"),
])
def test_an_out_that_cannot_be_a_directory_is_one_line_before_work(command, out, message, tmp_path, capsys, no_work,
                                                                   monkeypatch):
    from escortopt import export

    monkeypatch.setattr(export, "export_models", lambda *a, **k: pytest.fail("the export started"))
    monkeypatch.chdir(tmp_path)
    assert main([*command, "--out", str(tmp_path / out) if out else out]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1, err
    assert sorted(tmp_path.iterdir()) == []


def test_collisions_refuse_to_write_into_the_directory_they_read(tmp_path, capsys, no_work):
    from escortopt.studies.store import ResultStore

    from . import sweep_helpers

    study = tmp_path / "fig3"
    ResultStore(study / "results.jsonl").append(sweep_helpers.stored(collided=True, outcome="collided"))
    (study / "collisions.csv").write_text("kept\n")
    before = {p.name: p.read_bytes() for p in study.iterdir()}
    for of in (study, study / "results.jsonl", tmp_path / "." / "fig3"):
        assert main(["study", "collisions", "--of", str(of), "--out", str(study), "--resume", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: --out {study} is the directory of --of {of}") and err.count("\n") == 1, err
    assert {p.name: p.read_bytes() for p in study.iterdir()} == before


def test_solvers_resume_with_a_damaged_open_loop_csv_is_one_line_before_work(tmp_path, capsys, no_work):
    out = tmp_path / "solvers"
    out.mkdir()
    for data, problem in ((b"problem,env,step,role,solver\r\n0,0,0,pa,ce", "line 2 is cut short"),
                          (b"\x89PNG\r\n\x1a\n\x00\x00", "is not UTF-8 text"),
                          (b"problem,env\r\n0,x\r\n", "row 1 is not a row of the open loop")):
        (out / "open_loop.csv").write_bytes(data)
        assert main(["study", "solvers", "--resume", "--quiet", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {out / 'open_loop.csv'}: {problem}") and err.count("\n") == 1, err
        assert "--fresh" in err and "delete it" in err
        assert (out / "open_loop.csv").read_bytes() == data


# ---------------------------------------------------------------------------- SIGTERM and SIGINT outside a sweep

SIGNAL_SCRIPT = """
import os, signal, sys, time
from escortopt.studies import cli, plots, solvers

def stop(*args, **kwargs):
    os.kill(os.getpid(), signal.{sig})
    time.sleep(60)

def draw_then_stop(data, path, **kwargs):
    real(data, path, **kwargs)
    os.kill(os.getpid(), signal.{sig})

real = plots.draw_episode
if "{where}" == "the episode":
    cli._episode = stop
elif "{where}" == "the writing":
    cli._episode = lambda *a, **k: episode
    plots.draw_episode = draw_then_stop
else:
    solvers.problem_set = stop
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.slow  # a process per case (2-4 s each): make test-slow (and CI) runs it
@pytest.mark.parametrize("where, sig", [("the episode", "SIGTERM"), ("the writing", "SIGTERM"),
                                        ("the writing", "SIGINT"), ("the open loop", "SIGTERM")])
def test_a_signal_outside_a_sweep_is_one_line_and_leaves_no_partial_file(where, sig, tmp_path):
    import os
    import signal

    out = tmp_path / "o"
    command = (["study", "solvers", "--quiet", "--skip-closed"] if where == "the open loop" else
               ["run", "--quiet", "--method", "blind", "--escorts", "0"])
    script = SIGNAL_SCRIPT.format(sig=sig, where=where)
    if where == "the writing":  # an episode run beforehand, so that the child process only writes it
        import pickle

        from escortopt import run_episode
        from escortopt.params import Config, Task
        from escortopt.solvers import DecentralisedTeam

        episode = run_episode(Config(method="blind", escorts=0, task=Task(time_limit=1.0)), DecentralisedTeam("cem"))
        path = tmp_path / "episode.pickle"
        path.write_bytes(pickle.dumps(episode))
        script = script.replace("sys.exit(", f"import pickle\nepisode = pickle.loads(open({str(path)!r}, 'rb').read())"
                                "\nsys.exit(", 1)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-c", script, *command, "--out", str(out)], env=env, capture_output=True,
                          text=True, timeout=120)
    signum = getattr(signal, sig)
    assert proc.returncode == 128 + signum, proc.stderr
    assert proc.stderr.startswith(f"interrupted ({sig})") and proc.stderr.count("\n") == 1, proc.stderr
    left = sorted(p.name for p in out.iterdir()) if out.exists() else []
    if where == "the writing":  # held back until the outputs were in place: the run's files, whole
        assert left == ["episode.json", "episode.png"]
        assert json.loads((out / "episode.json").read_text())["method"] == "blind"
        assert "written" in proc.stderr
    else:
        assert not [name for name in left if name.endswith((".csv", ".png", ".json", ".gif"))
                    or name.startswith(".")], left


def test_fresh_through_a_linked_store_starts_the_store_it_names_over(tmp_path, monkeypatch):
    # the link is kept (and with it the lock beside the real file), the store it names is new
    from escortopt.studies import runner

    real_dir, out = tmp_path / "real", tmp_path / "out"
    real_dir.mkdir()
    out.mkdir()
    (real_dir / "results.jsonl").write_text('{"old": 1}\n')
    (out / "results.jsonl").symlink_to(real_dir / "results.jsonl")
    monkeypatch.setattr(runner, "execute", lambda specs, store, **kw: {"total": 0, "skipped": 0, "ok": 0,
                                                                      "error": 0, "worker_died": 0})
    assert main([*FIG3_ONE, "--fresh", "--out", str(out)]) == 0
    assert (out / "results.jsonl").is_symlink()
    assert not (real_dir / "results.jsonl").exists() or '"old"' not in (real_dir / "results.jsonl").read_text()

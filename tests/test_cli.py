"""The command line, run as a user would: outputs written, bad input rejected cleanly."""

import json
import subprocess
import sys

import pytest

from studies.cli import main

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
    proc = subprocess.run([sys.executable, "-m", "studies.cli", "run", "--config", str(cfg),
                           "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "sensor.noise_std must be in [1e-06, 1e+06], got -1.0" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_method_is_rejected_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--method", "greedy"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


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
    table = md.read_text().splitlines()
    assert table[2].startswith("| figure |") and table[4 + len(figures)] == ""
    assert any(line.startswith("| dec_cem_step (") for line in table)
    assert 50 < figures["worker_peak_mb"]["median"] < 5000
    # the fast team is timed against Dec-CEM at its default budget, in the same run
    fast, k200 = figures["step_fast_team"], figures["dec_cem_step_k200"]
    assert fast["ratio_of"] == "dec_cem_step_k200"
    assert fast["ratio_vs_step"] == pytest.approx(fast["median"] / k200["median"])
    assert any(line.startswith("| step_fast_team (") and "x dec_cem_step_k200 |" in line for line in table)
    # the detection-aware SE step is timed beside the SE step, in the same run
    det = figures["dec_cem_step_detection"]
    assert det["ratio_vs_step"] == pytest.approx(det["median"] / figures["dec_cem_step"]["median"])
    assert "dec_cem_step" in capsys.readouterr().out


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
    from studies.bench import bench_context, scaling_table

    big = bench_context(n_objects=80)
    assert big.config.scenario.map_size == 200.0 and len(big.belief.info) == 80
    rows = scaling_table(1, objects=(20, 80), escorts=(1,), horizons=(5,), samples=(50,))
    assert [r["axis"] for r in rows] == ["objects", "objects", "escorts", "horizon", "samples"]
    assert rows[0]["vs_bench_setting"] == 1.0 and all(r["step_ms"] > 0 for r in rows)


def test_bench_drawing_flag_is_passed_on(monkeypatch):
    import studies.bench

    seen = {}
    monkeypatch.setattr(studies.bench, "run_bench", lambda **kw: seen.update(kw))
    assert main(["bench", "--repeats", "1", "--drawing"]) == 0 and seen["drawing"] is True
    assert main(["bench", "--repeats", "1"]) == 0 and seen["drawing"] is False


def test_drawing_row_times_the_figure_against_the_planning(small):
    from studies.bench import drawing_row, markdown

    row = drawing_row(n_objects=80, repeats=1, base=small(escorts=2, time_limit=3.0))
    assert row["figure"] == "draw_episode_80" and "200 m map with 80 objects (3 steps" in row["setting"]
    assert row["median"] > 0 and row["planning_s"] > 0 and row["steps"] == 3
    assert row["ratio_vs_planning"] == pytest.approx(row["median"] / row["planning_s"])
    table = markdown({"machine": {"python": "3", "numpy": "2"}, "figures": [row]})
    assert "x the episode's planning time |" in table

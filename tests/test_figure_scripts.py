"""The figure scripts of paper_figs/: a study directory or its store alike, --out, and one
line for a path they cannot use; the locks that leave no file behind; the command line's
help, --version and progress bar."""

import gzip
import json
import os
import runpy
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from escortopt.params import ConfigError
from escortopt.studies import files
from escortopt.studies.files import run_lock, store_lock, study_records, study_store
from escortopt.studies.store import ResultStore

from . import sweep_helpers
from .test_plots import synthetic  # noqa: F401  (the fixture: a small episode)

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ("fig3", "fig4", "estimators", "comms", "solvers", "samplers", "search", "moving", "protect", "vehicles",
           "episode")
STUDY_SCRIPTS = SCRIPTS[:-1]


def _script(name, argv, monkeypatch, capsys):
    """Run paper_figs/<name>.py in this process: (exit status, stdout, stderr)."""
    monkeypatch.setattr(sys, "argv", [f"{name}.py", *map(str, argv)])
    code = 0
    try:
        runpy.run_path(str(ROOT / "paper_figs" / f"{name}.py"), run_name="__main__")
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_every_figure_script_is_tested_here():
    assert {p.stem for p in (ROOT / "paper_figs").glob("*.py")} == set(SCRIPTS)


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_script_says_what_it_takes(name, monkeypatch, capsys):
    code, out, _ = _script(name, ["--help"], monkeypatch, capsys)
    assert code == 0 and "--out" in out
    text = " ".join(out.split())
    if name == "episode":
        assert "the directory 'escortopt run --out DIR' wrote, or the episode.json in it" in text
    else:
        assert "directory" in text and "results.jsonl or results.jsonl.gz" in text, text


def _one_line(code, out, err):
    assert code == 2 and out == "" and err.startswith("error: ") and err.count("\n") == 1, (code, out, err)
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("name", SCRIPTS)
def test_a_missing_path_or_a_directory_without_a_store_is_one_line(name, tmp_path, monkeypatch, capsys):
    png = tmp_path / "x.png"
    err = _one_line(*_script(name, [tmp_path / "nope", "--out", png], monkeypatch, capsys))
    assert str(tmp_path / "nope") in err
    empty = tmp_path / "empty"
    empty.mkdir()
    err = _one_line(*_script(name, [empty, "--out", png], monkeypatch, capsys))
    assert str(empty) in err and "no " in err
    not_a_store = tmp_path / "summary.csv"
    not_a_store.write_text("a,b\n1,2\n")
    err = _one_line(*_script(name, [not_a_store, "--out", png], monkeypatch, capsys))
    assert err.startswith(f"error: {not_a_store}: not a") and not png.exists()


@pytest.mark.parametrize("name", [s for s in STUDY_SCRIPTS if s != "solvers"])
def test_a_store_without_records_of_the_study_is_one_line(name, tmp_path, monkeypatch, capsys):
    ResultStore(tmp_path / "results.jsonl").append(sweep_helpers.stored(study="calibrate"))  # another study's
    for given in (tmp_path, tmp_path / "results.jsonl"):
        err = _one_line(*_script(name, [given, "--out", tmp_path / "x.png"], monkeypatch, capsys))
        assert err.startswith(f"error: {tmp_path / 'results.jsonl'}: no records of study"), err


def test_the_store_a_path_names():
    assert study_store(ROOT / "paper_figs" / "results" / "fig3", "fig3").name == "results.jsonl"
    assert study_store(ROOT / "paper_figs" / "results" / "comms", "comms").name == "results.jsonl.gz"
    given = ROOT / "paper_figs" / "results" / "comms" / "results.jsonl.gz"
    assert study_store(given, "comms") == given


def test_a_store_of_one_study_read_by_its_directory_or_its_file(tmp_path):
    record = {**sweep_helpers.stored("k1"), "study": "fig3"}
    with gzip.open(tmp_path / "results.jsonl.gz", "wt") as fh:
        fh.write(json.dumps(record) + "\n")
    for given in (tmp_path, tmp_path / "results.jsonl.gz"):
        store, records = study_records(given, "fig3")
        assert store == tmp_path / "results.jsonl.gz" and [r["key"] for r in records] == ["k1"]
    with pytest.raises(ConfigError, match="no records of study 'comms'"):
        study_records(tmp_path, "comms")
    os.mkfifo(tmp_path / "fifo.jsonl")
    with pytest.raises(ConfigError, match="not a regular file"):
        study_store(tmp_path / "fifo.jsonl", "fig3")


def test_the_episode_script_takes_its_directory_or_its_json_and_out(tmp_path, monkeypatch, capsys,
                                                                    synthetic):  # noqa: F811
    from escortopt.studies import plots

    drawn = []
    monkeypatch.setattr(plots, "draw_episode", lambda data, path: drawn.append((data, path)) or path)
    run = tmp_path / "run"
    run.mkdir()
    (run / "episode.json").write_text(json.dumps(synthetic))
    code, out, _ = _script("episode", [run, "--out", tmp_path / "a.png"], monkeypatch, capsys)
    assert code == 0 and out == f"wrote {tmp_path / 'a.png'}\n"
    code, out, _ = _script("episode", [run / "episode.json"], monkeypatch, capsys)
    assert code == 0 and out == f"wrote {run / 'episode.png'}\n"
    assert [path for _, path in drawn] == [tmp_path / "a.png", run / "episode.png"]
    assert drawn[0][0] == drawn[1][0] == synthetic
    (tmp_path / "bad.json").write_text("[1]")
    err = _one_line(*_script("episode", [tmp_path / "bad.json"], monkeypatch, capsys))
    assert "not an episode" in err


@pytest.mark.slow  # over 3 s a script: make test-slow (and CI) runs it
@pytest.mark.parametrize("name", STUDY_SCRIPTS)
def test_a_script_draws_the_same_from_the_directory_and_from_the_store(name, tmp_path):
    study = tmp_path / "results" / name
    shutil.copytree(ROOT / "paper_figs" / "results" / name, study)  # (moving.py writes its tables beside the store)
    if name == "search":
        shutil.copytree(ROOT / "paper_figs" / "results" / "fig3", tmp_path / "results" / "fig3")
    store = study / "results.jsonl"
    store = store if store.exists() else study / "results.jsonl.gz"
    runs = []
    for given, png in ((study, tmp_path / "a.png"), (store, tmp_path / "b.png")):
        proc = subprocess.run([sys.executable, str(ROOT / "paper_figs" / f"{name}.py"), str(given), "--out", str(png)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        runs.append(proc.stdout.replace(str(png), "PNG"))
    assert runs[0] == runs[1]
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


# ---------------------------------------------------------------------------- locks that leave no file


def test_a_lock_file_is_removed_by_its_holder(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    with store_lock(store):
        assert (tmp_path / "results.jsonl.lock").exists()
    with run_lock(tmp_path):
        assert (tmp_path / files.RUN_LOCK).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    (tmp_path / files.RUN_LOCK).touch()  # one left by an older version, or a killed process: taken, then removed
    with run_lock(tmp_path):
        pass
    assert not (tmp_path / files.RUN_LOCK).exists()


def _flock_after(monkeypatch, before):
    """files.fcntl.flock calling ``before()`` first, the first time only (another process's
    step between this one's open and its flock)."""
    real = files.fcntl.flock
    calls = []

    def flock(fd, op):
        if not calls:
            calls.append(fd)
            before()
        return real(fd, op)

    monkeypatch.setattr(files.fcntl, "flock", flock)
    return calls


def test_a_lock_of_a_file_its_holder_removed_is_taken_again_on_the_path(tmp_path, monkeypatch):
    import fcntl

    lock = tmp_path / files.RUN_LOCK
    calls = _flock_after(monkeypatch, lambda: lock.unlink())  # the holder released it: unlinked, then unlocked
    with run_lock(tmp_path):
        assert len(calls) == 1 and lock.exists()  # the path opened again: a new file, and it is the one held
        fd = os.open(lock, os.O_RDWR)
        try:
            with pytest.raises(BlockingIOError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(fd)
    assert not lock.exists()


def test_a_lock_taken_again_meets_the_new_holder(tmp_path, monkeypatch):
    import fcntl

    lock = tmp_path / files.RUN_LOCK
    other = []

    def someone_else_takes_it():  # the old holder unlinked it, and a third process made and holds a new one
        lock.unlink()
        fd = os.open(lock, os.O_RDWR | os.O_CREAT)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        other.append(fd)

    _flock_after(monkeypatch, someone_else_takes_it)
    try:
        with pytest.raises(ConfigError, match="another escortopt run is writing"):
            with run_lock(tmp_path):
                pass
        assert lock.exists()  # the holder's file, untouched by the one refused
    finally:
        os.close(other[0])


def test_the_lock_holds_one_at_a_time_while_holders_remove_it(tmp_path):
    """Threads (each its own open file, as processes are) taking and releasing one lock as
    fast as they can: never two inside at once, and no file left."""
    inside, most, taken = [0], [0], [0]
    guard = threading.Lock()

    def work():
        for _ in range(300):
            try:
                with run_lock(tmp_path):
                    with guard:
                        inside[0] += 1
                        most[0] = max(most[0], inside[0])
                        taken[0] += 1
                    with guard:
                        inside[0] -= 1
            except ConfigError:
                pass

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1 and taken[0] > 0
    assert not (tmp_path / files.RUN_LOCK).exists()


# ---------------------------------------------------------------------------- the command line


def test_the_help_names_the_commands_as_they_are(capsys):
    from escortopt.studies.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "The escortopt command line." in text and "``" not in text
    assert "pa-failures" in text and "pa_failures" not in text
    assert "docs/model.md" in text and "README table" not in text


def test_version(capsys):
    from importlib import metadata

    from escortopt.studies.cli import main

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith(f"escortopt {metadata.version('escortopt')}")


def test_the_progress_bar_ends_full_when_the_episode_ends_early(monkeypatch, capsys):
    import escortopt
    from escortopt.params import load_config
    from escortopt.studies import cli

    class Result:
        outcome = "reached"

    def episode(cfg, team, on_step):
        for k in range(40):
            on_step(k, 100)
        return Result()

    monkeypatch.setattr(escortopt, "run_episode", episode)
    assert cli._episode(load_config(None), progress=True).outcome == "reached"
    last = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert "40/40" in last and "reached at step 40" in last, last

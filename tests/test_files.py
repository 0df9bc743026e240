"""Every file a user names is checked before any work: a bad one gives one line naming it
and exit status 2, no traceback, nothing run.  A full disk stops a sweep cleanly; a
second sweep on a store that one is running on refuses (issue 11, item 5)."""

import errno
import fcntl
import functools
import json
import os
import pathlib
import subprocess
import sys

import pytest

from studies import cli, study_cli, sweep
from studies.cli import main
from studies.store import ResultStore

from . import sweep_helpers

TINY = ('[planner]\nsamples = 30\nelites = 5\niterations = 2\nrounds = 1\nhorizon = 6\n'
        '[task]\ntime_limit = 6.0\n')
FIG3 = ["study", "fig3", "--envs", "1", "--escorts", "1", "--methods", "blind,se", "--quiet", "--workers", "1"]


def _no_work(*args, **kwargs):
    raise AssertionError("work started before the files were checked")


@pytest.fixture
def no_work(monkeypatch):
    """Every command's work fails the test if it starts."""
    import escortopt.export
    from studies import bench, calibrate, solver_study

    monkeypatch.setattr(cli, "_episode", _no_work)
    monkeypatch.setattr(study_cli, "execute", _no_work)
    monkeypatch.setattr(solver_study, "problem_set", _no_work)
    monkeypatch.setattr(calibrate, "calibration_jobs", _no_work)
    monkeypatch.setattr(bench, "run_bench", _no_work)
    monkeypatch.setattr(escortopt.export, "export_models", _no_work)


def one_error_line(capsys, *names) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.startswith("error: ") and err.endswith("\n") and err.count("\n") == 1, err
    for name in names:
        assert str(name) in err, err
    return err


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


# ---------------------------------------------------------------------------- a full disk


def test_a_full_disk_stops_the_sweep_with_one_line_and_no_torn_record(tmp_path, monkeypatch, capsys, tiny):
    import studies.store

    out = tmp_path / "out"
    real = studies.store._write_all
    writes = []

    def fills_up(fd, data):
        writes.append(data)
        if len(writes) < 3:
            return real(fd, data)
        os.write(fd, data[:20])  # part of the record reached the disk, then it was full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(studies.store, "_write_all", fills_up)
    monkeypatch.setattr(study_cli, "execute", functools.partial(sweep.execute, worker_fn=sweep_helpers.instant))
    args = ["study", "fig3", "--envs", "2", "--escorts", "1,2", "--methods", "blind,se", "--quiet", "--workers", "1",
            "--config", str(tiny), "--out", str(out)]
    assert main(args) == 2
    store = out / "results.jsonl"
    err = one_error_line(capsys, f"{store}: disk full (No space left on device)")
    assert "--resume" in err
    data = store.read_bytes()
    assert data.endswith(b"\n") and data.count(b"\n") == 2  # the two records before it, whole
    assert [json.loads(line)["status"] for line in data.splitlines()] == ["ok", "ok"]
    assert not (out / "runs.csv").exists()
    # space freed: --resume runs the rest, each run recorded once
    monkeypatch.setattr(studies.store, "_write_all", real)
    assert main(args + ["--resume"]) == 0
    keys = [r["key"] for r in ResultStore(store).records()]
    assert len(keys) == len(set(keys)) == 6 and "2 already done" in capsys.readouterr().out


def test_any_failed_append_leaves_the_store_as_it_was(tmp_path, monkeypatch):
    import studies.store

    store = ResultStore(tmp_path / "r.jsonl")
    store.append({"key": "a", "status": "ok"})
    before = store.path.read_bytes()

    def io_error(fd, data):
        os.write(fd, data[:5])
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(studies.store, "_write_all", io_error)
    with pytest.raises(OSError):
        store.append({"key": "b", "status": "ok"})
    assert store.path.read_bytes() == before
    from escortopt.params import Config, ConfigError
    from studies.fig3 import fig3_study

    specs = fig3_study(Config(), envs=1, escorts=(1,), methods=("blind",)).runs()
    with pytest.raises(ConfigError, match=r"r\.jsonl: cannot append a record \(Input/output error\)"):
        sweep.execute(specs, store, workers=1, progress=False, worker_fn=sweep_helpers.instant)
    assert store.path.read_bytes() == before

"""Every file a user names is checked before any work: a bad one gives one line naming it
and exit status 2, no traceback, nothing run.  A full disk stops a sweep cleanly; a
second sweep on a store that one is running on refuses."""

import errno
import fcntl
import functools
import json
import os
import pathlib
import subprocess
import sys

import pytest

from escortopt.studies import cli, runner, sweep
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore

from . import sweep_helpers

TINY = ('[planner]\nrounds = 1\nhorizon = 6\n[solvers.cem]\nsamples = 30\nelites = 5\niterations = 2\n'
        '[task]\ntime_limit = 6.0\n')
FIG3 = ["study", "fig3", "--envs", "1", "--escorts", "1", "--methods", "blind,se", "--quiet", "--workers", "1"]


def _no_work(*args, **kwargs):
    raise AssertionError("work started before the files were checked")


@pytest.fixture
def no_work(monkeypatch):
    """Every command's work fails the test if it starts."""
    import escortopt.export
    from escortopt.studies import bench, calibrate
    from escortopt.studies import solvers as solver_study

    monkeypatch.setattr(cli, "_episode", _no_work)
    monkeypatch.setattr(runner, "execute", _no_work)
    monkeypatch.setattr(solver_study, "problem_set", _no_work)
    monkeypatch.setattr(calibrate, "runs", _no_work)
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


# ---------------------------------------------------------------------------- config files


def _unreadable(path, monkeypatch):
    path.write_text(TINY)
    path.chmod(0)
    if os.geteuid() == 0:  # root reads it anyway: make opening it fail as it would for a user
        real = os.open

        def refuse(file, *args, **kwargs):
            if pathlib.Path(file) == path:
                raise PermissionError(errno.EACCES, "Permission denied", str(file))
            return real(file, *args, **kwargs)

        monkeypatch.setattr(os, "open", refuse)


CONFIG_CASES = {
    "missing": (lambda p, mp: None, "does not exist"),
    "directory": (lambda p, mp: p.mkdir(), "is a directory"),
    "unreadable": (_unreadable, "cannot be read (Permission denied)"),
    "not utf-8": (lambda p, mp: p.write_bytes(b"[planner]\nsamples = 30 # \xff\xfe\n"), "not UTF-8 text"),
    "not toml": (lambda p, mp: p.write_text("[planner\nsamples = 30\n"), "is not valid TOML"),
    "too big": (lambda p, mp: p.write_bytes(TINY.encode() + b"#" * (16 * 2**20)),
                f"is larger than 16 MiB ({len(TINY) + 16 * 2**20} bytes)"),
}


@pytest.mark.parametrize("case", CONFIG_CASES)
@pytest.mark.parametrize("command", [["run", "--quiet"], ["config"], FIG3, ["calibrate", "--seeds", "1"],
                                     ["study", "solvers", "--quiet"]])
def test_a_bad_config_file_is_one_line_naming_it(case, command, tmp_path, monkeypatch, capsys, no_work):
    path = tmp_path / "c.toml"
    make, reason = CONFIG_CASES[case]
    make(path, monkeypatch)
    out = tmp_path / "out"
    args = command + ["--config", str(path)] + ([] if command == ["config"] else ["--out", str(out)])
    assert main(args) == 2
    assert reason in one_error_line(capsys, f"config file {str(path)!r}")
    assert not out.exists()


def test_a_bad_config_file_exits_2_without_traceback_as_a_process(tmp_path):
    path = tmp_path / "c.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n")
    proc = subprocess.run([sys.executable, "-m", "escortopt.studies.cli", "config", "--config", str(path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == f"error: config file {str(path)!r} is not UTF-8 text (byte 0x89 at offset 0)\n"


def _bounded(args, timeout=60):
    """The command line as a process that cannot hang the test or eat the machine: killed
    after ``timeout`` s, and its address space capped at 2 GiB (reading /dev/zero into
    memory fails there instead of growing at 300 MB/s)."""
    import resource

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, 2 * 2**30))

    return subprocess.run([sys.executable, "-m", "escortopt.studies.cli", *args], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=cap)


def _fifo(path):
    os.mkfifo(path)
    return path


def _device(path):
    path.symlink_to("/dev/zero")
    return path


@pytest.mark.parametrize("make, kind, command", [
    (_fifo, "a FIFO", ["config"]),
    (_fifo, "a FIFO", ["run", "--quiet"]),
    (_device, "a character device", ["run", "--quiet"]),
    (lambda p: pathlib.Path("/dev/zero"), "a character device", ["config"]),
])
def test_a_config_that_never_ends_is_refused_at_once(make, kind, command, tmp_path):
    """A FIFO would block the read forever and /dev/zero would fill the memory: only a
    regular file is read, checked on the open file before a byte is read."""
    path = make(tmp_path / "c.toml")
    out = tmp_path / "out"
    proc = _bounded([*command, "--config", str(path)] + ([] if command == ["config"] else ["--out", str(out)]))
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    assert proc.stderr == f"error: config file {str(path)!r} is not a regular file ({kind})\n"
    assert not out.exists()


def test_a_config_at_the_size_cap_is_read(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_bytes(TINY.encode() + b"#" * (16 * 2**20 - len(TINY)))
    assert path.stat().st_size == 16 * 2**20
    assert main(["config", "--config", str(path)]) == 0
    assert "samples = 30" in capsys.readouterr().out


# ---------------------------------------------------------------------------- output directories


def _unwritable(path, monkeypatch):
    path.mkdir(parents=True)
    path.chmod(0o555)
    if os.geteuid() == 0:  # root writes anyway: make the write test fail as it would for a user
        import escortopt.studies.files

        def refuse(*args, dir=None, **kwargs):
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))

        monkeypatch.setattr(escortopt.studies.files.tempfile, "NamedTemporaryFile", refuse)


OUT_CASES = {
    "under a file": (lambda p, mp: p.parent.write_text("x"), "cannot be created (Not a directory)"),
    "a file": (lambda p, mp: p.parent.mkdir() or p.write_text("x"), "is not a directory"),
    "unwritable": (_unwritable, "cannot be written (Permission denied)"),
}
OUT_COMMANDS = {
    "run": ["run", "--quiet", "--out"],
    "fig3": [*FIG3, "--out"],
    "solvers": ["study", "solvers", "--quiet", "--out"],
    "calibrate": ["calibrate", "--seeds", "1", "--out"],
    "export": ["export", "--out"],
    "bench json": ["bench", "--json"],
}


@pytest.mark.parametrize("case", OUT_CASES)
@pytest.mark.parametrize("command", OUT_COMMANDS)
def test_a_bad_output_directory_is_one_line_naming_it(case, command, tmp_path, monkeypatch, capsys, no_work, tiny):
    out = tmp_path / "sub" / "out"
    make, reason = OUT_CASES[case]
    make(out, monkeypatch)
    target = out / "bench.json" if command == "bench json" else out
    extra = ["--config", str(tiny)] if command in ("run", "fig3", "solvers", "calibrate") else []
    try:
        assert main(OUT_COMMANDS[command] + [str(target)] + extra) == 2
        assert reason in one_error_line(capsys, repr(str(out)))
    finally:
        if out.is_dir():
            out.chmod(0o755)


def test_an_output_file_that_is_a_directory_is_refused(tmp_path, capsys, no_work):
    assert main(["bench", "--markdown", str(tmp_path)]) == 2
    assert "is a directory" in one_error_line(capsys, repr(str(tmp_path)))


# ---------------------------------------------------------------------------- stores to resume


def _store(out, lines: bytes):
    out.mkdir()
    (out / "results.jsonl").write_bytes(lines)


def _rec(study, key="k1"):
    return json.dumps(sweep_helpers.stored(key, study)).encode() + b"\n"


STORE_CASES = {
    "another study": (lambda out: _store(out, _rec("fig3") + _rec("fig4", "k2")),
                      "not a store of study 'fig3' (record 2 is of study 'fig4')"),
    "not json lines": (lambda out: _store(out, b"method,escorts\nse,2\nblind,0\n"), "line 1 is not valid JSON"),
    "json, not records": (lambda out: _store(out, b"[1, 2]\n{}\n"),
                          "line 1 is not a run record (a JSON array, not an object)"),
    "not utf-8": (lambda out: _store(out, b"\x1f\x8b\x08\x00 gzip bytes\n"),
                  "line 1 is not UTF-8 text (byte 0x8b at offset 1)"),
    "a directory": (lambda out: (out / "results.jsonl").mkdir(parents=True),
                    "not a store of study 'fig3' (not a file)"),
}
"""What each kind of file to resume that is no store of this study gives (after its name)."""


@pytest.mark.parametrize("case", STORE_CASES)
def test_resuming_a_store_of_another_study_is_refused(case, tmp_path, capsys, no_work, tiny):
    out = tmp_path / "out"
    make, reason = STORE_CASES[case]
    make(out)
    store = out / "results.jsonl"
    before = store.read_bytes() if store.is_file() else None
    assert main([*FIG3, "--config", str(tiny), "--out", str(out), "--resume"]) == 2
    assert reason in one_error_line(capsys, f"{store}: {reason}")
    assert (store.read_bytes() if store.is_file() else None) == before  # not repaired, not touched


def test_resuming_a_store_of_this_study_with_a_torn_last_line_is_accepted(tmp_path, monkeypatch, capsys, tiny):
    out = tmp_path / "out"
    _store(out, _rec("fig3") + b'{"key": "k2", "st')
    monkeypatch.setattr(runner, "execute", functools.partial(sweep.execute, worker_fn=sweep_helpers.instant))
    assert main([*FIG3, "--config", str(tiny), "--out", str(out), "--resume"]) == 0
    assert len(ResultStore(out / "results.jsonl").records()) == 3  # the torn line repaired, two runs added


def test_fresh_refuses_to_discard_a_directory(tmp_path, capsys, no_work, tiny):
    out = tmp_path / "out"
    (out / "results.jsonl").mkdir(parents=True)
    assert main([*FIG3, "--config", str(tiny), "--out", str(out), "--fresh"]) == 2
    one_error_line(capsys, out / "results.jsonl")
    assert (out / "results.jsonl").is_dir()


# ---------------------------------------------------------------------------- the store lock


def _hold_lock(out):
    out.mkdir(exist_ok=True)
    fd = os.open(out / "results.jsonl.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise
    return fd


@pytest.mark.parametrize("flags", [[], ["--resume"], ["--fresh"]])
def test_a_second_sweep_on_a_locked_store_refuses(flags, tmp_path, capsys, no_work, tiny):
    out = tmp_path / "out"
    fd = _hold_lock(out)
    ResultStore(out / "results.jsonl").append(sweep_helpers.stored())
    before = (out / "results.jsonl").read_bytes()
    try:
        assert main([*FIG3, "--config", str(tiny), "--out", str(out), *flags]) == 2
        assert "another sweep is running" in one_error_line(capsys, out / "results.jsonl")
        assert (out / "results.jsonl").read_bytes() == before  # --fresh did not discard it
        # the solver study refuses before its open-loop part too
        assert main(["study", "solvers", "--quiet", "--config", str(tiny), "--out", str(out), "--resume"]) == 2
        one_error_line(capsys, out / "results.jsonl")
    finally:
        os.close(fd)


def test_a_second_sweep_process_refuses_while_the_lock_is_held(tmp_path, tiny):
    out = tmp_path / "out"
    fd = _hold_lock(out)
    try:
        proc = subprocess.run([sys.executable, "-m", "escortopt.studies.cli", *FIG3, "--config", str(tiny),
                               "--out", str(out), "--resume"], capture_output=True, text=True, timeout=120)
    finally:
        os.close(fd)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"error: {out / 'results.jsonl'}: another sweep") and proc.stderr.count("\n") == 1
    assert not (out / "results.jsonl").exists()


def test_the_lock_is_held_for_the_whole_sweep_and_released_after(tmp_path, monkeypatch, tiny):
    out = tmp_path / "out"
    seen = []

    def execute(specs, store, **kw):
        with pytest.raises(BlockingIOError):
            os.close(_hold_lock(out))
        seen.append(len(specs))
        return sweep.execute(specs, store, **kw, worker_fn=sweep_helpers.instant)

    monkeypatch.setattr(runner, "execute", execute)
    assert main([*FIG3, "--config", str(tiny), "--out", str(out)]) == 0
    assert seen == [2]
    os.close(_hold_lock(out))  # released: a later sweep may take it


# ---------------------------------------------------------------------------- a full disk


def test_a_full_disk_stops_the_sweep_with_one_line_and_no_torn_record(tmp_path, monkeypatch, capsys, tiny):
    import escortopt.studies.store

    out = tmp_path / "out"
    real = escortopt.studies.store._write_all
    writes = []

    def fills_up(fd, data):
        writes.append(data)
        if len(writes) < 3:
            return real(fd, data)
        os.write(fd, data[:20])  # part of the record reached the disk, then it was full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(escortopt.studies.store, "_write_all", fills_up)
    monkeypatch.setattr(runner, "execute", functools.partial(sweep.execute, worker_fn=sweep_helpers.instant))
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
    monkeypatch.setattr(escortopt.studies.store, "_write_all", real)
    assert main([*args, "--resume"]) == 0
    keys = [r["key"] for r in ResultStore(store).records()]
    assert len(keys) == len(set(keys)) == 6 and "2 already done" in capsys.readouterr().out


def test_any_failed_append_leaves_the_store_as_it_was(tmp_path, monkeypatch):
    import escortopt.studies.store

    store = ResultStore(tmp_path / "r.jsonl")
    store.append({"key": "a", "status": "ok"})
    before = store.path.read_bytes()

    def io_error(fd, data):
        os.write(fd, data[:5])
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(escortopt.studies.store, "_write_all", io_error)
    with pytest.raises(OSError):
        store.append({"key": "b", "status": "ok"})
    assert store.path.read_bytes() == before
    from escortopt.params import Config, ConfigError
    from escortopt.studies.fig3 import fig3_study

    specs = fig3_study(Config(), envs=1, escorts=(1,), methods=("blind",)).runs()
    with pytest.raises(ConfigError, match=r"r\.jsonl: cannot append a record \(Input/output error\)"):
        sweep.execute(specs, store, workers=1, progress=False, worker_fn=sweep_helpers.instant)
    assert store.path.read_bytes() == before

"""A damaged store (a garbage, non-UTF-8 or non-object line, an ok record without its
tags) is one clear error naming the file and the line on every reader, exit status 2 and
no traceback; ``escortopt repair`` sets the bad lines aside so that ``--resume`` re-runs
their runs.  A line cut short by a kill (the last, unterminated one) stays tolerated."""

import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest

from escortopt.studies import runner, sweep
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore

from . import sweep_helpers
from .test_files import one_error_line

ROOT = Path(__file__).resolve().parents[1]
TINY = ('[planner]\nsamples = 30\nelites = 5\niterations = 2\nrounds = 1\nhorizon = 6\n'
        '[task]\ntime_limit = 6.0\n')
FIG3 = ["study", "fig3", "--envs", "2", "--escorts", "1", "--methods", "blind,se", "--quiet", "--workers", "1"]


def _without_tags(line: bytes) -> bytes:
    rec = json.loads(line)
    del rec["tags"]
    return json.dumps(rec).encode()


BAD_LINES = {
    "garbage": (lambda line: b"method,escorts,env", "line 2 is not valid JSON"),
    "not utf-8": (lambda line: b'{"key": "\xff\xfe"}', "line 2 is not UTF-8 text (byte 0xff at offset 9)"),
    "a JSON array": (lambda line: b"[1, 2]", "line 2 is not a run record (a JSON array, not an object)"),
    "a JSON string": (lambda line: b'"x"', "line 2 is not a run record (a JSON string, not an object)"),
    "an ok record without tags": (_without_tags, "line 2 is not a run record (an ok record without 'tags')"),
}
"""Each kind of bad line (made from the good line 2 it replaces) and what the error says of it."""

SUBPROCESS_KINDS = [k if k in ("garbage", "an ok record without tags") else pytest.param(k, marks=pytest.mark.slow)
                    for k in BAD_LINES]
"""The kinds the tests that start a process (about 4 s each) take in the default run: two
of them (the rest with make test-slow, and in CI)."""


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture
def instant(monkeypatch):
    """Sweeps record without running episodes."""
    monkeypatch.setattr(runner, "execute", functools.partial(sweep.execute, worker_fn=sweep_helpers.instant))


def _damaged(tmp_path, tiny, kind) -> Path:
    """A Fig. 3 store of 4 runs whose line 2 (of 4) is bad; returns its directory."""
    out = tmp_path / "fig3"
    assert main([*FIG3, "--config", str(tiny), "--out", str(out)]) == 0
    store = out / "results.jsonl"
    lines = store.read_bytes().splitlines()
    assert len(lines) == 4
    lines[1] = BAD_LINES[kind][0](lines[1])
    store.write_bytes(b"\n".join(lines) + b"\n")
    return out


@pytest.mark.parametrize("kind", BAD_LINES)
def test_a_bad_line_is_one_error_naming_the_file_and_line(kind, tmp_path, tiny, instant):
    from escortopt.studies.store import StoreError

    store = _damaged(tmp_path, tiny, kind) / "results.jsonl"
    with pytest.raises(StoreError) as err:
        ResultStore(store).records()
    assert str(err.value).startswith(f"{store}: {BAD_LINES[kind][1]}")
    assert err.value.line == 2 and "escortopt repair" in str(err.value)


@pytest.mark.parametrize("kind", SUBPROCESS_KINDS)
def test_the_fig3_script_reports_a_bad_line_in_one_line(kind, tmp_path, tiny, instant):
    store = _damaged(tmp_path, tiny, kind) / "results.jsonl"
    proc = subprocess.run([sys.executable, str(ROOT / "paper_figs" / "fig3.py"), str(store), "--out",
                           str(tmp_path / "fig3.png")], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith(f"error: {store}: {BAD_LINES[kind][1]}") and proc.stderr.count("\n") == 1
    assert not (tmp_path / "fig3.png").exists()


@pytest.mark.parametrize("kind", BAD_LINES)
def test_rerun_reports_a_bad_line_in_one_line(kind, tmp_path, tiny, instant, capsys, monkeypatch):
    store = _damaged(tmp_path, tiny, kind) / "results.jsonl"
    capsys.readouterr()
    monkeypatch.setattr(sweep, "run_one", sweep_helpers.instant)  # nothing is re-run for real
    assert main(["rerun", str(store), "--sample", "1"]) == 2
    assert BAD_LINES[kind][1] in one_error_line(capsys, store)


@pytest.mark.parametrize("kind", BAD_LINES)
def test_collisions_of_a_damaged_store_report_it_in_one_line(kind, tmp_path, tiny, instant, capsys):
    out = _damaged(tmp_path, tiny, kind)
    capsys.readouterr()
    assert main(["study", "collisions", "--of", str(out), "--out", str(tmp_path / "c"), "--quiet"]) == 2
    assert BAD_LINES[kind][1] in one_error_line(capsys, out / "results.jsonl")
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("kind", BAD_LINES)
def test_resuming_a_damaged_store_reports_it_in_one_line_and_touches_nothing(kind, tmp_path, tiny, instant, capsys):
    out = _damaged(tmp_path, tiny, kind)
    store = out / "results.jsonl"
    before = store.read_bytes()
    capsys.readouterr()
    assert main([*FIG3, "--config", str(tiny), "--out", str(out), "--resume"]) == 2
    err = one_error_line(capsys, store)
    assert BAD_LINES[kind][1] in err and f"escortopt repair {store}" in err
    assert store.read_bytes() == before


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
@pytest.mark.parametrize("kind", SUBPROCESS_KINDS)
def test_repair_sets_bad_lines_aside_and_resume_reruns_their_runs(kind, tmp_path, tiny, instant, capsys):
    out = _damaged(tmp_path, tiny, kind)
    store = out / "results.jsonl"
    lines = store.read_bytes().splitlines()
    capsys.readouterr()
    assert main(["repair", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"{store}: set 1 bad line aside (line 2) in {store}.bad; 3 records kept" in said
    assert store.read_bytes().splitlines() == [lines[0], *lines[2:]]
    assert len(ResultStore(store).records()) == 3
    (header, aside) = (out / "results.jsonl.bad").read_bytes().splitlines()
    assert header.startswith(b"# ") and aside.split(b"\t", 2) == [b"2", BAD_LINES[kind][1].encode()[7:], lines[1]]
    assert main([*FIG3, "--config", str(tiny), "--out", str(out), "--resume"]) == 0
    assert "runs: 4 (3 already done, 1 ok, 0 failed)" in capsys.readouterr().out
    latest = ResultStore(store).latest()
    assert len(latest) == 4 and all(r["status"] == "ok" for r in latest.values())
    assert main(["repair", str(store)]) == 0  # a valid store: nothing to do
    assert "nothing to repair" in capsys.readouterr().out
    assert len((out / "results.jsonl.bad").read_bytes().splitlines()) == 2


def test_repair_sets_a_torn_last_line_aside_too(tmp_path, tiny, instant, capsys):
    out = _damaged(tmp_path, tiny, "garbage")
    store = out / "results.jsonl"
    with store.open("ab") as fh:
        fh.write(b'{"key": "k5", "st')
    assert main(["repair", str(store)]) == 0
    assert "set 2 bad lines aside (lines 2, 5)" in capsys.readouterr().out
    assert len(ResultStore(store).records()) == 3


def test_a_torn_last_line_is_still_tolerated_even_cut_inside_a_character(tmp_path):
    store = ResultStore(tmp_path / "results.jsonl")
    rec = sweep_helpers.instant({"key": "a", "study": "fig3", "tags": {"method": "se", "escorts": 1, "env": 0},
                                 "solver": "cem", "config": {"seed": 0}})
    store.append(rec)
    with store.path.open("ab") as fh:
        fh.write(json.dumps({**rec, "key": "b", "error": "é"}, ensure_ascii=False).encode()[:-3])
    with pytest.warns(UserWarning, match="truncated"):
        assert [r["key"] for r in store.records()] == ["a"]


def test_repair_refuses_a_compressed_store_and_a_locked_one(tmp_path, tiny, instant, capsys):
    import gzip

    from .test_files import _hold_lock

    out = _damaged(tmp_path, tiny, "garbage")
    store = out / "results.jsonl"
    gz = tmp_path / "results.jsonl.gz"
    gz.write_bytes(gzip.compress(store.read_bytes()))
    assert main(["repair", str(gz)]) == 2
    assert "compressed" in one_error_line(capsys, gz)
    fd = _hold_lock(out)
    try:
        assert main(["repair", str(out)]) == 2
        assert "another sweep is running" in one_error_line(capsys, store)
    finally:
        import os

        os.close(fd)
    assert main(["repair", str(tmp_path / "nope")]) == 2
    assert "no store" in one_error_line(capsys, tmp_path / "nope")


@pytest.mark.slow  # a process per script (about 2 s each): make test-slow (and CI) runs it
@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "paper_figs").glob("*.py")
                                          if "study_records" in p.read_text()))
def test_every_figure_script_that_reads_a_store_reports_a_damaged_one_in_one_line(script, tmp_path):
    store = tmp_path / "results.jsonl"
    store.write_bytes(json.dumps(sweep_helpers.stored("k1")).encode() + b"\n[1, 2]\n" +
                      json.dumps(sweep_helpers.stored("k2")).encode() + b"\n")
    proc = subprocess.run([sys.executable, str(ROOT / "paper_figs" / script), str(tmp_path), "--out",
                           str(tmp_path / "x.png")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr == (f"error: {store}: line 2 is not a run record (a JSON array, not an object) (a damaged "
                           f"store: escortopt repair {store} sets its bad lines aside, then --resume re-runs their "
                           "runs)\n")


def test_a_record_json_cannot_hold_is_refused_naming_the_field_and_nothing_is_written(tmp_path):
    from escortopt.studies.store import UnstorableRecord

    store = ResultStore(tmp_path / "results.jsonl")
    store.append(sweep_helpers.stored("a"))
    before = store.path.read_bytes()
    for value, problem in ((float("inf"), "record field 'min_clearance' is not finite (inf)"),
                           ({"x": [1.0, float("nan")]}, "record field 'min_clearance.x[1]' is not finite (nan)"),
                           (b"bytes", "record field 'min_clearance' cannot be stored as JSON (a bytes)")):
        with pytest.raises(UnstorableRecord) as err:
            store.append(sweep_helpers.stored("b", min_clearance=value))
        assert str(err.value).startswith(problem)
    assert store.path.read_bytes() == before


# ---------------------------------------------------------------------------- a store reached through a link


def test_repair_through_a_symlink_repairs_the_real_store_and_keeps_the_link(tmp_path, tiny, instant, capsys):
    out = _damaged(tmp_path, tiny, "garbage")
    real = (out / "results.jsonl").resolve()
    lines = real.read_bytes().splitlines()
    (tmp_path / "elsewhere").mkdir()
    link = tmp_path / "elsewhere" / "results.jsonl"
    link.symlink_to(real)
    assert main(["repair", str(link)]) == 0
    assert link.is_symlink() and link.resolve() == real
    assert real.read_bytes().splitlines() == [lines[0], *lines[2:]]
    assert (out / "results.jsonl.bad").is_file() and not (tmp_path / "elsewhere" / "results.jsonl.bad").exists()
    assert f"in {real}.bad" in capsys.readouterr().out


def test_the_store_lock_is_the_real_files_whatever_the_path(tmp_path):
    from escortopt.params import ConfigError
    from escortopt.studies.files import store_lock

    real = tmp_path / "a" / "results.jsonl"
    real.parent.mkdir()
    ResultStore(real).append(sweep_helpers.stored())
    (tmp_path / "b").symlink_to(tmp_path / "a")  # the directory through a link
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "results.jsonl").symlink_to(real)  # the file through a link
    paths = [real, tmp_path / "b" / "results.jsonl", tmp_path / "c" / "results.jsonl",
             tmp_path / "a" / ".." / "a" / "results.jsonl"]
    for held in paths:
        with store_lock(ResultStore(held)):
            for other in paths:
                with pytest.raises(ConfigError, match="another sweep is running"):
                    with store_lock(ResultStore(other)):
                        pass


# ---------------------------------------------------------------------------- a repair that cannot write


def _fail(errno_, only=None):
    """A stand-in for os.replace or os.fsync that fails with ``errno_`` (only when
    replacing ``only``, if given)."""
    import errno
    import os

    real_replace = os.replace

    def fail(*args, **kwargs):
        if only is None or Path(args[1]) == only:
            raise OSError(getattr(errno, errno_), os.strerror(getattr(errno, errno_)))
        return real_replace(*args, **kwargs)
    return fail


@pytest.mark.parametrize("failure", ["the store's rename is refused", "every rename is refused", "the disk is full",
                                     "the side file is a directory"])
def test_a_repair_that_cannot_write_is_one_line_and_a_retry_sets_each_line_aside_once(failure, tmp_path, tiny,
                                                                                      instant, capsys, monkeypatch):
    import os

    out = _damaged(tmp_path, tiny, "garbage")
    store = out / "results.jsonl"
    side = out / "results.jsonl.bad"
    lines = store.read_bytes().splitlines()
    before = store.read_bytes()
    capsys.readouterr()
    with monkeypatch.context() as m:
        if failure == "the store's rename is refused":
            m.setattr(os, "replace", _fail("EROFS", only=store.resolve()))
            said = "Read-only file system"
        elif failure == "every rename is refused":
            m.setattr(os, "replace", _fail("EROFS"))
            said = "Read-only file system"
        elif failure == "the disk is full":
            m.setattr(os, "fsync", _fail("ENOSPC"))
            said = "No space left on device"
        else:
            side.mkdir()
            said = f"{side} is not a regular file (a directory)"
        assert main(["repair", str(out)]) == 2
        assert said in one_error_line(capsys, store)
    assert store.read_bytes() == before
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left
    if side.is_dir():
        side.rmdir()
    assert main(["repair", str(out)]) == 0
    assert store.read_bytes().splitlines() == [lines[0], *lines[2:]]
    (header, aside) = side.read_bytes().splitlines()  # the bad line once
    assert header.startswith(b"# ") and aside == b"2\tis not valid JSON\t" + lines[1]


# ---------------------------------------------------------------------------- CSV files


def test_write_csv_replaces_the_file_whole_or_leaves_it_as_it_was(tmp_path, monkeypatch):
    import csv
    import errno
    import os

    from escortopt.params import ConfigError
    from escortopt.studies.store import read_csv, write_csv

    path = write_csv([{"a": 1, "b": "x"}], tmp_path / "t.csv")
    before = path.read_bytes()

    def disk_full(self, rows):
        self.writerow(rows[0])  # a row reached the file, then the disk was full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with monkeypatch.context() as m:
        m.setattr(csv.DictWriter, "writerows", disk_full)
        with pytest.raises(ConfigError, match=r"t\.csv: cannot be written \(No space left on device\)"):
            write_csv([{"a": 2, "b": "y"}] * 3, path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["t.csv"]
    assert read_csv(write_csv([{"a": 2, "b": "y"}] * 3, path)) == [{"a": 2, "b": "y"}] * 3


CSV_DAMAGE = {
    "cut short": (lambda data: data[:-7], "line 3 is cut short (no line end)"),
    "a row cut short": (lambda data: data[:data.rindex(b",")] + b"\r\n", "line 3 has 2 fields, not 3"),
    "binary": (lambda data: b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\r\n", "is not UTF-8 text"),
    "NUL bytes": (lambda data: data.replace(b"x", b"\x00"), "is not a CSV file"),
}


@pytest.mark.parametrize("kind", CSV_DAMAGE)
def test_a_damaged_csv_is_one_error_naming_the_file(kind, tmp_path):
    from escortopt.params import ConfigError
    from escortopt.studies.store import read_csv, write_csv

    path = write_csv([{"a": 1, "b": "x", "c": 0.123456789}, {"a": 2, "b": "xy", "c": 0.987654321}],
                     tmp_path / "t.csv")
    path.write_bytes(CSV_DAMAGE[kind][0](path.read_bytes()))
    with pytest.raises(ConfigError) as err:
        read_csv(path)
    assert str(err.value).startswith(f"{path}: {CSV_DAMAGE[kind][1]}") and "\n" not in str(err.value), err.value

"""The results store: one JSON line per finished run, appended and flushed by the parent.

Only the parent process writes.  Every record is written as one line, flushed and fsynced
before the next run is awaited, so a sweep that is killed loses at most the runs that
were still executing.  A truncated last line (a kill in the middle of a write: the
last line, unterminated) is tolerated on reading; a write that fails (a full disk) is
cut back, leaving no torn line.  Every other line is checked when it is read
(:func:`record_problem`: the fields the readers use, with their types); a bad one (a
garbage, non-UTF-8 or non-object line, an ok record without its tags...) is a
:class:`StoreError` naming the file and the line, which every command prints as one line
with exit status 2.  ``escortopt repair`` sets the bad lines aside in ``<store>.bad``
(:meth:`ResultStore.set_aside_bad_lines`), after which ``--resume`` re-runs the runs
they held.  A key may appear more than once (a failed run that was retried on ``--resume``);
the LAST record of a key is the one that counts.  A store whose name ends in ``.gz`` (a
compressed copy, for committing large stores) can be read, not appended to.  A record
JSON cannot hold (a NaN, a value of another type) is refused, naming the field
(:class:`UnstorableRecord`): the sweep stores the run's error record instead.
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import io
import json
import math
import os
import sys
import tempfile
import time
import warnings
import zlib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from escortopt.params import ConfigError

from .keys import current_key

__all__ = ["ResultStore", "StoreError", "UnstorableRecord", "current_key", "flatten", "parse_line", "read_csv",
           "record_problem", "run_script", "stored_results", "unstorable_field", "write_csv"]


class StoreError(ConfigError):
    """A store that cannot be read as run records: names the file and, for a bad line,
    the line, what is wrong with it and how to repair the store (one line, like every
    bad input: the command line prints it with exit status 2)."""

    def __init__(self, path: str | Path, line: int | None, problem: str):
        self.path, self.line, self.problem = Path(path), line, problem
        if line is None:
            super().__init__(f"{path}: {problem}")
            return
        if self.path.suffix == ".gz":
            fix = "gunzip it, then escortopt repair the plain store"
        else:
            fix = f"escortopt repair {path} sets its bad lines aside, then --resume re-runs their runs"
        super().__init__(f"{path}: line {line} {problem} (a damaged store: {fix})")


class UnstorableRecord(ValueError):
    """A record that JSON cannot hold (a NaN or infinite number, a value of another type):
    the message names the first such field (:func:`unstorable_field`)."""


def unstorable_field(record: Any) -> str | None:
    """What keeps ``record`` from being written as strict JSON, naming the first field
    (``'episode.record.time[3]'``) that is not finite or not a JSON value; None if it can be written."""
    seen: set[int] = set()

    def walk(value: Any, path: str) -> str | None:
        where = repr(path) if path else "the record"
        if isinstance(value, (dict, list, tuple)):
            if id(value) in seen:
                return f"record field {where} contains itself"
            seen.add(id(value))
            if isinstance(value, dict):
                bad = next((k for k in value if not isinstance(k, (str, int, float, bool, type(None)))), None)
                if bad is not None:
                    return f"record field {where} has a key that cannot be stored as JSON (a {type(bad).__name__})"
                named = [(f"{path}.{k}" if path else str(k), v) for k, v in value.items()]
            else:
                named = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
            problem = next((p for name, v in named if (p := walk(v, name)) is not None), None)
            seen.discard(id(value))
            return problem
        if isinstance(value, float) and not math.isfinite(value):
            return f"record field {where} is not finite ({value}): JSON has no NaN or infinity"
        if isinstance(value, (str, int, float, bool, type(None))):
            return None
        return f"record field {where} cannot be stored as JSON (a {type(value).__name__})"

    return walk(record, "")


class ResultStore:
    """Append-only JSON Lines file of run records (see :func:`record_problem`)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def append(self, record: dict[str, Any]) -> None:
        """Write one record as one line (one write call), then fsync.  If writing fails (a
        full disk), the file is cut back to its previous size, so that no torn line is left,
        and the OSError is raised.  A record JSON cannot hold (a NaN, a value of another type)
        is an :class:`UnstorableRecord` naming the field, and nothing is written."""
        if self.path.suffix == ".gz":
            raise ValueError(f"{self.path}: a compressed store is read-only")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            data = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
        except (ValueError, TypeError, RecursionError) as exc:
            raise UnstorableRecord(unstorable_field(record) or f"the record cannot be stored as JSON ({exc})") from None
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            size = os.fstat(fd).st_size
            try:
                _write_all(fd, data)
                os.fsync(fd)
            except OSError:
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, size)
                raise
        finally:
            os.close(fd)

    def records(self) -> list[dict[str, Any]]:
        """Every record in file order, each checked (:func:`record_problem`); a last line
        cut short by a kill (unterminated, and not a record) is skipped with a warning.
        Any other bad line is a :class:`StoreError` naming the file and the line."""
        out = []
        lines, tail = self._lines()
        for n, _, record, problem in lines:
            if problem is None:
                out.append(record)
            elif n == tail:
                warnings.warn(f"{self.path}: ignoring a truncated last line", stacklevel=2)
            else:
                raise StoreError(self.path, n, problem)
        return out

    def _lines(self) -> tuple[list[tuple[int, bytes, Any, str | None]], int | None]:
        """(line number, bytes, record, problem or None) of every non-blank line, and the
        number of the last line if it is unterminated (cut short by a kill), else None."""
        if not self.path.exists():
            return [], None
        try:
            if self.path.suffix == ".gz":
                with gzip.open(self.path, "rb") as fh:
                    data = fh.read()
            else:
                data = self.path.read_bytes()
        except (gzip.BadGzipFile, EOFError, zlib.error) as exc:
            raise StoreError(self.path, None, f"is not a readable gzip file ({exc})") from None
        lines = data.split(b"\n")
        out = []
        for n, raw in enumerate(lines, 1):
            if raw.strip():
                record, problem = parse_line(raw)
                out.append((n, raw, record, problem))
        return out, (len(lines) if lines[-1] else None)

    @property
    def real_path(self) -> Path:
        """The file the store's path leads to (every symbolic link followed): what a repair
        rewrites and what the store's lock is beside, whichever path names the store."""
        return Path(os.path.realpath(self.path))

    @property
    def side_path(self) -> Path:
        """``<store>.bad`` beside the real file: where :meth:`set_aside_bad_lines` keeps the bad lines."""
        real = self.real_path
        return Path(os.path.realpath(real.with_name(real.name + ".bad")))

    def set_aside_bad_lines(self) -> tuple[list[tuple[int, str]], int]:
        """Move every bad line (a truncated last line too) to ``<store>.bad`` and rewrite
        the store with the good ones: returns the (line number, problem) of each line moved
        and the number of records kept.  Each moved line is added to the side file as
        ``LINE<TAB>PROBLEM<TAB>the line's bytes as they were``, after a ``#`` line naming
        the store.  The side file and then the store are each written to a temporary file
        and renamed into place, so each is whole whatever happens; a repair that fails (a
        read-only file system, a full disk, a side file that is not a regular file) is a
        :class:`StoreError` saying so, and a repair tried again after one whose side file
        was written adds the same lines no second time.  A store reached through a symbolic
        link is repaired where it lies (:attr:`real_path`), the link kept.  The runs of the
        moved lines are missing from the store: ``--resume`` runs them."""
        if self.path.suffix == ".gz":
            raise StoreError(self.path, None, "is compressed (read-only): gunzip it, then repair the plain store")
        real, side = self.real_path, self.side_path
        try:
            lines, _ = self._lines()
        except OSError as exc:
            raise StoreError(self.path, None, f"cannot be read ({exc.strerror or exc})") from None
        bad = [(n, raw, problem) for n, raw, _, problem in lines if problem is not None]
        if not bad:
            return [], len(lines)
        block = b"".join(f"{n}\t{problem}\t".encode() + raw + b"\n" for n, raw, problem in bad)
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        header = f"# {stamp}: lines set aside from {real.name} ({len(bad)} of {len(lines)})\n".encode()
        try:
            if side.exists() and not side.is_file():
                raise StoreError(self.path, None, f"cannot set its bad lines aside: {side} is not a regular file "
                                 f"({'a directory' if side.is_dir() else 'not a file'}); move it away, then repair "
                                 "again")
            earlier = side.read_bytes() if side.exists() else b""
            if not earlier.endswith(block):  # (else a failed repair set these very lines aside already)
                _replace(side, earlier + header + block)
        except OSError as exc:
            raise StoreError(self.path, None, f"cannot set its bad lines aside in {side} ({exc.strerror or exc}); "
                             "the store is unchanged") from None
        try:
            _replace(real, b"".join(raw + b"\n" for _, raw, _, problem in lines if problem is None))
        except OSError as exc:
            raise StoreError(self.path, None, f"cannot be rewritten ({exc.strerror or exc}); the store is unchanged "
                             f"and its bad lines are in {side}: repair it again once it can be written") from None
        return [(n, problem) for n, _, problem in bad], len(lines) - len(bad)

    def latest(self) -> dict[str, dict[str, Any]]:
        """The last record of every run, by the run's key as this version computes it
        (:func:`escortopt.studies.keys.current_key`: a record written before a configuration field was added
        counts as the same run)."""
        return {current_key(r): r for r in self.records()}

    def finished_keys(self) -> set[str]:
        """Keys whose latest record is a success (what ``--resume`` skips)."""
        return {k for k, r in self.latest().items() if r.get("status") == "ok"}

    def repair(self) -> None:
        """Drop a truncated last line so that the next append starts on a fresh line."""
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            self.path.write_bytes(data[:cut])


_JSON_KINDS = {list: "array", str: "string", int: "number", float: "number", bool: "boolean", type(None): "null"}
_NUMBER = (int, float)


def _kind(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number")


_ALL_FIELDS: dict[str, tuple[type | tuple[type, ...], ...]] = {
    "key": (str,), "study": (str,), "status": (str,), "tags": (dict,), "config": (dict,), "solver": (str, dict)}
_OK_FIELDS: dict[str, tuple[type | tuple[type, ...], ...]] = {
    "outcome": (str,), "collided": (bool,), "reached": (bool,), "time_to_goal": (*_NUMBER, type(None)),
    "min_clearance": (*_NUMBER, type(None)), "information_gain": _NUMBER, "steps": (int,), "solver_failures": (int,)}
_OPTIONAL_FIELDS: dict[str, tuple[type | tuple[type, ...], ...]] = {
    "keep_episode": (bool,), "episode": (dict,), "error": (str,), "seed": (int,), "pid": (int,),
    "wall_time_s": _NUMBER, "plan_time_median_s": (*_NUMBER, type(None)), "pa_speed_min": (*_NUMBER, type(None)),
    "pa_speed_mean": (*_NUMBER, type(None))}
_TAGS = {"method": (str,), "escorts": (int,), "env": (int,)}
_TYPE_NAMES = {str: "a string", dict: "an object", bool: "a boolean", int: "an integer", float: "a number",
               type(None): "null"}


def _type_problem(name: str, value: Any, types: tuple) -> str | None:
    if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
        allowed = " or ".join(dict.fromkeys(_TYPE_NAMES[t] for t in types if not (t is int and float in types)))
        return f"{name!r} must be {allowed}, got {_kind(value)}"
    return None


def record_problem(value: Any) -> str | None:
    """What keeps a parsed line from being a run record (None if it is one), as the
    readers use them: every record has a ``key``, ``study``, ``status`` ('ok' or
    'error'), ``tags`` (with ``method``, ``escorts``, ``env``), ``config`` and ``solver``;
    an ok record has its outcome fields (``outcome``, ``collided``, ``reached``,
    ``time_to_goal``, ``min_clearance``, ``information_gain``, ``steps``,
    ``solver_failures``), an error record its ``error``; every field of a known name has
    its type."""
    if not isinstance(value, dict):
        return f"is not a run record (a JSON {_JSON_KINDS.get(type(value), 'value')}, not an object)"
    if "status" not in value:
        return "is not a run record (a record without 'status')"
    status = value["status"]
    if status not in ("ok", "error"):
        return f"is not a run record ('status' must be 'ok' or 'error', got {status!r})"
    required = {**_ALL_FIELDS, **(_OK_FIELDS if status == "ok" else {"error": (str,)})}
    missing = next((name for name in required if name not in value), None)
    if missing is not None:
        return f"is not a run record (an {status} record without {missing!r})"
    for name, types in {**_OPTIONAL_FIELDS, **required}.items():
        if name in value and (problem := _type_problem(name, value[name], types)):
            return f"is not a run record ({problem})"
    if not value["key"]:
        return "is not a run record ('key' is empty)"
    for name, types in _TAGS.items():
        if name not in value["tags"]:
            return f"is not a run record ('tags' without {name!r})"
        if problem := _type_problem(f"tags.{name}", value["tags"][name], types):
            return f"is not a run record ({problem})"
    if isinstance(value["solver"], dict) and not all(isinstance(v, str) for v in value["solver"].values()):
        return "is not a run record ('solver' must be a name or a name per role)"
    return None


def parse_line(raw: bytes) -> tuple[dict[str, Any] | None, str | None]:
    """A store line's record, or None and what is wrong with the line ('is not UTF-8
    text (...)', 'is not valid JSON', 'is not a run record (...)')."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        return None, f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
    try:
        value = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return None, "is not valid JSON"
    problem = record_problem(value)
    return (value, None) if problem is None else (None, problem)


def run_script(main: Callable[[], Any]) -> None:
    """Run a figure script's ``main``: a store it cannot read (a :class:`StoreError`), or
    any other bad input, is one line ``error: ...`` on stderr and exit status 2, as on
    the command line."""
    try:
        main()
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


def _replace(path: Path, data: bytes) -> None:
    """Replace ``path`` by a file of ``data`` in one rename: written to a temporary file beside
    it and fsynced first; the temporary file is removed if anything fails."""
    tmp = path.with_name(f".{path.name}.repair-{os.getpid()}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _write_all(fd: int, data: bytes) -> None:
    """One write call (a short write, as when the disk fills, is continued or fails)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def stored_results(directory: str | Path) -> Path:
    """A study directory's store: ``results.jsonl``, else its committed gzipped copy."""
    plain = Path(directory) / "results.jsonl"
    return plain if plain.exists() or not plain.with_suffix(".jsonl.gz").exists() else plain.with_suffix(".jsonl.gz")


def flatten(record: dict[str, Any], skip: Iterable[str] = ("config", "episode")) -> dict[str, Any]:
    """One CSV row of a record: tags and scalar fields, nested dicts joined with '.'."""
    row: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}{k}.", v)
        elif not isinstance(value, list):
            row[prefix[:-1]] = value

    for k, v in record.items():
        if k in skip:
            continue
        walk(k + ".", v)
    return row


def read_csv(path: str | Path, fix: str = "") -> list[dict[str, Any]]:
    """The rows :func:`write_csv` wrote, with its values typed back: '' is None, then an
    int, a float, True / False, or the string.  A file that is not such a CSV file (not
    UTF-8, not CSV, a row of another length, a last line cut short) is a ConfigError
    naming it and the line, ending with ``fix`` (what to do about it) if given."""
    def value(v: str) -> Any:
        if v == "":
            return None
        for cast in (int, float):
            try:
                return cast(v)
            except ValueError:
                pass
        return {"True": True, "False": False}.get(v, v)

    def damaged(problem: str) -> ConfigError:
        return ConfigError(f"{path}: {problem} (a damaged CSV file{': ' + fix if fix else ''})")

    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise damaged(f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None
    if "\0" in text:  # (csv reads it; no text file holds it)
        raise damaged(f"is not a CSV file (a NUL byte at offset {text.index(chr(0))})")
    if text and not text.endswith("\n"):
        raise damaged(f"line {text.count(chr(10)) + 1} is cut short (no line end)")
    reader = csv.reader(io.StringIO(text, newline=""))
    rows: list[dict[str, Any]] = []
    try:
        header = next(reader, [])
        for row in reader:
            if not row:
                continue
            if len(row) != len(header):
                raise damaged(f"line {reader.line_num} has {len(row)} fields, not {len(header)}")
            rows.append({k: value(v) for k, v in zip(header, row, strict=True)})
    except csv.Error as exc:
        raise damaged(f"is not a CSV file (line {reader.line_num}: {exc})") from None
    return rows


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Write dict rows as a tidy CSV (columns: the union of keys, first-seen order), to a
    temporary file beside it, then renamed into place: the file is the new one whole or the
    old one untouched.  A write that fails (a full disk) is a ConfigError naming the file."""
    path = Path(path)
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        tmp = Path(name)
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # the permissions of a plain new file
        with open(fd, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be written ({exc.strerror or exc})") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)  # (gone once renamed)
    return path

"""The results store: one JSON line per finished run, appended and flushed by the parent.

Only the parent process writes.  Every record is written as one line, flushed and fsynced
before the next run is awaited, so a sweep that is killed loses at most the runs that
were still executing.  A truncated last line (a kill in the middle of a write) is
tolerated on reading; a write that fails (a full disk) is cut back, leaving no torn
line.  A key may appear more than once (a failed run that was retried on ``--resume``);
the LAST record of a key is the one that counts.  A store whose name ends in ``.gz`` (a
compressed copy, for committing large stores) can be read, not appended to.
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import json
import os
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .keys import current_key

__all__ = ["ResultStore", "current_key", "flatten", "stored_results", "write_csv"]


class ResultStore:
    """Append-only JSON Lines file of run records (dicts with at least 'key' and 'status')."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def append(self, record: dict[str, Any]) -> None:
        """Write one record as one line (one write call), then fsync.  If writing fails (a
        full disk), the file is cut back to its previous size, so that no torn line is left,
        and the OSError is raised."""
        if self.path.suffix == ".gz":
            raise ValueError(f"{self.path}: a compressed store is read-only")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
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
        """Every complete record in file order; an unreadable last line is skipped."""
        if not self.path.exists():
            return []
        if self.path.suffix == ".gz":
            with gzip.open(self.path, "rt", encoding="utf-8") as fh:
                lines = fh.read().split("\n")
        else:
            lines = self.path.read_text(encoding="utf-8").split("\n")
        out = []
        for n, line in enumerate(lines):
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                if n >= len(lines) - 2:  # the last line, cut short by a kill
                    warnings.warn(f"{self.path}: ignoring a truncated last line", stacklevel=2)
                else:
                    raise ValueError(f"{self.path}: line {n + 1} is not valid JSON") from None
        return out

    def latest(self) -> dict[str, dict[str, Any]]:
        """The last record of every run, by the run's key as this version computes it
        (:func:`studies.keys.current_key`: a record written before a configuration field was added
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


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Write dict rows as a tidy CSV (columns: the union of keys, first-seen order)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols: list[str] = []
    for r in rows:
        cols += [c for c in r if c not in cols]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    return path

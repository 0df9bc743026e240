"""Checks of the files a user names, made before any work starts.

Each failed check is a one-line :class:`ConfigError` that names the file (the command
line prints it as ``error: ...`` with exit status 2).  The config file itself is checked
where it is read, by :func:`escortopt.params.load_config`.

* :func:`check_output_dir` -- an output directory is created and a file written in it.
* :func:`check_output_file` -- an output file is not a directory and its directory works.
* :func:`check_store` -- a store to resume holds run records of this study only (a
  damaged line is a :class:`~studies.store.StoreError` naming it and the repair).
* :func:`store_lock` -- one sweep at a time on a store: an exclusive ``flock`` on
  ``results.jsonl.lock`` next to it, held for the whole sweep (released when the process
  ends, however it ends; the lock file itself stays, empty).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

from escortopt.params import ConfigError

from .store import ResultStore

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no store lock
    fcntl = None  # type: ignore[assignment]  # (None marks a platform without flock)


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc)


def check_output_dir(path: str | Path, what: str = "output directory") -> Path:
    """Create the directory (and its parents) and write a file in it; a ConfigError if not."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {str(p)!r} is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{what} {str(p)!r} cannot be created ({_reason(exc)})") from None
    try:
        with tempfile.NamedTemporaryFile(dir=p, prefix=".escortopt-write-test-") as fh:
            fh.write(b"x")
            fh.flush()
    except OSError as exc:
        raise ConfigError(f"{what} {str(p)!r} cannot be written ({_reason(exc)})") from None
    return p


def check_output_file(path: str | Path) -> Path:
    """An output file: not a directory, and its directory can be created and written."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"output file {str(p)!r} is a directory")
    check_output_dir(p.parent, what=f"output file {str(p)!r}: directory")
    return p


def check_store(store: ResultStore, study: str) -> None:
    """A store to resume must hold run records of ``study`` only (it may be empty)."""
    path = store.path
    if not path.exists():
        return
    if not path.is_file():
        raise ConfigError(f"{path}: not a store of study {study!r} (not a file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a torn last line is repaired when the sweep starts
            records = store.records()  # a bad line: a StoreError naming it (and the repair)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({_reason(exc)})") from None
    for n, rec in enumerate(records):
        if rec["study"] != study:
            raise ConfigError(f"{path}: not a store of study {study!r} (record {n + 1} is of study "
                              f"{rec['study']!r})")


@contextlib.contextmanager
def store_lock(store: ResultStore) -> Iterator[None]:
    """Hold an exclusive lock on the store for the body; a ConfigError if another process holds it."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    lock = store.path.with_name(store.path.name + ".lock")
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ConfigError(f"{store.path}: cannot create its lock file {lock.name} ({_reason(exc)})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{store.path}: another sweep is running on this store (it holds {lock.name}); "
                              "wait for it to end, or use another --out") from None
        yield
    finally:
        os.close(fd)  # releases the lock

"""Checks of the files a user names, made before any work starts.

Each failed check is a one-line :class:`ConfigError` that names the file (the command
line prints it as ``error: ...`` with exit status 2).  The config file itself is checked
where it is read, by :func:`escortopt.params.load_config`.

* :func:`check_output_dir` -- an output directory is created and a file written in it.
* :func:`check_output_file` -- an output file is not a directory and its directory works.
* :func:`check_store` -- a store to resume holds run records of this study only (a
  damaged line is a :class:`~escortopt.studies.store.StoreError` naming it and the repair).
* :func:`store_lock` -- one sweep at a time on a store: an exclusive ``flock`` on
  ``results.jsonl.lock`` next to the file it is (symbolic links followed, so that every path
  to one store takes one lock), held for the whole sweep (released when the process ends,
  however it ends; the holder removes the lock file as it releases it, see :func:`_exclusive`).
* :func:`run_lock` -- one ``escortopt run`` at a time into an output directory: the same
  lock on ``episode.json.lock`` in it, held from before the episode until its outputs are
  in place; a second run into the directory is refused before any work.
* :func:`write_outputs` -- each output written to a temporary name in its directory, then
  renamed into place (``os.replace``): a run that fails or is killed while writing leaves
  the previous run's files whole, never a torn one or a mix of two runs.
* :func:`study_store`, :func:`study_records`, :func:`add_figure_arguments` -- what a figure
  script reads: a study directory or its store alike (``results.jsonl`` or
  ``results.jsonl.gz``), a missing or wrong path a ConfigError before anything is drawn.

Files a user names to read are checked where they are read: a config by
:func:`escortopt.params.read_config_text` (a regular file of at most
``MAX_CONFIG_BYTES``), a robot's ``step_file`` by the config's validation (a regular
file), a store by :func:`check_store` and ``escortopt rerun`` (a regular file): a FIFO or
a device is refused before it is opened for reading.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from escortopt.params import ConfigError

from .store import ResultStore, stored_results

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
def _exclusive(lock: Path, cannot_create: str, busy: str) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``lock`` (created if missing) for the body; a
    ConfigError ``cannot_create`` (with the reason) or ``busy`` if another process holds it.

    The holder unlinks the file while it still holds the lock, so none is left behind.  A
    process that opened the file before it was unlinked may get the lock of the unlinked
    file once it is released: so a lock counts only if, once held, the path still names the
    file that was locked; otherwise it is dropped and the path opened again."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ConfigError(f"{cannot_create} ({_reason(exc)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(busy) from None
        except BaseException:
            os.close(fd)
            raise
        if _names(lock, fd):
            break
        os.close(fd)  # the file was unlinked (and perhaps made anew) by its last holder: open the path again
    try:
        yield
    finally:
        try:
            if _names(lock, fd):
                lock.unlink()  # while still held: a process that opened it sees it gone and opens the path anew
        except OSError:
            pass  # (the file stays; the next holder takes it as before)
        finally:
            os.close(fd)  # releases the lock


def _names(path: Path, fd: int) -> bool:
    """Whether ``path`` names the open file ``fd`` (the same device and inode)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    held = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (held.st_dev, held.st_ino)


@contextlib.contextmanager
def store_lock(store: ResultStore) -> Iterator[None]:
    """Hold an exclusive lock on the store for the body; a ConfigError if another process holds it."""
    real = store.real_path  # one lock per file, by whichever path (a link, a linked directory) it is named
    lock = real.with_name(real.name + ".lock")
    with _exclusive(lock, f"{store.path}: cannot create its lock file {lock.name}",
                    f"{store.path}: another sweep is running on this store (it holds {lock.name}); "
                    "wait for it to end, or use another --out"):
        yield


RUN_LOCK = "episode.json.lock"
"""The lock file of ``escortopt run --out DIR`` in DIR while the run holds it (removed as it ends)."""


@contextlib.contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold the output directory of one ``escortopt run`` for the body; a ConfigError if
    another run holds it."""
    where = f"output directory {str(out)!r}"
    with _exclusive(out / RUN_LOCK, f"{where}: cannot create its lock file {RUN_LOCK}",
                    f"{where}: another escortopt run is writing its episode there (it holds {RUN_LOCK}); "
                    "wait for it to end, or use another --out"):
        yield


def _temporary(out: Path, name: str) -> Path:
    """A new empty file in ``out`` for output ``name``: hidden, with the output's suffix (the
    writers choose the format by it) and the permissions a plain new file gets."""
    suffix = Path(name).suffix
    fd, tmp = tempfile.mkstemp(dir=out, prefix=f".{name}.", suffix=f".tmp{suffix}")
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
    finally:
        os.close(fd)
    return Path(tmp)


def write_outputs(out: Path, writers: Mapping[str, Callable[[Path], object]], stale: tuple[str, ...] = ()) -> None:
    """Write the outputs ``name -> writer(path)`` of one run into ``out``: every one to a
    temporary name first, then each renamed into place in the given order, then the
    ``stale`` outputs of an earlier run removed.  Call it holding the directory (a
    :func:`run_lock`): temporary files left by a killed run are removed first.  A writer's
    OSError (a full disk) is a ConfigError naming the output, with every temporary file
    removed and the previous outputs untouched."""
    for name in writers:
        for leftover in out.glob(f".{name}.*.tmp{Path(name).suffix}"):
            leftover.unlink(missing_ok=True)
    written: dict[str, Path] = {}
    try:
        for name, write in writers.items():
            try:
                written[name] = _temporary(out, name)
                write(written[name])
            except OSError as exc:
                raise ConfigError(f"output directory {str(out)!r}: cannot write {name} ({_reason(exc)})") from None
        for name, tmp in written.items():
            os.replace(tmp, out / name)
    finally:
        for tmp in written.values():
            tmp.unlink(missing_ok=True)  # (gone once renamed)
    for name in stale:
        (out / name).unlink(missing_ok=True)


STORE_NAMES = ("results.jsonl", "results.jsonl.gz")
"""The names of a study's store in its directory, the plain one first."""


def study_store(path: str | Path, study: str) -> Path:
    """The store of study ``study`` a user names by its directory or by the store itself (a
    file whose name ends in ``.jsonl`` or ``.jsonl.gz``); a one-line ConfigError for a path
    that is missing, a directory without a store or a file that is not a store."""
    p = Path(path)
    written = f"written by 'escortopt study {study} --out DIR'"
    if p.is_dir():
        store = stored_results(p)
        if not store.exists():
            raise ConfigError(f"{p}: no store of study {study!r} in this directory (no {' or '.join(STORE_NAMES)}, "
                              f"{written})")
        p = store
    elif not p.exists():
        raise ConfigError(f"{p}: no such file or directory (give a study directory or its store, {written})")
    if not p.name.endswith((".jsonl", ".jsonl.gz")):
        raise ConfigError(f"{p}: not a result store (a study directory, or its {' or '.join(STORE_NAMES)})")
    if not p.is_file():
        raise ConfigError(f"{p}: not a result store (not a regular file)")
    return p


def study_records(path: str | Path, study: str) -> tuple[Path, list[dict[str, Any]]]:
    """The store :func:`study_store` finds and the latest record of each run of ``study`` in
    it; a one-line ConfigError if it holds none (a damaged line: a
    :class:`~escortopt.studies.store.StoreError` naming it)."""
    store = study_store(path, study)
    records = [r for r in ResultStore(store).latest().values() if r.get("study") == study]
    if not records:
        raise ConfigError(f"{store}: no records of study {study!r} (written by 'escortopt study {study}')")
    return store, records


def add_figure_arguments(parser: argparse.ArgumentParser, study: str, default: Path, figure: Path) -> None:
    """A figure script's two arguments: the study (a directory or its store, ``default`` if
    not given) and ``--out`` (the figure, ``figure`` if not given)."""
    parser.add_argument("study", nargs="?", type=Path, default=default, metavar="STUDY",
                        help=f"the study's directory (written by 'escortopt study {study} --out DIR') or its store "
                             f"in it, {' or '.join(STORE_NAMES)} (default: {default})")
    parser.add_argument("--out", type=Path, default=figure, help=f"the figure to write (default: {figure})")


def tables_figure_script(doc: str, study: str, default: Path, figure: Path, summarise, format_tables, claims,
                         draw) -> None:
    """A figure script's main for a study with summary and pairwise tables: read the store
    (:func:`study_records`), write ``summary.csv`` and ``pairwise.csv`` beside it, print the
    tables and the claims, draw the figure.  ``doc``: the script's docstring (its first
    paragraph is the ``--help`` description)."""
    from .store import write_csv

    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    add_figure_arguments(parser, study, default, figure)
    args = parser.parse_args()
    store, records = study_records(args.study, study)
    summary, pairs = summarise(records)
    write_csv(summary, store.parent / "summary.csv")
    write_csv(pairs, store.parent / "pairwise.csv")
    print(format_tables(summary, pairs))
    print()
    print("\n".join(f"- {c}" for c in claims(summary, pairs)))
    print(f"wrote {draw(summary, args.out)}")

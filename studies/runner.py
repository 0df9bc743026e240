"""What every study's command shares: its engine options, its checked and locked store,
and the sweep of its run specs (:func:`studies.sweep.execute`).

A study module's ``run(args)`` calls these three; nothing here knows any one study.
"""

from __future__ import annotations

import argparse
import contextlib

from escortopt.methods import METHODS
from escortopt.params import ConfigError

from .files import check_output_dir, check_store, store_lock
from .store import ResultStore
from .sweep import RunSpec, execute


def int_list(text: str) -> list[int]:
    """An argument type: comma-separated team sizes, each >= 1 ('1,2,3')."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"escorts must be integers >= 1, got {text!r}")
    return values


def method_list(text: str) -> list[str]:
    """An argument type: comma-separated escort methods ('blind,se')."""
    values = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in values if v not in METHODS]
    if bad or not values:
        raise argparse.ArgumentTypeError(f"methods must be among {', '.join(METHODS)}, got {text!r}")
    return values


def envs_of(args, full: int) -> int:
    """Environments per cell of a study command: ``full`` with ``--full``, else ``--envs``
    (checked: an integer >= 1)."""
    envs = full if args.full else args.envs
    if envs < 1:
        raise ConfigError(f"envs must be an integer >= 1, got {envs}")
    return envs


def add_engine_args(p: argparse.ArgumentParser, default_out: str) -> None:
    """The options every study has: where its runs execute, its store, its config and seed."""
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default: 2)")
    p.add_argument("--engine", choices=("local", "dask"), default="local", help="where runs execute")
    p.add_argument("--address", default=None, help="Dask scheduler HOST:PORT (with --engine dask)")
    p.add_argument("--resume", action="store_true", help="continue the store, skipping finished runs")
    p.add_argument("--fresh", action="store_true", help="discard an existing store and start over")
    p.add_argument("--config", default=None, help="TOML file overriding any parameter")
    p.add_argument("--base-seed", type=int, default=0, help="seed of the study's environments (default: 0)")
    p.add_argument("--out", default=default_out, help=f"study directory (default: {default_out})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


@contextlib.contextmanager
def open_store(args, study: str):
    """The study's store, checked before any work and locked for the body: the output
    directory can be written, no other sweep holds the store, and a store to resume holds
    records of this study (see :mod:`studies.files`)."""
    out = check_output_dir(args.out, "study directory")
    store = ResultStore(out / "results.jsonl")
    with store_lock(store):
        if store.path.exists() and not (args.resume or args.fresh):
            raise ConfigError(f"{store.path} exists: pass --resume to continue it or --fresh to start over")
        if args.fresh and store.path.exists():
            if not store.path.is_file():
                raise ConfigError(f"{store.path}: not a store (not a file); --fresh only discards a store")
            store.real_path.unlink()  # through a link, the store it names (the link is kept)
        if args.resume:
            check_store(store, study)
        yield store


def run_specs(args, specs: list[RunSpec], store: ResultStore) -> dict[str, dict]:
    """Run the specs not finished yet (each key once) with the engine of ``args``, print
    what happened, and return the latest record of every spec, by key."""
    unique: dict[str, RunSpec] = {}
    for s in specs:  # two specs of one run (the same key) run once
        unique.setdefault(s.key, s)
    specs = list(unique.values())
    counts = execute(specs, store, workers=args.workers, engine=args.engine, address=args.address,
                     resume=args.resume, progress=not args.quiet)
    print(f"runs: {counts['total']} ({counts['skipped']} already done, {counts['ok']} ok, {counts['error']} failed"
          + (f", {counts['worker_died']} worker deaths survived" if counts["worker_died"] else "") + ")")
    keys = {s.key for s in specs}
    return {k: r for k, r in store.latest().items() if k in keys}

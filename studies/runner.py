"""What every study's command shares: its engine options, its checked and locked store,
the sweep of its run specs (:func:`escortopt.studies.sweep.execute`), and the tail after it
(:func:`run_study`: the CSVs and other files, the figure, the printed tables).

A study module is a :class:`StudyModule`; nothing here knows any one study.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast, runtime_checkable

from escortopt.methods import METHODS
from escortopt.params import ConfigError

from .files import check_output_dir, check_store, store_lock
from .store import ResultStore, write_csv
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
    records of this study (see :mod:`escortopt.studies.files`)."""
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


@dataclass(frozen=True)
class Plan:
    """A study command's sweep, from its arguments: the run specs (or a function that builds
    them, called once the store is open and locked), and whatever its outputs need besides the
    records (``context``: the loaded configuration, say)."""

    specs: Sequence[RunSpec] | Callable[[], Sequence[RunSpec]]
    context: Any = None


@dataclass
class Outputs:
    """What a study writes and prints from its records; file names are relative to ``--out``.

    ``csvs`` are written in order (:func:`escortopt.studies.store.write_csv`), then ``texts`` (their
    folders made; each whole or not at all, :func:`escortopt.studies.plots.write_file`); ``figure``
    draws ``<out>/<NAME>.png`` and returns its path; ``printed`` are printed one ``print``
    each, then one line ``wrote ...`` naming ``wrote`` (by default the CSVs and texts, in
    order) and the figure.  ``more`` is a later phase (an open loop after the sweep, say),
    run in the store once these files are written: the files of the outputs it returns are
    written too, and those outputs are the ones drawn and printed.
    ``status`` is the command's exit status."""

    csvs: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    texts: dict[str, str] = field(default_factory=dict)
    figure: Callable[[Path], Path] | None = None
    printed: list[str] = field(default_factory=list)
    wrote: list[str] | None = None
    more: Callable[[], Outputs] | None = None
    status: int = 0


@runtime_checkable
class StudyModule(Protocol):
    """A study module (``studies/<name>.py``) that :func:`run_study` runs: its command's name
    and help, its own options, its sweep from the arguments and its outputs from the records.

    Optional hooks, used where a module defines them: ``before_sweep(args, store, specs)``,
    in the locked store before the sweep (the moving study copies Fig. 3's runs there), and
    ``records_of(specs, by_key)``, the records handed to ``outputs`` (by default every
    spec's latest record, in the store's order)."""

    NAME: str
    HELP: str

    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...

    def plan(self, args: argparse.Namespace) -> Plan: ...

    def outputs(self, args: argparse.Namespace, plan: Plan, records: list[dict[str, Any]]) -> Outputs: ...


def _write(out: Path, outputs: Outputs) -> None:
    for name, rows in outputs.csvs.items():
        write_csv(rows, out / name)
    if outputs.texts:
        from .plots import write_file  # matplotlib's import, only for a study that writes texts

        for name, text in outputs.texts.items():
            write_file(out / name, functools.partial(Path.write_text, data=text), what="file")


def run_study(study: StudyModule, args: argparse.Namespace) -> int:
    """A study's command: its plan (checked before any work), its store opened and locked
    (:func:`open_store`), the sweep (:func:`run_specs`), its outputs written in the store,
    then its figure drawn and its tables printed; returns the outputs' exit status."""
    plan = study.plan(args)
    out = Path(args.out)
    with open_store(args, study.NAME) as store:
        specs = list(plan.specs() if callable(plan.specs) else plan.specs)
        before = getattr(study, "before_sweep", None)
        if before is not None:
            before(args, store, specs)
        by_key = run_specs(args, specs, store)
        records_of = getattr(study, "records_of", None)
        records = records_of(specs, by_key) if records_of is not None else list(by_key.values())
        outputs = study.outputs(args, plan, records)
        _write(out, outputs)
        while outputs.more is not None:
            outputs = outputs.more()
            _write(out, outputs)
    png = outputs.figure(out / f"{study.NAME}.png") if outputs.figure is not None else None
    for text in outputs.printed:
        print(text)
    names = [*outputs.csvs, *outputs.texts] if outputs.wrote is None else outputs.wrote
    print("wrote " + ", ".join([*(str(out / n) for n in names), *([str(png)] if png is not None else [])]))
    return outputs.status


def study_command(module: str) -> Callable[[argparse.Namespace], int]:
    """The ``run(args)`` of the study module named ``module`` (its ``__name__``): :func:`run_study` of it."""

    def run(args: argparse.Namespace) -> int:
        return run_study(cast(StudyModule, sys.modules[module]), args)

    run.__doc__ = f"``escortopt study``: :func:`escortopt.studies.runner.run_study` of :mod:`{module}`."
    return run

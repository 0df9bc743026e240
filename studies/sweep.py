"""The sweep runner: a grid of runs, each with a stable key, executed in a pool.

A :class:`Study` is a base configuration and a grid: methods x team sizes x environments
x any other parameter (dotted names such as ``solvers.cem.samples``).  :meth:`Study.runs`
expands it into :class:`RunSpec` s.  Each run's key is a hash of its FULL configuration
(every parameter, the seed), its solver and whether its episode is kept
(:func:`escortopt.studies.keys.run_key`), so the same run always has the same key, and two grid
points that mean the same run (blind with any team size) collapse into one.

Environment ``e`` of a study gets the seed ``SeedSequence([base_seed, e])``: it depends
on the environment index only, so adding a method or a team size never changes another
run's environment, and every method meets the same environments.  A study with
``plain_seeds`` gives environment ``e`` the seed ``base_seed + e`` itself instead, the
seed ``escortopt run --seed`` takes (the calibration's environments are seeds 0..N-1).

:func:`execute` runs the specs in a local process pool (spawn start method, ``workers``
processes) or on a Dask cluster through its ``concurrent.futures`` executor, and hands
every finished record to the parent, which appends it to the :class:`ResultStore` (a
write that fails, as on a full disk, stops the sweep with a ConfigError naming the store).  A
run that raises is recorded with its error and the sweep goes on; so is a run whose record
JSON cannot hold (a NaN, a value of another type): its error names the field.  A worker that dies
(killed, out of memory) breaks a local pool: the runs that were executing are re-run one
at a time in a fresh process to find the one that killed it; a run that kills its worker
twice is recorded as failed; every other run goes on, and no finished record is lost.

SIGINT (Ctrl-C) or SIGTERM stops a sweep cleanly (:class:`Interrupted`): every run that
has finished is recorded, the local workers are ended (they ignore the SIGINT a Ctrl-C
sends the whole process group; the parent ends them), the marker folder is removed, and
the command line prints one line on what was kept, with exit status 130 or 143.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import errno
import functools
import itertools
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from escortopt.metrics import episode_metrics
from escortopt.params import Config, ConfigError, Solvers
from escortopt.problem import Team
from escortopt.provenance import versions

from .keys import run_key
from .store import ResultStore, UnstorableRecord

__all__ = ["Interrupted", "RunSpec", "Study", "env_seed", "execute", "interrupts_raise", "run_key", "run_one",
           "set_field", "signals_deferred"]


def env_seed(base_seed: int, env: int) -> int:
    """The seed of environment ``env`` of a study: keyed by the environment index only."""
    state = np.random.SeedSequence([base_seed, env]).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1]))


def set_field(cfg: Config, dotted: str, value: Any) -> Config:
    """A copy of cfg with ``section.field`` or ``section.table.field`` (``robots.pa.model``)
    or a top-level field set; validated."""
    parts = dotted.split(".")
    if len(parts) == 1:
        return cfg.replace(**{parts[0]: value})

    def put(obj: Any, names: list[str]) -> Any:
        if isinstance(obj, Solvers) and names[0] in dict(obj.items()):
            table = value if len(names) == 1 else put(getattr(obj, names[0]), names[1:])
            return obj.replace(**{names[0]: table})
        if (not dataclasses.is_dataclass(obj) or isinstance(obj, type)
                or names[0] not in {f.name for f in dataclasses.fields(obj)}):
            raise ConfigError(f"grid axis {dotted!r} must name a field ('field', 'section.field' or "
                              f"'section.table.field'); no {names[0]!r} there")
        if len(names) == 1:
            return dataclasses.replace(obj, **{names[0]: value})
        return dataclasses.replace(obj, **{names[0]: put(getattr(obj, names[0]), names[1:])})

    if len(parts) > 3:
        raise ConfigError(f"grid axis {dotted!r} must be 'field', 'section.field' or 'section.table.field'")
    return put(cfg, parts)


@dataclass(frozen=True)
class RunSpec:
    """One run: its key, the study, descriptive tags and the full configuration."""

    key: str
    study: str
    tags: dict[str, Any]
    config: dict[str, Any]
    solver: Any = "cem"
    keep_episode: bool = False

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class Study:
    """A grid of runs. ``axes`` maps a field ('method', 'escorts', 'solvers.cem.samples', ...,
    or 'solver') to its values; ``envs`` environments each; ``solver`` a name or a
    per-role mapping, used when 'solver' is not an axis; ``plain_seeds``: environment
    ``e`` has the seed ``base_seed + e``, not one drawn from ``SeedSequence([base_seed, e])``."""

    name: str
    base: Config
    axes: dict[str, list[Any]] = field(default_factory=dict)
    envs: int = 10
    base_seed: int = 0
    solver: Any = "cem"
    keep_episode: bool = False
    plain_seeds: bool = False

    def runs(self) -> list[RunSpec]:
        if self.envs < 1:
            raise ConfigError(f"envs must be an integer >= 1, got {self.envs}")
        names = list(self.axes)
        specs: dict[str, RunSpec] = {}
        for values in itertools.product(*(self.axes[n] for n in names)):
            point = dict(zip(names, values, strict=True))
            solver = point.pop("solver", self.solver)
            if point.get("method") == "blind":
                point["escorts"] = 0  # blind has no escorts: one run per environment
            cfg = self.base
            # method and escorts together (each alone may be invalid in between)
            top = {k: point[k] for k in ("method", "escorts") if k in point}
            if top:
                cfg = cfg.replace(**top)
            for name, value in point.items():
                if name not in top:
                    cfg = set_field(cfg, name, value)
            for env in range(self.envs):
                c = cfg.replace(seed=self.base_seed + env if self.plain_seeds else env_seed(self.base_seed, env))
                d = c.to_dict()
                key = run_key(d, solver, self.keep_episode)
                tags = {**point, "method": c.method, "escorts": c.escorts, "env": env}
                if "solver" in self.axes:
                    tags["solver"] = solver
                specs.setdefault(key, RunSpec(key, self.name, tags, d, solver, self.keep_episode))
        return list(specs.values())


# ---------------------------------------------------------------------------- worker


def _init_worker() -> None:
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    # Ctrl-C reaches the whole process group: the parent stops the sweep and its workers
    # (SIGTERM); a worker ignores SIGINT (blocked since it was started, see _no_sigint)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _pa_speeds(result) -> dict[str, float | None]:
    """The principals' slowest and mean speed over the episode (m/s; a unicycle's is its
    fixed speed): whether a PA that can slow down does; None where it is not known (no
    steps, or a CasADi robot without a speed)."""
    pas = [r for r, role in enumerate(Team.from_config(result.config).roles) if role == "pa"]
    v = np.array([[s[r] for r in pas] for s in result.speeds], dtype=float)
    if not v.size or not np.isfinite(v).all():
        return {"pa_speed_min": None, "pa_speed_mean": None}
    return {"pa_speed_min": float(v.min()), "pa_speed_mean": float(v.mean())}


def run_one(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one spec (a RunSpec dict) to a record; an exception becomes an error record."""
    from escortopt import run_episode
    from escortopt.solvers import team_planner

    t0 = time.perf_counter()
    base = {"key": spec["key"], "study": spec["study"], "tags": spec["tags"], "solver": spec["solver"],
            "config": spec["config"], "keep_episode": bool(spec.get("keep_episode")), "pid": os.getpid(),
            "versions": versions()}
    try:
        cfg = Config.from_dict(spec["config"])
        result = run_episode(cfg, team_planner(spec["solver"]))
        ep = result.to_dict()
        med = ep["planning_time_s"]["median_per_robot"]
        record = {**base, "status": "ok", "seed": cfg.seed, "outcome": ep["outcome"],
                  "collided": ep["outcome"] == "collided", "reached": ep["outcome"] == "reached",
                  "time_to_goal": ep["time_to_goal"], "min_clearance": ep["min_clearance"],
                  "information_gain": ep["information_gain"], "steps": ep["steps"],
                  "solver_failures": ep["solver_failures"],
                  **_pa_speeds(result),
                  "plan_time_median_s": float(np.median(med)) if med else None,
                  **episode_metrics(result),  # a moving world's tracking figures ({} in a static one)
                  "wall_time_s": time.perf_counter() - t0}
        if spec.get("keep_episode"):
            record["episode"] = ep
        return record
    except Exception as exc:  # recorded, never raised: the sweep goes on
        return {**base, "status": "error", "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "wall_time_s": time.perf_counter() - t0}


# ---------------------------------------------------------------------------- interrupts

POLL_S = 0.2
"""How often a sweep waiting for its runs looks whether it was interrupted."""


class Interrupted(BaseException):
    """A sweep stopped by SIGINT or SIGTERM, after it recorded every run that had finished
    and stopped its workers.  The message is the one line to print; ``exit_code`` is
    128 + the signal's number (130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, signum: int, message: str = ""):
        super().__init__(message or f"interrupted ({signal.Signals(signum).name})")
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _Signals:
    """While a sweep runs in the main thread, SIGINT and SIGTERM are noted, not raised:
    the sweep looks at ``signum`` between the runs it records (every :data:`POLL_S`), so
    that an interrupt never lands in the middle of an append."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._note)
        return self

    def _note(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, signal.SIG_DFL if old is None else old)

    def check(self) -> None:
        if self.signum is not None:
            raise Interrupted(self.signum)


_held: list[list[int]] = []
"""The signals noted by each :func:`signals_deferred` body running (innermost last)."""


@contextlib.contextmanager
def interrupts_raise() -> Iterator[None]:
    """While the body runs in the main thread, SIGINT and SIGTERM raise :class:`Interrupted`
    (a BaseException: no ``except Exception`` takes it), so that a command stopped outside a
    sweep cleans up on its way out and the command line prints one line with exit status
    128 + the signal's number.  A sweep notes them instead while it runs (:class:`_Signals`),
    and so does a :func:`signals_deferred` body."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        if _held:
            _held[-1].append(signum)
            return
        raise Interrupted(signum)

    old = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


@contextlib.contextmanager
def signals_deferred(after: str) -> Iterator[None]:
    """SIGINT and SIGTERM held back for the body (files being put in place): blocked in this
    thread, and noted, not raised, by the :func:`interrupts_raise` handler (should another
    thread take one); one that came meanwhile then stops the command: :class:`Interrupted`
    with the message ``interrupted (SIGTERM): <after>``."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    wanted = {signal.SIGINT, signal.SIGTERM}
    block = hasattr(signal, "pthread_sigmask")
    old = signal.pthread_sigmask(signal.SIG_BLOCK, wanted) if block else set()
    noted: list[int] = []
    _held.append(noted)
    try:
        yield
        pending = signal.sigpending() & wanted if block else set()
        if pending:
            noted.append(signal.sigwait(pending))  # taken here, not delivered
    finally:
        _held.pop()
        if block:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
    if noted:
        raise Interrupted(noted[0], f"interrupted ({signal.Signals(noted[0]).name}): {after}")


@contextlib.contextmanager
def _no_sigint() -> Iterator[None]:
    """SIGINT blocked in this thread for the body: the worker processes started in it
    (a process pool starts its workers as runs are submitted) inherit the block, so a
    Ctrl-C never interrupts one that is still starting; it ignores SIGINT once started
    (:func:`_init_worker`).  A SIGINT to this process meanwhile is delivered after."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a local pool's worker processes now (SIGTERM, then SIGKILL if one lingers),
    and wait for them: nothing of theirs outlives the sweep.  The pool then fails the runs
    it still holds (broken); shut it down without cancelling them as well, which in
    Python 3.11 races with that (an ``InvalidStateError`` traceback from the pool's
    thread)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        with contextlib.suppress(OSError, ValueError):
            p.terminate()
    for p in procs:
        with contextlib.suppress(OSError, ValueError):
            p.join(5)
            if p.is_alive():
                p.kill()
                p.join()


# ---------------------------------------------------------------------------- engines


MAIN_GUARD = ("a sweep started at a script's top level: its worker processes import the script (the spawn "
              "start method) and would start it again; put the call under if __name__ == \"__main__\":")
"""The error of a script that starts a sweep without a main guard (:func:`_check_main_guard`)."""


def _is_main_guard(test: ast.expr) -> bool:
    """Whether an ``if`` test is ``__name__ == "__main__"`` (either way round, possibly in an ``and``)."""
    for node in ast.walk(test):
        if isinstance(node, ast.Compare) and len(node.ops) == 1 and isinstance(node.ops[0], ast.Eq):
            sides = [node.left, *node.comparators]
            if any(isinstance(s, ast.Name) and s.id == "__name__" for s in sides) and \
                    any(isinstance(s, ast.Constant) and s.value == "__main__" for s in sides):
                return True
    return False


def _guarded(path: str, line: int) -> bool | None:
    """Whether line ``line`` of the script ``path`` lies under a main guard (None: the
    script cannot be read or parsed)."""
    try:
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read(), path)
    except (OSError, ValueError, SyntaxError):
        return None
    return any(isinstance(node, ast.If) and _is_main_guard(node.test) and node.body
               and node.body[0].lineno <= line <= (node.body[-1].end_lineno or line)
               for node in ast.walk(tree))


def _check_main_guard() -> None:
    """A ConfigError, before any run, where a script starts the sweep from its top level
    without a main guard: a spawned worker re-runs the script's top level (as
    ``__mp_main__``) and would start the sweep again (multiprocessing refuses it, and every
    worker dies).  Checked in the parent from the calling frames, and in a worker that is
    importing its parent's script (``_inheriting``, set while spawn bootstraps it)."""
    if getattr(mp.current_process(), "_inheriting", False):
        raise ConfigError(MAIN_GUARD)
    frame: Any = sys._getframe(1)
    while frame is not None:
        g = frame.f_globals
        if frame.f_code.co_name == "<module>" and g.get("__name__") == "__main__":
            spec_name = getattr(g.get("__spec__"), "name", None)
            # spawn re-runs the main module unless it is a package's __main__ (python -m pkg)
            if spec_name in ("__main__",) or (spec_name or "").endswith(".__main__"):
                return
            path = frame.f_code.co_filename
            if _guarded(path, frame.f_lineno) is False:
                raise ConfigError(f"{path}, line {frame.f_lineno}: {MAIN_GUARD}")
            return
        frame = frame.f_back


def _local_pool(workers: int) -> ProcessPoolExecutor:
    _check_main_guard()
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker)


DASK_CONNECT_TIMEOUT_S = 10.0
"""How long ``--engine dask`` waits for its scheduler to answer; then the sweep stops with one line."""


def _dask_executor(address: str):
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - dask is an optional dependency
        raise ConfigError("--engine dask needs dask.distributed: pip install 'escortopt[cluster]'") from None
    try:
        client = Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
    except ValueError as exc:
        raise ConfigError(f"--address {address}: not a Dask scheduler address ({exc}); give HOST:PORT") from None
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--address {address}: no Dask scheduler answered within {DASK_CONNECT_TIMEOUT_S:g} s "
                          f"({exc}); start one there (dask scheduler) or give the HOST:PORT of one") from None
    return client, client.get_executor()


def execute(specs: Iterable[RunSpec], store: ResultStore, *, workers: int = 2, engine: str = "local",
            address: str | None = None, resume: bool = False, retries: int = 1,
            progress: bool = True, worker_fn: Callable[[dict], dict] = run_one) -> dict[str, int]:
    """Run every spec not already finished; returns counts of what happened."""
    specs = list(specs)
    if engine not in ("local", "dask"):
        raise ConfigError(f"engine must be 'local' or 'dask', got {engine!r}")
    if engine == "dask" and not address:
        raise ConfigError("--engine dask needs --address HOST:PORT of a Dask scheduler")
    if workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers}")
    store.repair()
    done = store.finished_keys() if resume else set()
    todo = [s for s in specs if s.key not in done]
    counts = {"total": len(specs), "skipped": len(specs) - len(todo), "ok": 0, "error": 0, "worker_died": 0}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(specs), initial=counts["skipped"], unit="run", desc=specs[0].study if specs else "")

    specs_by_key = {s.key: s for s in todo}

    def record(rec: dict[str, Any]) -> None:
        try:
            try:
                store.append(rec)
            except UnstorableRecord as exc:  # (a NaN in a field): the run's error record, re-run by --resume
                rec = _failure(specs_by_key[rec["key"]], f"the run's record cannot be stored: {exc}")
                store.append(rec)
        except OSError as exc:  # the sweep stops; the records written so far stay whole
            full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
            raise ConfigError(f"{store.path}: {'disk full' if full else 'cannot append a record'} "
                              f"({exc.strerror or exc}); the sweep stopped, the runs recorded so far are kept "
                              "(--resume continues)") from None
        counts["ok" if rec["status"] == "ok" else "error"] += 1
        if bar is not None:
            bar.update(1)

    stop = _Signals()
    try:
        with stop:
            if engine == "dask":
                assert address is not None  # checked above
                client, executor = _dask_executor(address)
                try:
                    _drain(executor, todo, record, worker_fn, stop)
                finally:
                    client.close()
            else:
                _run_local(todo, record, workers, retries, worker_fn, counts, stop)
    except Interrupted:
        pass  # told below, once the bar is closed
    finally:
        if bar is not None:
            bar.close()
    if stop.signum is not None:  # (a signal as the last run was recorded stops the study too)
        recorded = counts["skipped"] + counts["ok"] + counts["error"]
        raise Interrupted(stop.signum, f"interrupted ({signal.Signals(stop.signum).name}): {recorded} of "
                                       f"{counts['total']} runs recorded in {store.path}; --resume continues")
    return counts


def _failure(spec: RunSpec, error: str) -> dict[str, Any]:
    return {"key": spec.key, "study": spec.study, "tags": spec.tags, "solver": spec.solver,
            "config": spec.config, "keep_episode": spec.keep_episode, "status": "error", "error": error,
            "versions": versions()}


def _tracked(spec: dict[str, Any], worker_fn, marker_dir: str) -> dict[str, Any]:
    """Run ``worker_fn`` with a marker file present while it runs: if the worker process
    dies, the markers left behind name the runs it was executing."""
    marker = os.path.join(marker_dir, spec["key"])
    with open(marker, "w"):
        pass
    try:
        return worker_fn(spec)
    finally:
        os.remove(marker)


def _drain(executor, todo: list[RunSpec], record, worker_fn, stop: _Signals, broken_ok: bool = False) -> list[RunSpec]:
    """Submit all and record each run as it finishes.  If the executor breaks (a local
    worker died) and ``broken_ok``, return the specs not recorded yet; else [].  If
    ``stop`` notes a signal, every run that has finished is recorded and
    :class:`Interrupted` is raised: the caller stops the runs still executing (a local
    pool's workers are ended; closing a Dask client cancels its runs)."""
    with _no_sigint():
        futures: dict[Future, RunSpec] = {executor.submit(worker_fn, s.to_dict()): s for s in todo}
    recorded: set[str] = set()
    pending = set(futures)

    def take(fut: Future) -> None:
        spec = futures[fut]
        try:
            rec = fut.result()
        except BrokenProcessPool:
            raise
        except Exception as exc:  # the engine failed this run (e.g. a Dask worker died)
            rec = _failure(spec, f"{type(exc).__name__}: {exc}")
        record(rec)
        recorded.add(spec.key)

    while pending:
        finished, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
        for fut in finished:
            try:
                take(fut)
            except BrokenProcessPool:
                if not broken_ok:
                    raise
                return [s for s in futures.values() if s.key not in recorded]
        if stop.signum is not None:
            for fut in pending:  # the runs that finished meanwhile; not those that broke
                if fut.done() and not fut.cancelled() and fut.exception() is None:
                    take(fut)
            stop.check()
    return []


def _run_local(todo: list[RunSpec], record, workers: int, retries: int, worker_fn, counts, stop: _Signals) -> None:
    deaths: dict[str, int] = {}
    queue = list(todo)
    with tempfile.TemporaryDirectory(prefix="escortopt-running-") as marker_dir:
        fn = functools.partial(_tracked, worker_fn=worker_fn, marker_dir=marker_dir)
        while queue:
            stop.check()
            pool = _local_pool(workers)
            try:
                left = _drain(pool, queue, record, fn, stop, broken_ok=True)
            except BaseException:  # interrupted, or the store cannot be written: stop the runs now
                _stop_workers(pool)
                pool.shutdown(wait=True)
                raise
            pool.shutdown(wait=True, cancel_futures=True)
            if not left:
                return
            # a worker died: re-run the runs it may have been executing, one at a time
            counts["worker_died"] += 1
            started = set(os.listdir(marker_dir))
            for name in started:
                os.remove(os.path.join(marker_dir, name))
            suspects = [s for s in left if s.key in started] or left[:1]
            queue = [s for s in left if s not in suspects]
            for spec in suspects:
                _run_suspect(spec, record, fn, retries, deaths, stop)


def _run_suspect(spec: RunSpec, record, fn, retries: int, deaths: dict[str, int], stop: _Signals) -> None:
    """Run one spec alone in a fresh process; retried ``retries`` times if it dies."""
    while True:
        stop.check()
        solo = _local_pool(1)
        try:
            with _no_sigint():
                fut = solo.submit(fn, spec.to_dict())
            while not wait([fut], timeout=POLL_S).done:
                stop.check()
            rec = fut.result()
        except BrokenProcessPool:
            solo.shutdown(wait=True, cancel_futures=True)
            deaths[spec.key] = deaths.get(spec.key, 0) + 1
            if deaths[spec.key] > retries:
                record(_failure(spec, f"worker process died {deaths[spec.key]} times running this run"))
                return
            continue
        except BaseException:  # interrupted: stop the run now
            _stop_workers(solo)
            solo.shutdown(wait=True)
            raise
        solo.shutdown(wait=True, cancel_futures=True)
        record(rec)
        return

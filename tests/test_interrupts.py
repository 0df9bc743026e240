"""A sweep stopped by SIGINT (Ctrl-C) or SIGTERM: its workers stop, every finished run
stays recorded, its marker folder goes, and it says in one line what was kept (exit
status 130 or 143); ``--resume`` continues it."""

import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from escortopt.studies import runner, sweep
from escortopt.studies.cli import main
from escortopt.studies.store import ResultStore

from . import sweep_helpers

ROOT = Path(__file__).resolve().parents[1]
TINY = ('[planner]\nsamples = 30\nelites = 5\niterations = 2\nrounds = 1\nhorizon = 6\n'
        '[task]\ntime_limit = 6.0\n')
FIG3 = ["study", "fig3", "--envs", "3", "--escorts", "1", "--methods", "blind,se", "--quiet", "--workers", "2"]
SWEEP = ("import functools, sys\n"
         "from escortopt.studies import runner, sweep\n"
         "from tests import sweep_helpers\n"
         "runner.execute = functools.partial(sweep.execute, worker_fn=sweep_helpers.first_quick_then_slow)\n"
         "from escortopt.studies.cli import main\n"
         "sys.exit(main(sys.argv[1:]))\n")
"""The command line with a worker function whose first run is recorded at once and whose
others take minutes."""


def _alive(pid: int) -> bool:
    try:
        import psutil
    except ImportError:  # pragma: no cover - psutil comes with dask.distributed
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.parametrize(("sig", "to_group"), [(signal.SIGTERM, False),
                                               pytest.param(signal.SIGINT, False, marks=pytest.mark.slow),
                                               (signal.SIGINT, True)],
                         ids=["SIGTERM", "SIGINT", "Ctrl-C (SIGINT to the process group)"])
@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
def test_an_interrupted_sweep_stops_its_workers_and_keeps_what_it_finished(sig, to_group, tmp_path, monkeypatch):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out, pids, tmp = tmp_path / "out", tmp_path / "pids", tmp_path / "tmp"
    pids.mkdir()
    tmp.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           sweep_helpers.PIDS_ENV: str(pids), "TMPDIR": str(tmp)}
    stdout, stderr = tmp_path / "stdout", tmp_path / "stderr"
    with stdout.open("w") as o, stderr.open("w") as e:
        proc = subprocess.Popen([sys.executable, "-c", SWEEP, *FIG3, "--config", str(config), "--out", str(out)],
                                cwd=ROOT, env=env, start_new_session=True, stdout=o, stderr=e)
    store = out / "results.jsonl"
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None and not (
                store.exists() and store.read_bytes().endswith(b"\n") and len(list(pids.iterdir())) == 2):
            time.sleep(0.1)
        assert proc.poll() is None, stderr.read_text()
        assert list(tmp.glob("escortopt-running-*")), "the sweep's marker folder is there while it runs"
        (os.killpg if to_group else os.kill)(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        workers = [int(p.name) for p in pids.iterdir()]
        survivors = []
        for pid in workers:  # (the workers of a sweep that failed this test)
            if _alive(pid):
                survivors.append(pid)
                os.kill(pid, signal.SIGKILL)
    records = ResultStore(store).records()
    assert len(workers) == 2 and {r["pid"] for r in records} <= set(workers)
    assert survivors == [], "every worker stopped with the sweep"
    name = signal.Signals(sig).name
    assert stderr.read_text() == f"interrupted ({name}): 1 of 6 runs recorded in {store}; --resume continues\n"
    assert proc.returncode == 128 + sig
    assert [r["tags"] for r in records] == [{"method": "blind", "escorts": 0, "env": 0}]
    assert not list(tmp.glob("escortopt-running-*")), "the marker folder is removed"
    assert stdout.read_text() == ""
    # --resume continues: the other runs
    monkeypatch.setattr(runner, "execute", functools.partial(sweep.execute, worker_fn=sweep_helpers.instant))
    assert main([*FIG3, "--config", str(config), "--out", str(out), "--resume"]) == 0
    assert len(ResultStore(store).latest()) == 6


class _SignalsAfterFirst(ResultStore):
    """A store whose first append is followed by a SIGINT to this process (as a Ctrl-C
    while the sweep records)."""

    def append(self, record):
        first = not self.path.exists()
        super().append(record)
        if first:
            signal.raise_signal(signal.SIGINT)


@pytest.mark.slow  # over 5 s: make test-slow (and CI) runs it
@pytest.mark.parametrize("engine", ["local", "dask"])
def test_an_interrupt_stops_the_sweep_in_process_on_either_engine(engine, tmp_path):
    from escortopt.params import Config, Planner, Solvers, Task
    from escortopt.solvers.cem_settings import Cem
    from escortopt.studies.fig3 import fig3_study

    base = Config(planner=Planner(rounds=1, horizon=6), solvers=Solvers(cem=Cem(samples=30, elites=5, iterations=2)),
                  task=Task(time_limit=6))
    specs = fig3_study(base, envs=3, escorts=(1,), methods=("blind", "se")).runs()
    store = _SignalsAfterFirst(tmp_path / "results.jsonl")
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    if engine == "dask":
        distributed = pytest.importorskip("distributed")
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                      dashboard_address=None) as cluster:
            with pytest.raises(sweep.Interrupted) as stopped:
                sweep.execute(specs, store, engine="dask", address=cluster.scheduler_address, progress=False,
                              worker_fn=sweep_helpers.first_quick_then_slow)
    else:
        with pytest.raises(sweep.Interrupted) as stopped:
            sweep.execute(specs, store, workers=2, progress=False, worker_fn=sweep_helpers.first_quick_then_slow)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # handlers restored
    assert stopped.value.exit_code == 130
    assert str(stopped.value) == f"interrupted (SIGINT): 1 of 6 runs recorded in {store.path}; --resume continues"
    (record,) = ResultStore(store.path).records()
    if engine == "local":
        assert not _alive(record["pid"])


def test_runs_that_finished_while_the_signal_came_are_recorded_before_stopping():
    """The runs whose results arrived while the sweep was recording (when the signal
    came) are recorded; only the run still executing is left to --resume."""
    from concurrent.futures import Future

    from escortopt.params import Config
    from escortopt.studies.fig3 import fig3_study

    specs = fig3_study(Config(), envs=2, escorts=(1,), methods=("blind", "se")).runs()
    futures = []

    class Executor:
        def submit(self, fn, spec):
            fut = Future()
            fut.set_running_or_notify_cancel()
            if not futures:  # the first run finishes at once
                fut.set_result(sweep_helpers.instant(spec))
            futures.append((fut, spec))
            return fut

    stop = sweep._Signals()
    recorded = []

    def record(rec):
        recorded.append(rec["key"])
        if len(recorded) == 1:  # the signal comes, and two more runs finish, while the first is appended
            stop.signum = signal.SIGTERM
            for fut, spec in futures[1:3]:
                fut.set_result(sweep_helpers.instant(spec))

    with pytest.raises(sweep.Interrupted):
        sweep._drain(Executor(), specs, record, None, stop)
    assert recorded[0] == specs[0].key and sorted(recorded[1:]) == sorted(s.key for s in specs[1:3])
    assert not futures[3][0].done()  # still executing: the caller stops it

"""Worker functions for the sweep tests (importable by spawned worker processes)."""

import os
import signal

from escortopt.studies.sweep import run_one

KILL_ENV = 1
"""The runs of this environment kill their worker process."""


def kills_env_1(spec):
    if spec["tags"]["env"] == KILL_ENV:
        os.kill(os.getpid(), signal.SIGKILL)
    return run_one(spec)


def instant(spec):
    """A record as a run would give it, without running the episode (for store tests; a
    keep-episode run's episode is an empty dict)."""
    return {"key": spec["key"], "study": spec["study"], "tags": spec["tags"], "solver": spec["solver"],
            "config": spec["config"], "keep_episode": bool(spec.get("keep_episode")), "pid": os.getpid(),
            "status": "ok", "seed": spec["config"]["seed"], "outcome": "timeout", "collided": False,
            "reached": False, "time_to_goal": None, "min_clearance": None, "information_gain": 0.0, "steps": 0,
            "solver_failures": 0, "plan_time_median_s": None, "wall_time_s": 0.0,
            **({"episode": {}} if spec.get("keep_episode") else {})}


def _forced_failure(*args, **kwargs):
    raise RuntimeError("a forced failure")


def se_fails(spec):
    """The SE runs fail inside the run (an error record from :func:`run_one`'s own
    exception path, its configuration valid); every other run is :func:`instant`."""
    if spec["tags"]["method"] != "se":
        return instant(spec)
    import escortopt

    real, escortopt.run_episode = escortopt.run_episode, _forced_failure
    try:
        return run_one(spec)
    finally:
        escortopt.run_episode = real


def se_raises(spec):
    """The SE runs raise out of the worker function (the engine's failure record);
    every other run is :func:`instant`."""
    if spec["tags"]["method"] == "se":
        raise RuntimeError("a forced failure")
    return instant(spec)


def stored(key="k1", study="fig3", **fields):
    """A valid ok record of a made-up run (for tests of the store itself)."""
    spec = {"key": key, "study": study, "tags": {"method": "se", "escorts": 1, "env": 0}, "solver": "cem",
            "config": {"seed": 0}}
    return {**instant(spec), **fields}


PIDS_ENV = "ESCORTOPT_TEST_PIDS"
"""A directory where :func:`first_quick_then_slow` notes the pid of every worker that ran."""


def first_quick_then_slow(spec):
    """Environment 0 of blind is recorded at once; every other run takes 10 minutes (a
    sweep to interrupt).  Each worker's pid is noted in the directory ``$PIDS_ENV``."""
    import time

    folder = os.environ.get(PIDS_ENV)
    if folder:
        with open(os.path.join(folder, str(os.getpid())), "w"):
            pass
    if (spec["tags"]["method"], spec["tags"]["env"]) != ("blind", 0):
        time.sleep(600)
    return instant(spec)


def se_not_finite(spec):
    """The SE runs give a record with a NaN field (JSON has no NaN); every other run is :func:`instant`."""
    rec = instant(spec)
    return {**rec, "information_gain": float("nan")} if spec["tags"]["method"] == "se" else rec


def se_unserialisable(spec):
    """The SE runs give a record with a value JSON cannot hold (a set, deep in a field);
    every other run is :func:`instant`."""
    rec = instant(spec)
    return {**rec, "extra": {"speeds": [0.5, {1, 2}]}} if spec["tags"]["method"] == "se" else rec

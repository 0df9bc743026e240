"""Worker functions for the sweep tests (importable by spawned worker processes)."""

import os
import signal

from studies.sweep import run_one

KILL_ENV = 1
"""The runs of this environment kill their worker process."""


def kills_env_1(spec):
    if spec["tags"]["env"] == KILL_ENV:
        os.kill(os.getpid(), signal.SIGKILL)
    return run_one(spec)


def instant(spec):
    """A record as a run would give it, without running the episode (for store tests)."""
    return {"key": spec["key"], "study": spec["study"], "tags": spec["tags"], "solver": spec["solver"],
            "config": spec["config"], "status": "ok", "seed": spec["config"]["seed"], "outcome": "timeout",
            "collided": False, "reached": False, "time_to_goal": None, "min_clearance": None,
            "information_gain": 0.0, "steps": 0, "solver_failures": 0, "plan_time_median_s": None,
            "wall_time_s": 0.0}

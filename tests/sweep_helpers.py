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

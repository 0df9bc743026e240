"""A run's key, computed in one place: for a new spec (:func:`run_key`) and for a stored
record (:func:`current_key`).

The key hashes everything that defines a run: its full configuration, its solver,
whether its whole episode is kept, and the content of any robot's CasADi step file.  A
record carries the first three (``config``, ``solver``, ``keep_episode``), error records
included, so that its key can be recomputed.  Records
written before ``keep_episode`` was stored say it another way (:func:`keeps_episode`).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

KEEP_EPISODE_STUDIES = frozenset({"fig4", "estimators", "collisions"})
"""The studies whose every run keeps its episode (what a record older than the stored
``keep_episode`` that matches no key is taken to be; ``pa_failures`` keeps the episodes of
one cell only, told apart by the key)."""


def run_key(config: dict[str, Any], solver: Any, keep_episode: bool) -> str:
    """Stable key: a hash of the canonical JSON of everything that defines the run; with a
    robot given as a CasADi step file, also of that file's content (:func:`robot_files`).
    A configuration without one hashes as it always has."""
    files = robot_files(config)
    blob = json.dumps({"config": config, "solver": solver, "keep_episode": keep_episode,
                       **({"robot_files": files} if files else {})}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def robot_files(config: dict[str, Any]) -> dict[str, str]:
    """Role -> the SHA-256 of the step file of each robot of a configuration (plain data)
    whose model is 'casadi' ('unreadable' for a file that cannot be read now): the robot is
    the file's content, which its path does not pin down, so an edited file is another run."""
    from escortopt.params import step_file_sha256

    robots = config.get("robots") if isinstance(config, dict) else None
    files = {}
    for role, spec in sorted(robots.items()) if isinstance(robots, dict) else ():
        if isinstance(spec, dict) and spec.get("model") == "casadi" and isinstance(spec.get("step_file"), str):
            try:
                files[role] = step_file_sha256(spec["step_file"])
            except (OSError, ValueError):  # missing, unreadable, a NUL in the name
                files[role] = "unreadable"
    return files


def keeps_episode(record: dict[str, Any]) -> bool:
    """Whether a stored record's run keeps its episode: its ``keep_episode`` field; in a
    record written before that field, the value its stored key was computed with (the key
    hashes the stored configuration), else whether it holds an episode or its study keeps
    every episode."""
    if "keep_episode" in record:
        return bool(record["keep_episode"])
    if "episode" in record:
        return True
    config = record.get("config")
    if isinstance(config, dict):
        for keep in (False, True):
            if run_key(config, record.get("solver"), keep) == record.get("key"):
                return keep
    return record.get("study") in KEEP_EPISODE_STUDIES


def current_key(record: dict[str, Any]) -> str:
    """The key of a stored record's run as :func:`run_key` computes it now.

    A record's key hashes its full configuration, and the configuration grows: a record
    written before a section existed (``[robots]`` and ``[solvers]`` in escortopt 0.2, a
    sampler's settings later) holds a configuration without it, which
    :meth:`~escortopt.params.Config.from_dict` reads as the run it was (a missing field
    takes its default, which keeps the earlier behaviour).  The key is recomputed from that
    reading, so ``--resume`` and the studies' summaries find the run under the key a new
    spec of it has; a configuration this version cannot read keeps its stored key."""
    config = record.get("config")
    if not isinstance(config, dict):
        return record["key"]
    from escortopt.params import Config

    try:
        upgraded = Config.from_dict(config).to_dict()
    except (ValueError, TypeError):
        return record["key"]
    return run_key(upgraded, record.get("solver"), keeps_episode(record))

"""``escortopt rerun``: re-run stored runs and check the code still gives their results.

A refactor that should not change results proves it here: a seeded sample of a store's
successful records is run again from each record's own configuration and solver (a
configuration of any earlier version is read as it was meant, see
:func:`escortopt.params.Config.from_dict`), and every stored outcome field is compared
exactly (``==`` on the floats: bit for bit).  A record that kept its whole episode
(``keep_episode``: Fig. 4, the estimator study) is also compared pose by pose, plan by
plan and belief by belief.  Each row also names where the record's package versions
differ from the running ones (:func:`escortopt.provenance.version_differences`): a
record made on other builds of numpy, numba or CasADi need not re-run bit for bit, and
apart from them where its compiled target differs (the CPU numba compiled for, numpy's SIMD
dispatch): a record made on another CPU's vector width re-runs to rounding, not bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from escortopt.provenance import version_differences

from .keys import keeps_episode
from .store import ResultStore

FIELDS = ("outcome", "collided", "reached", "time_to_goal", "min_clearance", "information_gain", "steps",
          "solver_failures")
RECORD_ARRAYS = ("poses", "belief_mean", "belief_var", "n_measurements", "time", "final_poses")
"""Episode arrays compared when a record kept its episode (controls and plans too, as
numbers: their nesting changed when controls became (T, nu))."""


def _same_arrays(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel())


def compare(stored: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The names of what differs between a stored record and its re-run ([] = identical)."""
    diff = [f for f in FIELDS if stored.get(f) != new.get(f)]
    if new.get("status") != "ok":
        return [f"status: {new.get('error')}"]
    if "episode" in stored and "episode" in new:
        ra, rb = stored["episode"]["record"], new["episode"]["record"]
        diff += [k for k in (*RECORD_ARRAYS, "controls", "plans") if not _same_arrays(ra[k], rb[k])]
    return diff


def solver_spec(solver: Any) -> str:
    """A record's solver as the CLI spells it ('cem', 'pa=ipopt,ea=cem')."""
    if isinstance(solver, dict):
        return ",".join(f"{role}={name}" for role, name in solver.items())
    return str(solver)


TARGET_FIELDS = ("machine", "numpy_simd", "cpu_target")
"""The provenance that names the compiled target (:mod:`escortopt.provenance`): a record made on
another target may re-run a few ulp apart on the same versions."""


def candidates(path: str | Path, solvers: set[str] | None = None) -> list[dict]:
    """The successful records of the store at ``path`` a re-run draws from (only those whose
    solver is in ``solvers`` if given)."""
    return [r for r in ResultStore(path).latest().values() if r.get("status") == "ok"
            and (solvers is None or solver_spec(r.get("solver")) in solvers)]


def rerun(path: str | Path, sample: int = 10, seed: int = 0, solvers: set[str] | None = None) -> list[dict]:
    """Re-run ``sample`` successful records of the store at ``path`` (drawn with ``seed``;
    only those whose solver is in ``solvers`` if given); one row per record, with where its
    compiled target (``target``; None where the record names its versions but not its
    target) and its other versions (``versions``) differ from the running ones."""
    from .sweep import run_one

    records = candidates(path, solvers)
    rng = np.random.default_rng(seed)
    pick = sorted(rng.choice(len(records), size=min(sample, len(records)), replace=False)) if records else []
    rows = []
    for i in pick:
        r = records[i]
        spec = {"key": r["key"], "study": r["study"], "tags": r["tags"], "solver": r["solver"], "config": r["config"],
                "keep_episode": keeps_episode(r)}
        new = run_one(spec)
        differences = version_differences(r.get("versions"))
        target = [d for d in differences if d.split(" ", 1)[0] in TARGET_FIELDS]
        stored = r.get("versions")  # (no cpu_target in records made before it was named; no versions before them)
        recorded = not isinstance(stored, dict) or "cpu_target" in stored
        rows.append({"key": r["key"], "study": r["study"], "solver": r["solver"], "tags": r["tags"],
                     "differs": compare(r, new), "target": target if recorded else None,
                     "versions": [d for d in differences if d not in target]})
    return rows

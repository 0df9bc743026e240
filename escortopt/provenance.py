"""What a result was made with: the versions of Python and of every package that computes it,
the targets its compiled code runs on (numba's CPU and numpy's SIMD dispatch), and the
project's git commit.

A stored run re-runs bit for bit only on the builds that made it: numpy's and numba's
floating-point kernels, CasADi's and IPOPT's, the QP solvers' all change between releases.
Every episode record and every study record names them (:func:`versions`), and
``escortopt rerun`` says where a record's versions differ from the running ones
(:func:`version_differences`) before it compares results.  ``make`` installs the exact
versions of ``requirements.lock``.  A compiled kernel's bits follow the CPU it is built for
(the vector width changes how a loop is rounded), so a record made on another target
(:func:`cpu_target`, ``numpy_simd``) may re-run a few ulp apart even on the same versions.
"""

from __future__ import annotations

import os
import platform
import subprocess
from functools import cache
from importlib import metadata

PACKAGES = ("escortopt", "numpy", "scipy", "numba", "llvmlite", "casadi", "cvxpy", "clarabel", "osqp", "scs", "cma")
"""The distributions whose version can change a result (the solvers' numerics among them)."""
VECTOR_FEATURES = ("sse4.2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl", "neon", "sve")
"""The CPU features :func:`cpu_target` names: those that change how compiled loops vectorise and round."""
UNCOMPARED = ("git_commit",)
"""Provenance that :func:`version_differences` leaves out: the code itself is what a re-run checks."""


@cache
def versions() -> dict[str, str]:
    """``{"python": "3.11.7", "numpy": "2.4.6", ...}`` for this process; a package that is not
    installed is absent."""
    out = {"python": platform.python_version(), "machine": platform.machine(), "numpy_simd": _numpy_simd(),
           "cpu_target": cpu_target()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    commit = git_commit()
    if commit:
        out["git_commit"] = commit
    return out


def cpu_target() -> str:
    """The CPU numba compiles the kernels for and the vector features it may use, as numba
    reads them (``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES``, else the host's):
    ``"znver3: sse4.2,avx,avx2,fma"``; a pinned CPU is marked ``(pinned)``, and one pinned
    with an empty feature list has that CPU's own (``"haswell (pinned): its own features"``)."""
    import llvmlite.binding as llvm
    from numba.core import config

    cpu, features = getattr(config, "CPU_NAME", None), getattr(config, "CPU_FEATURES", None)  # (set from the env)
    name = f"{cpu} (pinned)" if cpu else llvm.get_host_cpu_name()
    if features is None:
        enabled = {k for k, on in llvm.get_host_cpu_features().items() if on}
    elif not features.strip():
        return f"{name}: its own features"
    else:
        enabled = {f[1:] for f in features.split(",") if f.startswith("+")}
    return f"{name}: " + ",".join(f for f in VECTOR_FEATURES if f in enabled)


def git_commit() -> str | None:
    """The project's git commit (``"+dirty"`` after it when the tracked files differ), when
    escortopt runs from a git checkout of itself, else None."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if not os.path.exists(os.path.join(root, ".git")):
        return None
    try:
        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode:
            return None
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def _numpy_simd() -> str:
    """The SIMD targets numpy dispatches to on this CPU ("X86_V3", "X86_V3,X86_V4,AVX512_ICL"):
    numpy's vectorised log and exp differ in the last bit between them, so a record made on a
    CPU with AVX-512 can re-run one ulp apart here (seen: a belief's information gain)."""
    import importlib

    try:
        umath = importlib.import_module("numpy._core._multiarray_umath")
    except ImportError:  # pragma: no cover - numpy < 2 names it numpy.core
        return "unknown"
    features = getattr(umath, "__cpu_features__", {})
    return ",".join(t for t in getattr(umath, "__cpu_dispatch__", []) if features.get(t)) or "baseline"


def version_differences(stored: dict[str, str] | None, running: dict[str, str] | None = None) -> list[str]:
    """``["numpy 2.4.6 -> 2.5.0", ...]``: where a record's versions differ from the running
    ones (``["versions not recorded"]`` for a record made before records named them)."""
    if not isinstance(stored, dict):
        return ["versions not recorded"]
    running = versions() if running is None else running
    return [f"{name} {stored.get(name, 'absent')} -> {running.get(name, 'absent')}"
            for name in sorted((set(stored) | set(running)) - set(UNCOMPARED)) if stored.get(name) != running.get(name)]

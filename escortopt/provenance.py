"""What a result was made with: the versions of Python and of every package that computes it,
and the SIMD targets numpy runs on.

A stored run re-runs bit for bit only on the builds that made it: numpy's and numba's
floating-point kernels, CasADi's and IPOPT's, the QP solvers' all change between releases.
Every episode record and every study record names them (:func:`versions`), and
``escortopt rerun`` says where a record's versions differ from the running ones
(:func:`version_differences`) before it compares results.  ``make`` installs the exact
versions of ``requirements.lock``.
"""

from __future__ import annotations

import platform
from functools import cache
from importlib import metadata

PACKAGES = ("escortopt", "numpy", "scipy", "numba", "llvmlite", "casadi", "cvxpy", "clarabel", "osqp", "scs", "cma")
"""The distributions whose version can change a result (the solvers' numerics among them)."""


@cache
def versions() -> dict[str, str]:
    """``{"python": "3.11.7", "numpy": "2.4.6", ...}`` for this process; a package that is not
    installed is absent."""
    out = {"python": platform.python_version(), "machine": platform.machine(), "numpy_simd": _numpy_simd()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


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
            for name in sorted(set(stored) | set(running)) if stored.get(name) != running.get(name)]

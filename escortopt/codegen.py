"""CasADi functions compiled to machine code with the system's C compiler (issue 20, item 4).

:func:`compiled` turns a numeric CasADi Function into one loaded from a shared library:
CasADi's code generator writes its C source, the system's C compiler (``cc``, or
``$CC``) builds it with ``-O2 -ffp-contract=off`` -- no fused multiply-adds and no
fast-math, so every operation rounds as it does in CasADi's own virtual machine, and the
results are bit for bit the same (``tests/test_codegen.py``) -- and ``casadi.external``
loads it.  A robot given as a CasADi step rolls out through it about 2.8x faster
(:class:`escortopt.robots.CasadiRobot`).

The libraries are cached on disk, keyed by a hash of the source and the flags, in
``$ESCORTOPT_CACHE`` (default: ``$XDG_CACHE_HOME/escortopt`` or ``~/.cache/escortopt``),
each written under a temporary name and renamed into place, so sweep workers that build
the same function at once do not collide.  Without a compiler, with
``ESCORTOPT_CODEGEN=0``, or when building fails, :func:`compiled` returns None and the
caller keeps CasADi's virtual machine (the same results, slower).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
"""The compiler flags: optimised, but no contraction into FMAs (bit-identical rounding)."""


def cache_dir() -> Path:
    """Where the compiled libraries are kept."""
    if os.environ.get("ESCORTOPT_CACHE"):
        return Path(os.environ["ESCORTOPT_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "escortopt"


def compiler() -> str | None:
    """The C compiler to use ($CC, else cc, gcc or clang on the PATH), or None."""
    if os.environ.get("ESCORTOPT_CODEGEN", "1") == "0":
        return None
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def compiled(fn: ca.Function) -> ca.Function | None:
    """``fn`` loaded from a compiled shared library (cached), or None where that cannot be
    done (no compiler, codegen switched off, a build error)."""
    cc = compiler()
    if cc is None:
        return None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator("escortopt_fn.c", {"with_header": False})
            cg.add(fn)
            cg.generate(tmp + os.sep)
            source = Path(tmp, "escortopt_fn.c").read_bytes()
        digest = hashlib.sha256(source + " ".join((cc, *FLAGS)).encode()).hexdigest()[:20]
        directory = cache_dir()
        directory.mkdir(parents=True, exist_ok=True)
        lib = directory / f"{fn.name()}-{digest}.so"
        if not lib.exists():
            fd, tmp_src = tempfile.mkstemp(suffix=".c", dir=directory)
            with os.fdopen(fd, "wb") as fh:
                fh.write(source)
            tmp_lib = tmp_src[:-2] + ".so"
            try:
                subprocess.run([cc, *FLAGS, tmp_src, "-o", tmp_lib, "-lm"], check=True, capture_output=True,
                               timeout=300)
                os.replace(tmp_lib, lib)
            finally:
                for leftover in (tmp_src, tmp_lib):
                    if os.path.exists(leftover):
                        os.unlink(leftover)
        return ca.external(fn.name(), str(lib))
    except (OSError, subprocess.SubprocessError, RuntimeError):
        return None

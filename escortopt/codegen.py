"""CasADi functions compiled to machine code with the system's C compiler (issue 20, item 4).

Two ways, both cached on disk:

* :func:`compiled` turns a numeric CasADi Function into one loaded from a shared library:
  CasADi's code generator writes its C source, the system's C compiler (``cc``, or
  ``$CC``) builds it with ``-O2 -ffp-contract=off`` -- no fused multiply-adds and no
  fast-math, so every operation rounds as it does in CasADi's own virtual machine, and
  the results are bit for bit the same (``tests/test_codegen.py``) -- and
  ``casadi.external`` loads it.
* :func:`lanes` turns a robot's scalar step function into a C loop over the samples: each
  instruction of the step's SX algorithm becomes one C statement, and the loop over the K
  samples (innermost, ``#pragma omp simd``) runs four samples at a time in the vector
  registers.  Arithmetic is still IEEE, rounded as CasADi rounds it (no fused
  multiply-adds, no reassociation); the transcendental functions (sin, cos, exp, ...)
  are glibc's vector versions (libmvec, at most 4 ulp from the correctly rounded value,
  where the scalar libm is within 1), so a rollout agrees with the virtual machine's to
  about 1e-15 relative, not bit for bit.  This is the samplers' path for a
  :class:`escortopt.robots.CasadiRobot`: the example robot's rollout is several times
  faster than through :func:`compiled` (``escortopt bench``, ``dec_cem_step_casadi_pa``).
  A step using an operation this printer does not know (a call node, a lookup table)
  returns None, and the caller takes :func:`compiled`.

The libraries are kept in ``$ESCORTOPT_CACHE`` (default: ``$XDG_CACHE_HOME/escortopt`` or
``~/.cache/escortopt``), keyed by a hash of the source, the compiler, the flags and (for
:func:`lanes`, built for this CPU with ``-march=native``) the processor; each is written
under a temporary name and renamed into place, so sweep workers that build the same
function at once do not collide.  ``ESCORTOPT_CODEGEN`` chooses: ``0`` none (CasADi's
virtual machine), ``exact`` only :func:`compiled` (bit for bit the virtual machine), unset
or ``1`` both.  Without a compiler, or when building or loading fails, both return None
and the caller keeps the slower path (the same results to rounding).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
"""The compiler flags for :func:`compiled`: optimised, but no contraction into FMAs
(bit-identical rounding)."""
LANE_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fopenmp-simd", "-fPIC", "-shared",
              "-Wl,-z,defs")
"""The compiler flags for :func:`lanes`: vectorised for this CPU, still without FMAs or
fast-math (``-fno-math-errno`` only drops errno, which nothing reads); every symbol
resolved at link time, so a missing vector function fails the build, not a call."""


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


def _library(name: str, source: bytes, flags: tuple[str, ...], libs: tuple[str, ...], key: str = "") -> Path | None:
    """The shared library built from C ``source`` (cached under a hash of it, the compiler,
    the flags and ``key``), or None when there is no compiler or the build fails."""
    cc = compiler()
    if cc is None:
        return None
    digest = hashlib.sha256(source + " ".join((cc, *flags, *libs, key)).encode()).hexdigest()[:20]
    directory = cache_dir()
    lib = directory / f"{name}-{digest}.so"
    if lib.exists():
        return lib
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp_src = tempfile.mkstemp(suffix=".c", dir=directory)
        with os.fdopen(fd, "wb") as fh:
            fh.write(source)
        tmp_lib = tmp_src[:-2] + ".so"
        try:
            subprocess.run([cc, *flags, tmp_src, "-o", tmp_lib, *libs], check=True, capture_output=True, timeout=300)
            os.replace(tmp_lib, lib)
        finally:
            for leftover in (tmp_src, tmp_lib):
                if os.path.exists(leftover):
                    os.unlink(leftover)
    except (OSError, subprocess.SubprocessError):
        return None
    return lib


def compiled(fn: ca.Function) -> ca.Function | None:
    """``fn`` loaded from a compiled shared library (cached), or None where that cannot be
    done (no compiler, codegen switched off, a build error)."""
    if compiler() is None:
        return None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator("escortopt_fn.c", {"with_header": False})
            cg.add(fn)
            cg.generate(tmp + os.sep)
            source = Path(tmp, "escortopt_fn.c").read_bytes()
        lib = _library(fn.name(), source, FLAGS, ("-lm",))
        return None if lib is None else ca.external(fn.name(), str(lib))
    except (OSError, RuntimeError):
        return None


# ------------------------------------------------------------------- the lanes' printer

_BINARY = {ca.OP_ADD: "({0}+{1})", ca.OP_SUB: "({0}-{1})", ca.OP_MUL: "({0}*{1})", ca.OP_DIV: "({0}/{1})",
           ca.OP_LT: "({0}<{1})", ca.OP_LE: "({0}<={1})", ca.OP_EQ: "({0}=={1})", ca.OP_NE: "({0}!={1})",
           ca.OP_AND: "(double)(({0}!=0)&({1}!=0))", ca.OP_OR: "(double)(({0}!=0)|({1}!=0))",
           ca.OP_FMOD: "fmod({0},{1})", ca.OP_COPYSIGN: "copysign({0},{1})",
           # C's fmin / fmax (a NaN loses) and the logic without short circuits: selects, which vectorise
           ca.OP_FMIN: "((({0}<{1})|({1}!={1}))?{0}:{1})", ca.OP_FMAX: "((({0}>{1})|({1}!={1}))?{0}:{1})",
           ca.OP_IF_ELSE_ZERO: "({0}?{1}:0.)"}
_UNARY = {ca.OP_ASSIGN: "{0}", ca.OP_NEG: "(-{0})", ca.OP_SQ: "({0}*{0})", ca.OP_TWICE: "(2.*{0})",
          ca.OP_INV: "(1./{0})", ca.OP_NOT: "(!{0})", ca.OP_FABS: "fabs({0})",
          ca.OP_SIGN: "({0}<0?-1.:({0}>0?1.:{0}))", ca.OP_SQRT: "sqrt({0})", ca.OP_FLOOR: "floor({0})",
          ca.OP_CEIL: "ceil({0})"}
_VECTOR = {ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TAN: "tan",
           ca.OP_ASIN: "asin", ca.OP_ACOS: "acos", ca.OP_ATAN: "atan", ca.OP_SINH: "sinh", ca.OP_COSH: "cosh",
           ca.OP_TANH: "tanh", ca.OP_ASINH: "asinh", ca.OP_ACOSH: "acosh", ca.OP_ATANH: "atanh", ca.OP_ERF: "erf",
           ca.OP_LOG1P: "log1p", ca.OP_EXPM1: "expm1"}
"""The unary functions glibc's libmvec has in vector form (declared ``omp declare simd``)."""
_VECTOR2 = {ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_ATAN2: "atan2", ca.OP_HYPOT: "hypot"}
"""The binary ones."""
_HEADER = """\
/* generated by escortopt.codegen.lanes: one robot step over the samples' lanes */
extern double fabs(double), sqrt(double), floor(double), ceil(double), fmod(double, double), copysign(double, double);
"""


def _c_number(v: float) -> str:
    """A double as a C expression that reads back the same bits."""
    if math.isnan(v):
        return "(0.0/0.0)"
    if math.isinf(v):
        return "(1.0/0.0)" if v > 0 else "(-1.0/0.0)"
    return repr(v)


def _lanes_source(step: ca.Function) -> tuple[str, list[str]] | None:
    """C source of ``rollout(K, T, S0, U, dt, p, out)`` for the SX step ``step`` (state,
    control, dt[, params]) -> next state and the vector functions it calls, or None where
    an instruction is not printable."""
    if not step.is_a("SXFunction") or any(not step.sparsity_in(i).is_dense() for i in range(step.n_in())):
        return None
    nx, nu = step.size1_in(0), step.size1_in(1)
    lines: list[str] = []
    used: set[str] = set()
    for k in range(step.n_instructions()):
        op, ins, outs = step.instruction_id(k), step.instruction_input(k), step.instruction_output(k)
        if op == ca.OP_INPUT:
            src = ("s[{1}*K+k]", "u[{1}*K+k]", "dt", "p[{1}]")[ins[0]].format(*ins)
            lines.append(f"w{outs[0]}={src};")
        elif op == ca.OP_OUTPUT:
            lines.append(f"o[{outs[1]}*K+k]=w{ins[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"w{outs[0]}={_c_number(float(step.instruction_constant(k)))};")
        else:
            args = [f"w{i}" for i in ins]
            if op in _BINARY:
                expr = _BINARY[op].format(*args)
            elif op in _UNARY:
                expr = _UNARY[op].format(*args)
            elif op in _VECTOR or op in _VECTOR2:
                name = _VECTOR.get(op) or _VECTOR2[op]
                expr = f"{name}({','.join(args)})"
                used.add(name)
            else:
                return None
            lines.append(f"w{outs[0]}={expr};")
    body = "\n    ".join(lines)
    work = ", ".join(f"w{i}" for i in range(max(step.sz_w(), 1)))
    # each function with a vector form, declared so (libmvec has the clones)
    binary = set(_VECTOR2.values())
    declared = "".join(f"#pragma omp declare simd notinbranch\nextern double {name}"
                       f"(double{', double' * (name in binary)}) __attribute__((const));\n" for name in sorted(used))
    return _HEADER + declared + f"""
static void step(long K, const double* restrict s, const double* restrict u, double dt, const double* restrict p,
                 double* restrict o) {{
  #pragma omp simd
  for (long k = 0; k < K; k++) {{
    double {work};
    {body}
  }}
}}

void escortopt_rollout(long K, long T, const double* S0, const double* U, double dt, const double* p, double* out) {{
  for (long t = 0; t < T; t++)
    step(K, t ? out + (t - 1) * {nx} * K : S0, U + t * {nu} * K, dt, p, out + t * {nx} * K);
}}
""", sorted(used)


def _processor() -> str:
    """What ``-march=native`` builds for: the CPU's model and flags (Linux), else platform's
    description, so that a cache shared between machines never hands one CPU another's code."""
    try:
        with open("/proc/cpuinfo") as fh:
            keep = [line for line in fh if line.startswith(("model name", "flags"))][:2]
        return "".join(keep)
    except OSError:
        return platform.processor() + platform.machine()


class Lanes:
    """A robot step's rollout over the samples, compiled by :func:`lanes`: called with the
    start states S0 (nx, K), the controls U (T, nu, K), dt and the parameters (n_p,), it
    returns the states (T, nx, K) after each step."""

    def __init__(self, path: Path, nx: int, nu: int):
        self.path, self.nx, self.nu = path, nx, nu
        self._fn = ctypes.CDLL(str(path)).escortopt_rollout
        dptr = ctypes.POINTER(ctypes.c_double)
        self._fn.argtypes = [ctypes.c_long, ctypes.c_long, dptr, dptr, ctypes.c_double, dptr, dptr]
        self._fn.restype = None

    def __call__(self, S0: np.ndarray, U: np.ndarray, dt: float, p: np.ndarray) -> np.ndarray:
        T, nu, K = U.shape
        if nu != self.nu or S0.shape != (self.nx, K):
            raise ValueError(f"the rollout takes S0 ({self.nx}, K) and U (T, {self.nu}, K); got {S0.shape} and "
                             f"{U.shape}")
        S0, U = np.ascontiguousarray(S0, dtype=float), np.ascontiguousarray(U, dtype=float)
        p = np.ascontiguousarray(p, dtype=float) if np.size(p) else np.zeros(1)
        out = np.empty((T, self.nx, K))
        dptr = ctypes.POINTER(ctypes.c_double)
        self._fn(K, T, S0.ctypes.data_as(dptr), U.ctypes.data_as(dptr), float(dt), p.ctypes.data_as(dptr),
                 out.ctypes.data_as(dptr))
        return out


def lanes(step: ca.Function) -> Lanes | None:
    """The rollout of SX ``step`` (state, control, dt[, params]) -> next state compiled as a
    loop over the samples' lanes (:class:`Lanes`), or None: ``ESCORTOPT_CODEGEN`` is ``0``
    or ``exact``, there is no compiler, an instruction is not one this printer knows, or
    the build or the load fails."""
    if os.environ.get("ESCORTOPT_CODEGEN", "1") == "exact":
        return None
    printed = _lanes_source(step)
    if printed is None:
        return None
    source, used = printed
    # not a builtin: GCC would merge a sin and a cos of one argument into a scalar sincos,
    # which has no vector form
    flags = LANE_FLAGS + tuple(f"-fno-builtin-{name}" for name in used)
    lib = _library(f"{step.name()}-lanes", source.encode(), flags, ("-lmvec", "-lm"), _processor())
    if lib is None:
        return None
    try:
        return Lanes(lib, step.size1_in(0), step.size1_in(1))
    except (OSError, AttributeError):
        return None

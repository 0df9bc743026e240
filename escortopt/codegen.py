"""CasADi functions compiled to machine code with the system's C compiler.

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
:func:`lanes`, built for this CPU with ``-march=native``) the processor.  Each is built in a
private temporary directory, written to the cache under a temporary name and renamed into
place (so sweep workers that build the same function at once do not collide), with a sidecar
``<library>.sha256`` beside it: the SHA-256 of its bytes and its name, in ``sha256sum``'s
format.  A cached library is loaded only when the cache directory, the library and the
sidecar are all the current user's and writable by no one else (the directory is created
mode 0700, whatever the umask) and the bytes match the sidecar; a library that fails any of
these, or does not load, is rebuilt.  What is loaded is the verified bytes themselves: a
fresh copy of them in the cache directory, reached through the descriptor of the directory
that was checked, and removed once loaded.  A cache directory that is another user's or
writable by its group or others is not used (a warning says so, once): each process then
builds its libraries privately, in a temporary directory.  ``ESCORTOPT_CODEGEN`` chooses
(:func:`mode`): ``0``, ``off``, ``false`` or ``no`` none (CasADi's virtual machine),
``exact`` only :func:`compiled` (bit for bit the virtual machine), ``1``, ``on``, ``true``,
``yes`` or unset both; any other value is an error.  Without a compiler, or when building or
loading fails, both return None and the caller keeps the slower path (the same results to
rounding).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import math
import os
import platform
import secrets
import shutil
import stat
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import casadi as ca
import numpy as np

from .params import ConfigError

_T = TypeVar("_T")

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


_MODES = {"0": "none", "off": "none", "false": "none", "no": "none", "exact": "exact",
          "": "both", "1": "both", "on": "both", "true": "both", "yes": "both"}


def mode() -> str:
    """What ``ESCORTOPT_CODEGEN`` asks for: ``"none"`` (0, off, false, no: CasADi's virtual
    machine), ``"exact"`` (only :func:`compiled`) or ``"both"`` (1, on, true, yes, or unset);
    any other value is a :class:`~escortopt.params.ConfigError`."""
    value = os.environ.get("ESCORTOPT_CODEGEN", "")
    try:
        return _MODES[value.strip().lower()]
    except KeyError:
        raise ConfigError(f"ESCORTOPT_CODEGEN must be 0/off/false/no (CasADi's virtual machine), exact (only the "
                          f"bit-for-bit compiled code) or 1/on/true/yes (both, as when unset), got {value!r}") from None


def compiler() -> str | None:
    """The C compiler to use ($CC, else cc, gcc or clang on the PATH), or None (also when
    ``ESCORTOPT_CODEGEN`` switches codegen off)."""
    if mode() == "none":
        return None
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


# ------------------------------------------------------------------------ the cache

_SIDECAR = ".sha256"
_refused: set[str] = set()
"""The cache directories this process has warned about."""
_private_builds: dict[str, bytes] = {}
"""The libraries this process built while its cache directory was refused, by file name."""


def _not_yours_alone(st: os.stat_result) -> str | None:
    """Why a file or directory of status ``st`` cannot be trusted (another user's, or writable
    by its group or by others), or None."""
    if st.st_uid != os.getuid():
        return f"is owned by uid {st.st_uid}, not by you (uid {os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is writable by its group or by others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _open_cache() -> tuple[int, str] | None:
    """A descriptor of the cache directory (created 0700 where missing) and its path, or None,
    with a warning once per directory, where it is not yours alone or cannot be opened."""
    directory = cache_dir()
    reason: str | None
    try:
        directory.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.mkdir(directory, 0o700)
            os.chmod(directory, 0o700)  # whatever the umask
        except FileExistsError:
            pass
        dfd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as exc:
        reason = f"cannot be opened ({exc.strerror})"
    else:
        reason = _not_yours_alone(os.fstat(dfd))
        if reason is None:
            return dfd, str(directory)
        os.close(dfd)
    if str(directory) not in _refused:
        _refused.add(str(directory))
        warnings.warn(f"the codegen cache {directory} {reason}: not used, the compiled code is built privately "
                      f"for each process instead (make the directory yours with mode 700, or set ESCORTOPT_CACHE "
                      f"to one that is)", RuntimeWarning, stacklevel=4)
    return None


def _read_private(dfd: int, name: str) -> bytes | None:
    """The bytes of regular file ``name`` in directory ``dfd`` (not through a symlink), or None
    where it is missing or not yours alone."""
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW, dir_fd=dfd)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or _not_yours_alone(st) is not None:
            return None
        with os.fdopen(os.dup(fd), "rb") as fh:
            return fh.read()
    except OSError:
        return None
    finally:
        os.close(fd)


def _create_private(dfd: int, name: str, data: bytes) -> None:
    """A new file ``name`` in directory ``dfd`` holding ``data``, mode 0600."""
    fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600, dir_fd=dfd)
    with os.fdopen(fd, "wb") as fh:
        os.fchmod(fd, 0o600)  # whatever the umask
        fh.write(data)


def _write_private(dfd: int, name: str, data: bytes) -> None:
    """``data`` into file ``name`` in directory ``dfd``: written under a temporary name and
    renamed into place (replacing whatever was there)."""
    tmp = f".{name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"
    try:
        _create_private(dfd, tmp, data)
        os.replace(tmp, name, src_dir_fd=dfd, dst_dir_fd=dfd)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp, dir_fd=dfd)


def _sidecar(data: bytes, name: str) -> bytes:
    """What the sidecar of library ``name`` holding ``data`` says (``sha256sum``'s format)."""
    return f"{hashlib.sha256(data).hexdigest()}  {name}\n".encode()


def _load_copy(dfd: int, directory: str, data: bytes, load: Callable[[str], _T]) -> _T | None:
    """``load`` of a fresh private copy of ``data`` in directory ``dfd`` (at ``directory``),
    removed once loaded, or None where loading fails.  Loaded through the directory's
    descriptor where ``/proc`` has it, so it is the directory that was checked; each copy has a
    name of its own, so the dynamic loader never mistakes it for one loaded before."""
    name = f".load-{hashlib.sha256(data).hexdigest()[:32]}-{secrets.token_hex(8)}.so"
    _create_private(dfd, name, data)
    try:
        via_fd = f"/proc/self/fd/{dfd}"
        return load(os.path.join(via_fd if os.path.isdir(via_fd) else directory, name))
    except (OSError, RuntimeError, AttributeError):
        return None
    finally:
        os.unlink(name, dir_fd=dfd)


def _build(cc: str, source: bytes, flags: tuple[str, ...], libs: tuple[str, ...]) -> bytes | None:
    """The shared library built from C ``source`` in a private temporary directory (under fixed
    file names, so the bytes depend on nothing else), or None where the build fails."""
    try:
        with tempfile.TemporaryDirectory(prefix="escortopt-build-") as tmp:
            Path(tmp, "escortopt.c").write_bytes(source)
            subprocess.run([shutil.which(cc) or cc, *flags, "escortopt.c", "-o", "escortopt.so", *libs], cwd=tmp,
                           check=True, capture_output=True, timeout=300)
            return Path(tmp, "escortopt.so").read_bytes()
    except (OSError, subprocess.SubprocessError):
        return None


def _library(name: str, source: bytes, flags: tuple[str, ...], libs: tuple[str, ...], key: str,
             load: Callable[[str], _T]) -> _T | None:
    """``load`` of the shared library built from C ``source`` (cached under a hash of it, the
    compiler, the flags and ``key``, and verified: see the module's docstring), or None when
    there is no compiler or the build or the load fails."""
    cc = compiler()
    if cc is None:
        return None
    digest = hashlib.sha256(source + " ".join((cc, *flags, *libs, key)).encode()).hexdigest()[:20]
    filename = f"{name}-{digest}.so"
    cache = _open_cache()
    try:
        if cache is None:  # built once in this process and loaded from a private temporary directory
            data = _private_builds.get(filename) or _build(cc, source, flags, libs)
            if data is None:
                return None
            _private_builds[filename] = data
            with tempfile.TemporaryDirectory(prefix="escortopt-") as tmp:
                tfd = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY)
                try:
                    return _load_copy(tfd, tmp, data, load)
                finally:
                    os.close(tfd)
        dfd, directory = cache
        data = _read_private(dfd, filename)
        if data is not None and _read_private(dfd, filename + _SIDECAR) == _sidecar(data, filename):
            loaded = _load_copy(dfd, directory, data, load)
            if loaded is not None:
                return loaded
        data = _build(cc, source, flags, libs)  # missing, or not to be trusted: built afresh
        if data is None:
            return None
        _write_private(dfd, filename, data)
        _write_private(dfd, filename + _SIDECAR, _sidecar(data, filename))
        return _load_copy(dfd, directory, data, load)
    except OSError:
        return None
    finally:
        if cache is not None:
            os.close(cache[0])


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
    except (OSError, RuntimeError):
        return None
    return _library(fn.name(), source, FLAGS, ("-lm",), "", lambda path: ca.external(fn.name(), path))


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

    def __init__(self, path: str, nx: int, nu: int):
        self.nx, self.nu = nx, nu
        self._fn = ctypes.CDLL(path).escortopt_rollout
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
    loop over the samples' lanes (:class:`Lanes`), or None: ``ESCORTOPT_CODEGEN`` is not
    ``both`` (:func:`mode`), there is no compiler, an instruction is not one this printer knows, or
    the build or the load fails."""
    if mode() != "both":
        return None
    printed = _lanes_source(step)
    if printed is None:
        return None
    source, used = printed
    # not a builtin: GCC would merge a sin and a cos of one argument into a scalar sincos,
    # which has no vector form
    flags = LANE_FLAGS + tuple(f"-fno-builtin-{name}" for name in used)
    nx, nu = step.size1_in(0), step.size1_in(1)
    return _library(f"{step.name()}-lanes", source.encode(), flags, ("-lmvec", "-lm"), _processor(),
                    lambda path: Lanes(path, nx, nu))

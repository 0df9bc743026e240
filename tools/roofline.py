"""How far each hot kernel of the Dec-CEM step is from this core's limits: a development
tool, run from the repository's root as::

    python tools/roofline.py [--repeats R] [--json FILE] [--markdown FILE]

For each compiled kernel of the bench's step (:func:`escortopt.studies.bench.bench_context`, the
``dec_cem_step``) the table gives the floating-point operations and bytes of a call,
the achieved rate, and its fraction of this core's peak, measured here by
:func:`peak_flops`; with :func:`stream_bandwidth` each kernel is placed on a roofline,
``min(peak, bandwidth x flops / byte)``.

**How the work is counted.**  Not by hardware counters (``perf stat`` reports them as not
supported on the development machine, a virtual one: :func:`perf_counters`), but from the
kernels' source:
the operations of one inner-loop term (one avoid factor, one pose of a rollout, one
(pose, sample) of the visit counts, ...) are counted once, by hand, in the constants below,
and multiplied by the number of terms the call actually evaluates.  That number depends
on the data (the block culling, the pairs an escort's poses see, which branch of the
corridor estimator a pair takes), so each kernel has a numpy replica of its pruning and
branching (``work_*`` below) that runs on the very arguments of a recorded call and counts
what the kernel does, without running it.  Conventions:

* a flop is an add, subtract, multiply, divide or square root (one each); a fused
  multiply-add is two; min, max, compares, selects, negations and conversions are not
  counted;
* divisions and square roots are also counted apart (``div``, ``sqrt``): they cannot be
  fused into an FMA and take several cycles each;
* calls into the maths library (``exp``, ``log``, ``log1p``, ``expm1``, ``hypot``,
  ``sin``, ``cos``) are counted apart (``libm``) and add no flops: their internal
  arithmetic, scalar and branchy, is not in the count, so a kernel that calls them does
  more work than its flops say;
* scalars a call computes once (a constant, a loop-invariant product) are left out where
  the compiler hoists them; a handful of flops a call;
* bytes are the compulsory traffic: every input element the call reads, every output
  element it writes, each once; scratch arrays and temporaries are not counted, nor
  re-reads from cache.

The per-term counts are checked against the compiled code: :func:`compiled_loops`
compiles the vectorised kernels afresh in a subprocess and counts the packed
floating-point instructions in each one's hottest inner loop (``vfmadd...pd`` as two
flops per lane, ``vmulpd``, ``vaddpd``, ``vsubpd``, ``vdivpd`` as one).

**How the time is measured.**  One bench step is run with every kernel's Python-level
entry point wrapped to record its arguments (after two warm-up steps); then every
recorded call is replayed on its own arguments, ``repeats`` times in turn (all the calls,
then all again, ...), and each call's median is taken.  A kernel's time per step is the
sum of its calls' medians (the numba dispatch of each call included), its rate the flops
of those calls over that time.  The detection-aware corridor kernel comes from the bench
step with ``planner.prediction = "detection"``, and the PA-reward throughput row from the
bench's throughput setting (K = 1000, one escort; the kernel alone, without the rollout
the bench's row includes).  The peak the fractions are taken of is timed in turn with the
replays (one short timing of the peak loop before each pass: :func:`peak_timer`), as the
bench times every ratio: on a shared machine another job on the other core slows both
alike.
"""

from __future__ import annotations

import copy
import importlib
import json
import math
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

# --- this core's limits -------------------------------------------------------------------

PEAK_CHAINS = 10
"""Independent accumulators of the peak loop; each is a vector of 4 doubles (AVX2) once
LLVM vectorises it, so 40 FMA chains: enough to hide the FMA latency (about 4 cycles) on
two FMA pipes (8 vector chains needed).  With the 10 multipliers they need more than the 16
vector registers, so some multipliers are memory operands: loads the loop has to spare (8
and 12 chains measured slower here)."""

PEAK_LANES = 2048
"""Doubles the peak loop streams through (16 KiB: in the 32 KiB L1 data cache), one load
per 10 FMAs."""


def _fma_chains(v, reps, c):
    """10 sums of v[i] * c_j over the L1-resident v, reps times: 10 FMA chains that LLVM
    vectorises (fastmath) into 10 ``vfmadd231pd`` per 4 elements of v.  Each multiplier
    differs (otherwise v[i] * c is computed once and only adds are left)."""
    c0, c1, c2, c3, c4 = c, c * 1.001, c * 1.002, c * 1.003, c * 1.004
    c5, c6, c7, c8, c9 = c * 1.005, c * 1.006, c * 1.007, c * 1.008, c * 1.009
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = 0.0
    m = v.shape[0]
    for _ in range(reps):
        for i in range(m):
            x = v[i]
            a0 += x * c0
            a1 += x * c1
            a2 += x * c2
            a3 += x * c3
            a4 += x * c4
            a5 += x * c5
            a6 += x * c6
            a7 += x * c7
            a8 += x * c8
            a9 += x * c9
    return a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7 + a8 + a9


_peak_loop = njit(fastmath=True)(_fma_chains)
"""The peak loop: reassociation lets LLVM vectorise the sums, contraction fuses the
multiply-adds (``inspect_asm`` shows ``vfmadd231pd`` on ``ymm`` registers: :func:`peak_flops`
checks it)."""

_scalar_loop = njit(_fma_chains)
"""The same loop without fastmath: IEEE order, so scalar ``vmulsd`` and ``vaddsd`` (the
reference a vectorised loop must beat)."""


@njit(fastmath=True)
def _triad(a, b, c, s, reps):
    """STREAM's triad a = b + s c, reps times."""
    for _ in range(reps):
        for i in range(a.shape[0]):
            a[i] = b[i] + s * c[i]
    return a[0]


def _vector_instructions(asm: str) -> dict[str, int]:
    """Counts of the AVX instructions in ``asm`` (mnemonics starting with v)."""
    return dict(Counter(re.findall(r"^\s+(v[a-z0-9]+)", asm, re.M)))


def _loop_rate(loop, seconds: float, repeats: int) -> tuple[list[float], int]:
    """GFLOP/s of ``repeats`` timings of ``loop`` (_fma_chains compiled), each about
    ``seconds`` long, and the reps per timing."""
    v = np.linspace(0.5, 1.5, PEAK_LANES)
    loop(v, 1, 0.5)  # compile
    t0 = time.perf_counter()
    loop(v, 20, 0.5)
    per_rep = max((time.perf_counter() - t0) / 20, 1e-7)
    reps = max(1, int(seconds / per_rep))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        loop(v, reps, 0.5)
        dt = time.perf_counter() - t0
        rates.append(2.0 * PEAK_CHAINS * PEAK_LANES * reps / dt / 1e9)
    return rates, reps


def peak_flops(seconds: float = 0.03, repeats: int = 9, scalar: bool = False) -> dict[str, Any]:
    """This core's double-precision peak: :data:`_peak_loop` (10 independent vector FMA
    chains over 16 KiB in L1, an FMA counted as 2 flops), ``repeats`` timings of about
    ``seconds`` each.  Returns the median and best GFLOP/s, the reps per timing, the
    compiled inner loop (:func:`innermost_loops` of ``inspect_asm``: its packed
    instructions, lanes and flops per lane), whether it is what the flop count assumes --
    10 packed FMAs (or a multiple of 10, unrolled) on 256- or 512-bit registers an iteration,
    no other arithmetic
    (``vector_fma``; LLVM may not rewrite the sums, say by factoring x c_0 + x c_1) --
    and the clock the median implies at 16 flops a cycle (two 4-wide FMA pipes).
    ``scalar``: the same loop without fastmath (:data:`_scalar_loop`), the baseline the
    tests compare with."""
    loop = _scalar_loop if scalar else _peak_loop
    rates, reps = _loop_rate(loop, seconds, repeats)
    asm = loop.inspect_asm(loop.signatures[0])
    inner = max(innermost_loops(asm), key=lambda lp: sum(lp["instructions"].values()))
    vector = is_vector_fma_loop(inner)
    med = statistics.median(rates)
    return {"gflops": med, "best_gflops": max(rates), "rates": rates, "repeats": repeats, "reps": reps,
            "flops_per_timing": 2.0 * PEAK_CHAINS * PEAK_LANES * reps, "vector_fma": vector,
            "loop": {k: inner[k] for k in ("instructions", "lanes", "flops_per_lane")},
            "implied_ghz_at_16_flops_per_cycle": med / 16.0}


def is_vector_fma_loop(inner: dict[str, Any]) -> bool:
    """Whether an innermost loop (:func:`innermost_loops`) is what the peak's flop count
    assumes: packed FMAs on 4 or more lanes, :data:`PEAK_CHAINS` of them an iteration or a
    multiple (LLVM unrolls the loop twice for AVX-512 targets), and no other arithmetic."""
    fma = sum(n for k, n in inner["packed"].items() if _packed_flops(k) == 2)
    return bool(inner["lanes"] >= 4 and fma and fma % PEAK_CHAINS == 0 and inner["flops_per_lane"] == 2 * fma)


def peak_timer(seconds: float = 0.005) -> Callable[[], float]:
    """A callable that times :data:`_peak_loop` once (about ``seconds``) and returns its
    GFLOP/s: the peak timed in turn with the kernels' replays (:func:`replay_seconds`), so
    that both see the same load."""
    v = np.linspace(0.5, 1.5, PEAK_LANES)
    _, reps = _loop_rate(_peak_loop, seconds, 1)

    def once() -> float:
        t0 = time.perf_counter()
        _peak_loop(v, reps, 0.5)
        return 2.0 * PEAK_CHAINS * PEAK_LANES * reps / (time.perf_counter() - t0) / 1e9
    return once


def _cache_bytes(level: int, default: int) -> int:
    """The size of this CPU's cache of ``level`` (sysfs), or ``default``."""
    base = Path("/sys/devices/system/cpu/cpu0/cache")
    try:
        for index in base.glob("index*"):
            if int((index / "level").read_text()) == level and (index / "type").read_text().strip() != "Instruction":
                size = (index / "size").read_text().strip()
                scale = {"K": 1024, "M": 1024 ** 2, "G": 1024 ** 3}.get(size[-1], 1)
                return int(size.rstrip("KMG")) * scale
    except (OSError, ValueError):
        pass
    return default


def stream_bandwidth(n: int | None = None, repeats: int = 5, reps: int = 1) -> dict[str, Any]:
    """GB/s of STREAM's triad ``a = b + s c`` on three arrays of ``n`` doubles (default:
    each twice the last-level cache, so the data streams from memory), one core, counted as
    STREAM counts it: 24 bytes an element (the write-allocate read of ``a`` not counted).
    The median and best of ``repeats`` timings of ``reps`` passes, after one untimed pass
    (the pages' first touch)."""
    if n is None:
        n = 2 * _cache_bytes(3, 32 * 1024 ** 2) // 8
    a, b, c = np.zeros(n), np.full(n, 1.0), np.full(n, 2.0)
    _triad(a, b, c, 0.5, 1)
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _triad(a, b, c, 0.5, reps)
        rates.append(24.0 * n * reps / (time.perf_counter() - t0) / 1e9)
    return {"gbs": statistics.median(rates), "best_gbs": max(rates), "array_mib": 8 * n / 1024 ** 2,
            "repeats": repeats, "reps": reps}


def l2_bandwidth(repeats: int = 5) -> dict[str, Any]:
    """The triad on three arrays that together fill about half the L2 cache (repeated
    passes: the bandwidth of data the previous kernel left in cache)."""
    n = max(1024, _cache_bytes(2, 512 * 1024) // 2 // 24)
    return stream_bandwidth(n, repeats, reps=max(1, 50_000_000 // n))


def perf_counters() -> str:
    """Whether ``perf stat -e instructions`` counts here: 'available', or why not."""
    if shutil.which("perf") is None:
        return "perf is not installed"
    try:
        res = subprocess.run(["perf", "stat", "-x", ",", "-e", "instructions", "true"], capture_output=True,
                             text=True, timeout=20)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"perf stat failed ({exc})"
    text = res.stderr
    if "<not supported>" in text:
        pmu = Path("/sys/bus/event_source/devices/cpu").exists()
        return ("perf stat reports the instructions counter as <not supported>" +
                ("" if pmu else " (the kernel lists no cpu PMU in /sys/bus/event_source/devices)"))
    if res.returncode != 0 or "<not counted>" in text:
        return f"perf stat does not count instructions here: {text.strip().splitlines()[-1] if text.strip() else ''}"
    return "available"


# --- the work of a call, counted ------------------------------------------------------------

FACTOR_FLOPS = 38
"""One avoid factor of ``_mul_factors`` (and ``_mul_factors_steps``): dx, dy (2 subtractions),
z = (dx^2 + dy^2) inv (3 multiplies and an add, two of them fused: 4), the exp polynomial
:data:`EXP_NEG_FLOPS`, f = 1 - amp e (1 FMA: 2), the product prod *= f (1); the clip
min(z, 40) and the pruning select are not counted.  13 of its 25 arithmetic instructions
are FMAs; the compiled loop (4 lanes) holds 13 packed FMAs, 10 multiplies, 2 subtractions."""

EXP_NEG_FLOPS = 29
"""``_exp_neg``: d = z / 64 - 0.3125 (one FMA: 2), Horner's 10 steps (10 FMAs: 20), the
times e^-c (1) and the six squarings (6)."""

BOX_D2_FLOPS = 7
"""``_box_d2``: 4 subtractions, 2 multiplies, 1 add."""

VISIT_FLOPS = 6
"""One (pose, sample) of ``_visit_counts``: dx, dy, dx^2 + dy^2 (5) and the count's add."""

LOG_REACH_FLOPS = 6
"""One pose of ``_log_reach``: 2 subtractions, 2 multiplies, 2 adds."""

ROLLOUT_FLOPS = 50
"""One (step, sample) of the unicycle ``_rollout`` with its polynomial half turn: the
half angle (1 multiply), a^2 (1), the sinc series (7 multiplies, 7 adds), the cosine
series (7 multiplies, 8 adds, 1 division: ``a2 / 20922789888000`` is a real division
without fastmath), a sinc (1), the mid-step heading (4 multiplies, 2 adds/subtractions),
x and y (3 multiplies, 2 adds; step sinc once), the new heading (4 multiplies, 2): 28
multiplies, 19 adds, 2 subtractions, 1 division."""

ROLLOUT_TRIG_FLOPS = 19
"""The same step when a half turn is out of the polynomials' range: the half angle, sin
and cos (2 libm calls), sinc = sin a / a (1 division) and the 17 flops of the heading
and position updates."""

PHI_FLOPS = 6
"""``_phi_k``: (x - lo) scale (2), f = t - i (1), table[i] + f (table[i + 1] - table[i]) (3);
two table loads (gathers)."""

MASS_FLOPS = 2 * PHI_FLOPS + 1
"""``_mass_k``: two ``_phi_k`` and their difference."""

HALF_DISC_NODE_FLOPS = 25
"""One node of ``_half_disc_k``: z = (sign al - a) / s (3, one a division), -z^2 / 2 (2),
the across limits (4, two divisions), their mass (:data:`MASS_FLOPS`), the weighted
product (2) and the sum (1); 3 of them divisions, and one exp."""

CHORD_NODE_FLOPS = 6
"""One node of ``_chord_mean_k``: z = (xc - p) / s (2, one a division), -z^2 / 2 (2),
wc e (1), the sum (1); and one exp."""

SEGMENT_FLOPS = 12
"""One segment of the nearest-segment search of ``_corridor_k``: ex, ey (2), the along
coordinate (3), d2 = (ex - t vx)^2 + (ey - t vy)^2 (7); a new nearest one adds a and p (4)."""

GL_NODES = 6
"""Gauss-Legendre nodes of the corridor's quadratures (``prediction.look_rule().gl_x``)."""

FACTOR_LOOP_SAMPLES = 1024
"""Samples of the factor loop timed alone (:func:`_factor_loop_run`): 16 times a block's,
so the loop's own speed shows without the block structure around it."""


@dataclass
class Work:
    """What calls of a kernel do: ``flops`` (divisions and square roots included, one
    each), of which ``div`` and ``sqrt``; ``libm`` maths-library calls (no flops counted);
    ``bytes`` of compulsory traffic; ``units`` of the kernel's own work (avoid factors,
    poses, draws, (object, sample) pairs, named by the row)."""

    flops: float = 0.0
    div: float = 0.0
    sqrt: float = 0.0
    libm: float = 0.0
    bytes: float = 0.0
    units: float = 0.0

    def __add__(self, other: Work) -> Work:
        return Work(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))


def _box_d2(boxes: np.ndarray, mx, my) -> np.ndarray:
    """``avoid._box_d2`` over arrays: boxes (..., 4) (xmin, xmax, ymin, ymax); the same
    operations in the same order, so the same rounding."""
    dx = np.maximum(np.maximum(boxes[..., 0] - mx, 0.0), mx - boxes[..., 1])
    dy = np.maximum(np.maximum(boxes[..., 2] - my, 0.0), my - boxes[..., 3])
    return dx * dx + dy * dy


def _block_boxes(X: np.ndarray, Y: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """``avoid._block_box`` of every block of the planes X, Y (T, K): (n_blocks, 4)."""
    out = np.empty((len(blocks) - 1, 4))
    for b in range(len(blocks) - 1):
        xs, ys = X[:, blocks[b]:blocks[b + 1]], Y[:, blocks[b]:blocks[b + 1]]
        out[b] = xs.min(), xs.max(), ys.min(), ys.max()
    return out


def _flushes(objects: int, T: int, chunk: int, count: int = 0, final: bool = True) -> tuple[int, int]:
    """How often ``avoid._add_object`` (with ``_flush``) takes the log of a block's product
    when ``objects`` objects of T factors each are multiplied in, starting from ``count``
    factors; with ``final``, the flush after the last one too.  Returns (flushes, count)."""
    flushes = 0
    for _ in range(objects):
        for t0 in range(0, T, chunk):
            seg = min(T, t0 + chunk) - t0
            if count + seg > chunk:
                flushes += 1
                count = 0
            count += seg
    return flushes + (1 if final else 0), count


def _prune_z() -> float:
    from escortopt.kernels import PRUNE_Z

    return float(PRUNE_Z)


def pa_kept(X, Y, mean, var, r_obj, blocks) -> np.ndarray:
    """The (block, object) pairs (n_blocks, N) that ``avoid._pa_reward`` does not cull: the
    block's box nearer the object than the pruning bound (the kernel's test, in its order)."""
    boxes = _block_boxes(np.asarray(X, float), np.asarray(Y, float), blocks)
    bi = r_obj * r_obj + np.asarray(var, float)
    mean = np.asarray(mean, float)
    return _box_d2(boxes[:, None, :], mean[None, :, 0], mean[None, :, 1]) * (0.5 / bi)[None, :] < _prune_z()


def work_mul_factors(X, Y, t0, t1, k0, mx, my, amp, inv, prod) -> Work:
    """``avoid._mul_factors``: :data:`FACTOR_FLOPS` for each of the (t1 - t0) x n factors
    (every one computed; the pruning selects).  units: avoid factors."""
    n, steps = len(prod), t1 - t0
    return Work(flops=float(FACTOR_FLOPS * n * steps), bytes=8.0 * (2 * steps * n + 6 * n), units=float(n * steps))


def work_pa_reward(X, Y, mean, var, goal, p_obstacle, r_obj, r_goal, chunk, blocks) -> Work:
    """``avoid._pa_reward``: log P_reach (6 flops a pose, 1 a sample); per (block, object)
    the culling test (b = r^2 + var, the box distance, x 0.5 / b: 10 flops, one a
    division); per object not culled its amplitude (1 division) and n T factors
    (:data:`FACTOR_FLOPS`); per flush one log and one add a sample; the block's sum
    (1 add a sample).  units: the avoid factors evaluated (a block's n x T per object
    not culled; the per-term pruning only selects, every factor is computed)."""
    X, Y, mean, var = (np.asarray(a, float) for a in (X, Y, mean, var))
    T, K = X.shape
    N = len(mean)
    n_b = np.diff(blocks)
    m_b = pa_kept(X, Y, mean, var, r_obj, blocks).sum(1)
    flushes = np.array([_flushes(int(m), T, chunk)[0] for m in m_b])
    factors = float((m_b * n_b).sum() * T)
    logs = float((flushes * n_b).sum())
    tested = len(n_b) * N
    flops = (LOG_REACH_FLOPS * T * K + K + 10 * tested + float(m_b.sum()) + FACTOR_FLOPS * factors + logs + K)
    return Work(flops=flops, div=tested + float(m_b.sum()), libm=logs,
                bytes=8.0 * (2 * T * K + 3 * N + K + len(blocks)), units=factors)


def visit_kept(X, Y, mean, sensing_range, blocks) -> np.ndarray:
    """The (block, object) pairs (n_blocks, N) that ``avoid._visit_counts`` does not cull."""
    boxes = _block_boxes(np.asarray(X, float), np.asarray(Y, float), blocks)
    mean = np.asarray(mean, float)
    return _box_d2(boxes[:, None, :], mean[None, :, 0], mean[None, :, 1]) < sensing_range * sensing_range


def work_visit_counts(X, Y, mean, sensing_range, blocks) -> Work:
    """``avoid._visit_counts``: per (block, object) the box test (7 flops); per object not
    culled every (pose, sample) of the block (:data:`VISIT_FLOPS`).  units: (pose, sample,
    object) distance tests evaluated."""
    X, Y, mean = (np.asarray(a, float) for a in (X, Y, mean))
    n_pose, K = X.shape
    N = len(mean)
    kept = visit_kept(X, Y, mean, sensing_range, blocks)
    evaluated = float((kept.sum(1) * np.diff(blocks)).sum() * n_pose)
    return Work(flops=BOX_D2_FLOPS * (len(blocks) - 1) * N + VISIT_FLOPS * evaluated,
                bytes=8.0 * (2 * n_pose * K + 2 * N + N * K), units=evaluated)


def _pair_terms_work(pa, a: int, mean, pi, pk, info_new, model) -> tuple[Work, np.ndarray]:
    """``avoid._pair_terms`` of PA a: per pair b = r^2 + 1 / info (2 flops, one a division)
    and the box test x 0.5 / b (9, one a division); per pair not pruned its amplitude (1
    division), T factors and per product chunk one log and one add.  Also returns the mask
    of the pairs not pruned."""
    T = pa.XT.shape[2]
    r2 = model.r_obj * model.r_obj
    b = r2 + 1.0 / np.asarray(info_new, float)
    kept = _box_d2(pa.boxes[a, pk], mean[pi, 0], mean[pi, 1]) * (0.5 / b) < _prune_z()
    n_kept = float(kept.sum())
    chunks = math.ceil(T / model.chunk)
    M = len(pi)
    rows = len(np.unique(pk[kept]))  # the PA samples whose positions are gathered
    w = Work(flops=11.0 * M + n_kept + FACTOR_FLOPS * n_kept * T + n_kept * chunks,
             div=2.0 * M + n_kept, libm=n_kept * chunks,
             bytes=8.0 * (rows * 2 * T + 4 * len(np.unique(pk))), units=n_kept * T)
    return w, kept


def _pairs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``avoid._pairs_where``: (rows, cols) of the True entries, row by row."""
    rows, cols = np.nonzero(mask)
    return rows, cols


def work_own_pairs_delta(pa, mean, info_base, counts, w, terms_base, model, out) -> Work:
    """``avoid._own_pairs_delta``: the pairs the own poses see (counts > 0), their new
    information (2 flops a pair), :func:`_pair_terms_work` per PA and the change of each
    pair's term added to out (2 flops a pair and PA).  units: avoid factors evaluated."""
    counts, info_base, mean = (np.asarray(a, float) for a in (counts, info_base, mean))
    pi, pk = _pairs(counts > 0)
    M = len(pi)
    info_new = info_base[pi, pk] + w * counts[pi, pk]
    A, N, K = terms_base.shape
    total = Work(flops=2.0 * M, bytes=8.0 * (N * K + M + 2 * N + 2 * A * K + A * M))
    for a in range(A):
        part, _ = _pair_terms_work(pa, a, mean, pi, pk, info_new, model)
        total += part + Work(flops=2.0 * M)
    return total


def work_base_terms(pa, mean, info, info_base, terms_cur, model) -> Work:
    """``avoid._base_terms``: terms_cur copied; the pairs whose information the mates'
    looks change, recomputed by :func:`_pair_terms_work` per PA.  units: avoid factors."""
    info, info_base, mean = (np.asarray(a, float) for a in (info, info_base, mean))
    pi, pk = _pairs(info_base != info.reshape(-1, 1))
    A, N, K = terms_cur.shape
    total = Work(bytes=8.0 * (2 * A * N * K + N * K + 3 * N))
    for a in range(A):
        part, _ = _pair_terms_work(pa, a, mean, pi, pk, info_base[pi, pk], model)
        total += part
    return total


def work_log_avoid_terms(X, Y, mean, info, info_pairs, p_obstacle, r_obj, chunk, blocks, summed=False) -> Work:
    """``avoid._log_avoid_terms``: per (PA, block, object) the culling test (11 flops, 2
    divisions); per object not culled its per-sample coefficients (1 add, 3 divisions a
    sample, as written: 1 / info, amp and inv), n T factors, and its flushes (one log and
    add a sample: one per object, or with ``summed`` per chunk of factors).  units:
    avoid factors."""
    X, Y, mean, info, info_pairs = (np.asarray(a, float) for a in (X, Y, mean, info, info_pairs))
    A, T, K = X.shape
    N = len(mean)
    r2 = r_obj * r_obj
    n_b = np.diff(blocks)
    scale = 0.5 / (r2 + 1.0 / info)
    total = Work(bytes=8.0 * (2 * A * T * K + 3 * N + info_pairs.size + A * (1 if summed else N) * K))
    for a in range(A):
        boxes = _block_boxes(X[a], Y[a], blocks)
        kept = _box_d2(boxes[:, None, :], mean[None, :, 0], mean[None, :, 1]) * scale[None, :] < _prune_z()
        m_b = kept.sum(1)
        if summed:
            flushes = np.array([_flushes(int(m), T, chunk)[0] for m in m_b])
        else:
            flushes = m_b * _flushes(1, T, chunk)[0]
        samples = float((m_b * n_b).sum())
        logs = float((flushes * n_b).sum())
        total += Work(flops=11.0 * len(n_b) * N + 4.0 * samples + FACTOR_FLOPS * samples * T + logs,
                      div=2.0 * len(n_b) * N + 3.0 * samples, libm=logs, units=samples * T)
    return total


def _entropy_work(lp: np.ndarray) -> tuple[float, float]:
    """(flops, libm calls) of ``escort._entropy_from_log`` over the values lp."""
    lp = np.minimum(lp, 0.0)
    p = np.exp(lp)
    low = p < 0.5
    q = np.where(low, 1.0 - p, -np.expm1(lp))
    flops = low.sum() + (p > 0).sum() + (q > 0).sum() + lp.size  # 1 - p; p lp; q lq; the sum
    libm = lp.size + low.sum() + 2 * (~low).sum() - ((~low) & (q <= 0)).sum()  # exp; log1p | expm1, log
    return float(flops), float(libm)


def work_method_reward(method, lp, lp_cur) -> Work:
    """``escort._method_reward``: SE, the two binary entropies from the logs (an exp and a
    log1p, or an exp, an expm1 and a log, each) and their difference added (2 flops); SI,
    two exps (2 flops).  units: (PA, sample) values."""
    from escortopt.kernels import SE_CODE, SI_CODE

    lp, lp_cur = np.asarray(lp, float), np.asarray(lp_cur, float)
    A, K = lp.shape
    w = Work(bytes=8.0 * (2 * A * K + K), units=float(A * K))
    if method == SE_CODE:
        f1, l1 = _entropy_work(lp)
        f2, l2 = _entropy_work(lp_cur)
        return w + Work(flops=f1 + f2 + 2.0 * A * K, libm=l1 + l2)
    if method == SI_CODE:
        return w + Work(flops=2.0 * A * K, libm=2.0 * A * K)
    raise ValueError(f"no count for the escort method code {method}")


def work_method_reward_from(method, lp, cur) -> Work:
    """``escort._method_reward_from``: :func:`work_method_reward` with the current terms
    taken once per set of joint samples (``escort._current_terms``): per value the entropy
    of lp (SE) or its exp (SI) and the difference added (2 flops).  units: (PA, sample)
    values."""
    from escortopt.kernels import SE_CODE, SI_CODE

    lp = np.asarray(lp, float)
    A, K = lp.shape
    w = Work(bytes=8.0 * (2 * A * K + K), units=float(A * K))
    if method == SE_CODE:
        f1, l1 = _entropy_work(lp)
        return w + Work(flops=f1 + 2.0 * A * K, libm=l1)
    if method == SI_CODE:
        return w + Work(flops=2.0 * A * K, libm=float(A * K))
    raise ValueError(f"no count for the escort method code {method}")


def work_draw_clipped(raw, spare, out, ok, mean, std, lower, upper) -> Work:
    """``sampling._draw_clipped``: :func:`work_draw`, then :func:`work_affine_clip` of the
    draws (one compiled call).  units: draws."""
    w = work_draw(raw, spare, out, ok) + work_affine_clip(out, mean, std, lower, upper)
    return w + Work(units=-float(np.size(out)))  # (counted once, as draws)


def work_rollout(x0, Ut, v, dt, u_max, out) -> Work:
    """``rollouts._rollout``: :data:`ROLLOUT_FLOPS` a (step, sample) (one a division) when
    every half turn is in the polynomials' range, :data:`ROLLOUT_TRIG_FLOPS` and two libm
    calls otherwise; the start heading's cos and sin.  units: (step, sample) poses."""
    T, K = np.shape(Ut)
    small = 0.5 * dt * u_max <= 0.5
    n = float(T * K)
    per, div, libm = (ROLLOUT_FLOPS, 1, 0) if small else (ROLLOUT_TRIG_FLOPS, 1, 2)
    return Work(flops=per * n + 3, div=div * n, libm=libm * n + 2, bytes=8.0 * (3 * T * K + 3), units=n)


@dataclass
class _Tally:
    """What :func:`_slow_replay` counts."""

    flops: float = 0.0
    div: float = 0.0
    libm: float = 0.0
    s: int = 0


def _slow_replay(raw, spare) -> _Tally:
    """``sampling._slow`` replayed in Python on the same bits: its flops, divisions and libm
    calls, and ``s`` the spare words it uses (what the kernel returns; -1 when they run
    out, and the kernel stops there)."""
    from escortopt import sampling

    k, w, f, R = sampling._K, sampling._W, sampling._F, sampling.R
    raw = np.asarray(raw, np.uint64)
    accepted = ((raw >> np.uint64(9)) & sampling._MASK) < k[raw & np.uint64(255)]
    words = [int(x) for x in np.asarray(spare, np.uint64)]
    mask = (1 << 52) - 1
    c = _Tally()

    def uniform(bits: int) -> float:
        return ((bits >> 11) + 1) * (1.0 / 9007199254740992.0)

    def finish(bits: int) -> bool:
        """One rejected draw, as ``_slow`` finishes it; False when the spare words run out."""
        while True:
            i, r = bits & 255, (bits >> 9) & mask
            x = float(r) * float(w[i])
            c.flops += 1
            if r < int(k[i]):
                return True
            if i == 0:  # the tail: per attempt two uniforms (a multiply each), / R, yy + yy, xx^2; two logs
                while True:
                    if c.s + 2 > len(words):
                        return False
                    xx = -math.log(uniform(words[c.s])) / R
                    yy = -math.log(uniform(words[c.s + 1]))
                    c.s += 2
                    c.flops, c.div, c.libm = c.flops + 5, c.div + 1, c.libm + 2
                    if yy + yy > xx * xx:
                        break
                c.flops += 1  # R + xx
                return True
            if c.s + 2 > len(words):
                return False
            c.flops, c.libm = c.flops + 6, c.libm + 1  # the wedge: a uniform, 5 flops, an exp
            if float(f[i]) + uniform(words[c.s]) * (float(f[i - 1]) - float(f[i])) < math.exp(-0.5 * x * x):
                c.s += 1
                return True
            bits = words[c.s + 1]
            c.s += 2

    for j in np.flatnonzero(~accepted):
        if not finish(int(raw[j])):
            c.s = -1
            break
    return c


DRAW_FLOPS = 3
"""The ziggurat's rectangle pass, a draw: the 52-bit integer times the layer's width, and
the sign as a factor (1 - 2 bit, then the product); the rest is integer work."""


def work_draw(raw, spare, out, ok) -> Work:
    """``sampling._draw``: the rectangle pass (:data:`DRAW_FLOPS` a draw), then the scalar
    pass over the rejected draws (:func:`_slow_replay`: a wedge test 6 flops and an exp, a
    tail attempt 5 flops, one a division, and two logs).  units: draws."""
    n = len(raw)
    slow = _slow_replay(raw, spare)
    used = slow.s if slow.s >= 0 else len(spare)
    return Work(flops=DRAW_FLOPS * n + slow.flops, div=slow.div, libm=slow.libm, bytes=8.0 * (2 * n + used) + n,
                units=float(n))


def work_affine_clip(Z, mean, std, lower, upper) -> Work:
    """``sampling._affine_clip``: mean + std z (2 flops) and the clip, per entry, in place.
    units: entries."""
    n = float(np.size(Z))
    return Work(flops=2.0 * n, bytes=16.0 * n + 32.0 * np.size(mean), units=n)


def _segments(X: np.ndarray, Y: np.ndarray):
    """``looks._segments_k``'s lengths (T-1, K), the mask of those above 1e-12, the unit
    vectors and each pose's arclength (T, K)."""
    sx, sy = np.diff(X, axis=0), np.diff(Y, axis=0)
    length = np.hypot(sx, sy)
    moving = length > 1e-12
    ux = np.where(moving, sx / np.where(moving, length, 1.0), 1.0)
    uy = np.where(moving, sy / np.where(moving, length, 1.0), 0.0)
    arc = np.concatenate([np.zeros((1, X.shape[1])), np.cumsum(length, 0)])
    return length, moving, ux, uy, arc


def _corridor_branches(X, Y, mean, std, R, rule):
    """The branches ``looks._escort_looks_k`` takes, replayed with numpy on the same poses
    (the same operations in the same order where a decision depends on them; the masses
    and half discs from :mod:`escortopt.prediction`, the numpy twin of the same formulas).
    Yields, per object: the samples whose box is within the cut (``ks``), the new nearest
    segments the scan finds over them (``improvements``), the pairs at an interior vertex
    (``vertex``), the mask over ks of the samples within the cut of the path (``near``),
    and masks over ks[near]: the start and end tests passed (``near0``, ``near1``), the half
    discs taken (``cap0``, ``cap1``), a positive spacing (``spaced``) and the pairs seen
    (``seen``: P_geom > 0)."""
    from escortopt import prediction

    T = X.shape[0]
    if T < 2:
        raise ValueError("the corridor count needs at least 2 poses")
    length, _, ux, uy, arc = _segments(X, Y)
    box = np.stack([X.min(0), X.max(0), Y.min(0), Y.max(0)], 1)  # (K, 4)
    for i in range(len(mean)):
        mx, my, s = mean[i, 0], mean[i, 1], std[i]
        cut = R + rule.cut_std * s
        ks = np.flatnonzero(_box_d2(box, mx, my) <= cut * cut)
        ex, ey = mx - X[:-1, ks], my - Y[:-1, ks]  # (T-1, n)
        vx, vy, ln = ux[:, ks], uy[:, ks], length[:, ks]
        al = ex * vx + ey * vy
        t = np.minimum(np.maximum(al, 0.0), ln)
        d2 = (ex - t * vx) ** 2 + (ey - t * vy) ** 2
        before = np.minimum.accumulate(np.vstack([np.full((1, len(ks)), np.inf), d2[:-1]]), 0)
        bj = np.argmin(d2, 0) if len(ks) else np.zeros(0, np.int64)  # the first nearest, as the scan keeps
        col = np.arange(len(ks))
        best, bt = d2[bj, col], t[bj, col]
        a = arc[bj, ks] + al[bj, col]
        p = ex[bj, col] * vy[bj, col] - ey[bj, col] * vx[bj, col]
        dist = np.sqrt(best)
        vertex = ((bt >= ln[bj, col]) & (bj < T - 2)) | ((bt <= 0.0) & (bj > 0))
        a = np.where(vertex, arc[bj, ks] + bt, a)
        p = np.where(vertex, dist, p)
        near = dist <= cut
        kn, a, p = ks[near], a[near], p[near]
        L = arc[T - 1, kn]
        near0 = np.hypot(mx - X[0, kn], my - Y[0, kn]) <= cut
        near1 = np.hypot(mx - X[T - 1, kn], my - Y[T - 1, kn]) <= cut
        cap0 = near0 & (a < rule.cap_std * s)
        cap1 = near1 & (a - L > -rule.cap_std * s)
        pg = prediction._mass(-a / s, (L - a) / s) * prediction._mass((-R - p) / s, (R - p) / s)
        if cap0.any():
            pg = pg + np.where(cap0, prediction._half_disc(a, p, s, R, -1.0), 0.0)
        if cap1.any():
            pg = pg + np.where(cap1, prediction._half_disc(a - L, p, s, R, 1.0), 0.0)
        yield {"ks": ks, "improvements": float((d2 < before).sum()), "vertex": float(vertex.sum()), "near": near,
               "near0": near0, "near1": near1, "cap0": cap0, "cap1": cap1, "spaced": L / (T - 1) > 0,
               "seen": np.minimum(pg, 1.0) > 0}


def work_escort_looks(X, Y, mean, std, R, p_D, rule, log_miss, detections, seen) -> Work:
    """``looks._escort_looks_k`` on the branches :func:`_corridor_branches` finds: the
    segments (3 flops and, for a segment longer than 1e-12, 2 divisions; a hypot each),
    the quadrature geometry (once: 18 flops a node, 2 divisions and 2 square roots among
    them), the cut per object (3); per (object, sample) the box test (7); for the pairs
    within the cut of the box ``_corridor_k``'s nearest-segment search
    (:data:`SEGMENT_FLOPS` a segment, 4 more per new nearest), the distance (a square
    root), the spacing (a division), the cut (2) and an interior vertex's position (1); for
    the pairs within the cut of the path the start and end tests (2 hypots, 4 flops, 1 and
    2 more for the cap tests passed to), the two masses (17 and 16 flops, 4 divisions) and
    their product, each half disc taken (6 nodes of :data:`HALF_DISC_NODE_FLOPS`, the 1 / s
    and the sum: 19 divisions, 6 exps), the chord quadrature where the spacing is positive
    (6 nodes of :data:`CHORD_NODE_FLOPS`, the 1 / s, the along product and the 1 / spacing:
    8 divisions, 6 exps), T P_geom (1); for the pairs seen (P_geom > 0) the miss probability
    (a log1p; with p_D < 1 also an expm1 and 3 flops, one a division) and the two sums
    (3).  units: (object, sample) pairs whose corridor is evaluated."""
    X, Y, mean, std = (np.asarray(a, float) for a in (X, Y, mean, std))
    T, K = X.shape
    N = len(mean)
    g = GL_NODES
    moving = float(_segments(X, Y)[1].sum())
    w = Work(flops=3.0 * (T - 1) * K + 2.0 * moving + 18.0 * g + 3.0 * N + 7.0 * N * K, div=2.0 * moving + 2.0 * g,
             sqrt=2.0 * g, libm=(T - 1) * K + (1 if p_D < 1 else 0),
             bytes=8.0 * (2 * T * K + 3 * N + 4 * N * K) + N * K)
    disc = HALF_DISC_NODE_FLOPS * g + 1 + 1  # the nodes, the 1 / s, the sum into P_geom
    chord = CHORD_NODE_FLOPS * g + 1 + 2  # the nodes, the 1 / s, along x chord / spacing
    for branch in _corridor_branches(X, Y, mean, std, R, rule):
        n = float(len(branch["ks"]))
        w.flops += SEGMENT_FLOPS * (T - 1) * n + 4.0 * branch["improvements"] + 4.0 * n + branch["vertex"]
        w.div += n
        w.sqrt += n
        w.units += n
        m = float(branch["near"].sum())
        caps = float(branch["cap0"].sum() + branch["cap1"].sum())
        spaced, looked = float(branch["spaced"].sum()), float(branch["seen"].sum())
        masses = (4 + MASS_FLOPS) + (3 + MASS_FLOPS) + 1  # across, along (their limits and divisions), product
        w.flops += (4.0 * m + float(branch["near0"].sum()) + 2.0 * float(branch["near1"].sum()) + masses * m
                    + caps * disc + spaced * chord + m + 3.0 * looked + (3.0 * looked if p_D < 1 else 0.0))
        w.div += 4.0 * m + caps * (3 * g + 1) + spaced * (g + 2) + (looked if p_D < 1 else 0.0)
        w.libm += 2.0 * m + caps * g + spaced * g + looked * (2 if p_D < 1 else 1)
    return w


def seen_pairs(X, Y, mean, std, R, rule) -> np.ndarray:
    """The (object, sample) pairs (N, K) :func:`_corridor_branches` finds seen (P_geom > 0
    within the cut): the replica's decisions, which the tests hold to the kernel's own
    ``seen``."""
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    out = np.zeros((len(mean), X.shape[1]), dtype=bool)
    for i, branch in enumerate(_corridor_branches(X, Y, np.asarray(mean, float), np.asarray(std, float), R, rule)):
        out[i, branch["ks"][branch["near"]][branch["seen"]]] = True
    return out


# --- recording a step's calls and replaying them -----------------------------------------

@dataclass(frozen=True)
class Kernel:
    """A hot kernel of the step: ``row`` its name in the table, ``label`` what it is,
    ``module`` and ``attr`` its compiled entry point, ``caller`` (the name of the Python
    function that calls it, to tell apart two uses of one kernel; None: any), ``work``
    its counter (the kernel's arguments -> :class:`Work`), ``mutates`` the indices of the
    arguments it writes (copied at recording, so a replay starts from the same values),
    ``units`` what :attr:`Work.units` counts, ``setting`` which step records it
    ('step', 'detection' or 'throughput')."""

    row: str
    label: str
    module: str
    attr: str
    caller: str | None
    work: Callable[..., Work]
    mutates: tuple[int, ...]
    units: str
    setting: str = "step"


KERNELS = (
    Kernel("pa_reward", "PA reward, closed form (avoid._pa_reward)", "escortopt.kernels.avoid", "_pa_reward", None,
           work_pa_reward, (), "avoid factors"),
    Kernel("escort_visit_counts", "escort reward per iteration: own visit counts (avoid._visit_counts)",
           "escortopt.kernels.avoid", "_visit_counts", "__call__", work_visit_counts, (), "distance tests"),
    Kernel("escort_pairs_delta", "escort reward per iteration: the pairs its poses see (avoid._own_pairs_delta)",
           "escortopt.kernels.avoid", "_own_pairs_delta", None, work_own_pairs_delta, (7,), "avoid factors"),
    Kernel("escort_se_reduction", "escort reward per iteration: SE from the logs (escort._method_reward_from)",
           "escortopt.kernels.escort", "_method_reward_from", None, work_method_reward_from, (), "values"),
    Kernel("round_log_avoid_terms", "per round: PA samples' terms (avoid._log_avoid_terms)", "escortopt.kernels.avoid",
           "_log_avoid_terms", None, work_log_avoid_terms, (), "avoid factors"),
    Kernel("round_base_terms", "per round: terms under the mates' looks (avoid._base_terms)",
           "escortopt.kernels.avoid", "_base_terms", None, work_base_terms, (), "avoid factors"),
    Kernel("round_mates_visit_counts", "per round: the mates' visit counts (avoid._visit_counts)",
           "escortopt.kernels.avoid", "_visit_counts", "visit_counts_t", work_visit_counts, (), "distance tests"),
    Kernel("rollout", "rollouts, unicycle (rollouts._rollout)", "escortopt.kernels.rollouts", "_rollout", None,
           work_rollout, (5,), "poses"),
    Kernel("sampling", "sampling: ziggurat normals, mean + std z, clipped (sampling._draw_clipped)",
           "escortopt.sampling", "_draw_clipped", None, work_draw_clipped, (2, 3), "draws"),
    Kernel("detection_looks", "detection-aware step: corridor terms (looks._escort_looks_k)",
           "escortopt.kernels.looks", "_escort_looks_k", None, work_escort_looks, (7, 8, 9), "pairs", "detection"),
    Kernel("pa_reward_throughput", "PA reward at the throughput row's K = 1000 (avoid._pa_reward)",
           "escortopt.kernels.avoid", "_pa_reward", None, work_pa_reward, (), "avoid factors", "throughput"),
    Kernel("factor_loop", f"the avoid-factor loop alone (avoid._mul_factors: {FACTOR_LOOP_SAMPLES} samples x 20 "
           "steps, one object)", "escortopt.kernels.avoid", "_mul_factors", None, work_mul_factors, (9,),
           "avoid factors", "synthetic"),
)
"""The rows of the roofline: the compiled kernels behind the bench's step breakdown."""


def _copied(args: tuple, mutates: tuple[int, ...]) -> tuple:
    """args with the written ones copied (the others by reference: the callers hand the
    kernels fresh arrays and do not change them afterwards)."""
    return tuple(copy.deepcopy(a) if j in mutates else a for j, a in enumerate(args))


def record_calls(run: Callable[[], object], kernels) -> dict[str, list[tuple]]:
    """The arguments of every call of each kernel (by row) while ``run()`` runs: its
    Python-level entry point is wrapped for the run, then restored.  A kernel with a
    ``caller`` records only the calls from a function of that name."""
    calls: dict[str, list[tuple]] = {k.row: [] for k in kernels}
    restore: list[tuple[Any, str, Any]] = []
    by_entry: dict[tuple[str, str], list[Kernel]] = {}
    for k in kernels:
        by_entry.setdefault((k.module, k.attr), []).append(k)
    try:
        for (module, attr), ks in by_entry.items():
            owner = importlib.import_module(module)
            original = getattr(owner, attr)

            def wrapped(*args, _f=original, _ks=ks):
                caller = sys._getframe(1).f_code.co_name
                for k in _ks:
                    if k.caller is None or k.caller == caller:
                        calls[k.row].append(_copied(args, k.mutates))
                return _f(*args)
            restore.append((owner, attr, original))
            setattr(owner, attr, wrapped)
        run()
    finally:
        for owner, attr, original in restore:
            setattr(owner, attr, original)
    return calls


def replay_seconds(kernels, calls: dict[str, list[tuple]], repeats: int,
                   between: dict[str, Callable[[], float]] | None = None
                   ) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """The median wall time of each recorded call, replayed ``repeats`` times in turn (every
    call of every kernel, then again, ...), by row: a list per row, one per call; and, by
    name, what each of ``between`` returned before each pass (the peak and the step timed
    in turn with them: :func:`peak_timer`, :func:`_stopwatch`)."""
    entries = {k.row: getattr(importlib.import_module(k.module), k.attr) for k in kernels}
    times: dict[str, list[list[float]]] = {k.row: [[] for _ in calls[k.row]] for k in kernels}
    alongside: dict[str, list[float]] = {name: [] for name in between or {}}
    for rep in range(repeats + 1):  # the first pass warms up
        for name, fn in (between or {}).items():
            value = fn()
            if rep:
                alongside[name].append(value)
        for k in kernels:
            fn = entries[k.row]
            for j, args in enumerate(calls[k.row]):
                fresh = _copied(args, k.mutates)
                t0 = time.perf_counter()
                fn(*fresh)
                dt = time.perf_counter() - t0
                if rep:
                    times[k.row][j].append(dt)
    return {row: [statistics.median(t) for t in ts] for row, ts in times.items()}, alongside


def _factor_loop_run() -> Callable[[], object]:
    """One call of the factor loop on long rows (:data:`FACTOR_LOOP_SAMPLES` samples x 20
    steps, positions within 40 m of one object, variance 4: a few of the factors pruned),
    for :func:`record_calls`."""
    from escortopt.kernels import avoid

    rng = np.random.default_rng(0)
    n, T = FACTOR_LOOP_SAMPLES, 20
    X, Y = rng.uniform(-40, 40, (T, n)), rng.uniform(-40, 40, (T, n))
    b = 9.0 + 4.0
    mx, my, amp, inv = np.zeros(n), np.zeros(n), np.full(n, 0.95 * 9.0 / b), np.full(n, 0.5 / b)
    return lambda: avoid._mul_factors(X, Y, 0, T, 0, mx, my, amp, inv, np.ones(n))


def _settings(repeats_warm: int = 2) -> dict[str, Callable[[], Callable[[], object]]]:
    """Each setting's run, as a factory: after ``repeats_warm`` untimed runs (compilation,
    warm starts), the callable that :func:`record_calls` watches."""
    from escortopt.studies.bench import bench_context, step_planner, with_prediction

    def warmed(fn):
        for _ in range(repeats_warm):
            fn()
        return fn

    def step():
        return warmed(step_planner(bench_context()))

    def detection():
        return warmed(step_planner(with_prediction(bench_context(), "detection")))

    def throughput():
        ctx = bench_context(escorts=1, samples=1000)
        score = ctx.objective(0).condition({})
        U = np.random.default_rng(0).normal(0, 0.3, (1000, ctx.config.planner.horizon, 1))
        return warmed(lambda: score(U))
    return {"step": step, "detection": detection, "throughput": throughput,
            "synthetic": lambda: warmed(_factor_loop_run())}


def roofline_rows(repeats: int = 7, bandwidth: dict | None = None, l2_bandwidth: dict | None = None,
                  kernels=KERNELS) -> dict[str, Any]:
    """The roofline table: for each of ``kernels`` (default :data:`KERNELS`) its calls in one
    run of its setting, their counted work (per call: flops, divisions, square roots, libm
    calls, bytes, units), their replayed time (the sum of the calls' medians over
    ``repeats`` passes), the achieved GFLOP/s and GB/s and the fraction of the peak.

    Given the memory ``bandwidth`` (:func:`stream_bandwidth`), and ``l2_bandwidth``
    (:func:`l2_bandwidth`) for the calls whose bytes fit in the L2 cache (the data a call
    reads was just written by the kernel before it), the roofline bound ``min(peak,
    bandwidth x flops / byte)`` and the fraction of it.  A last row sums the kernels of the
    step; its bound is their flops over the sum of their bound times.

    The peak is the median of :func:`peak_timer`'s timings, one before each replay pass,
    and the bench step itself is timed once a pass too (``peak_in_turn``,
    ``step_ms_in_turn``: on a shared machine all then see the same load).  Returns
    {"rows": [...], "peak_in_turn": {...}, "step_ms_in_turn": {...}}."""
    from escortopt.studies.bench import quartiles

    factories = _settings()
    calls: dict[str, list[tuple]] = {}
    step_fn: Callable[[], object] | None = None
    for setting in dict.fromkeys(k.setting for k in kernels):
        chosen = [k for k in kernels if k.setting == setting]
        fn = factories[setting]()
        calls.update(record_calls(fn, chosen))
        if setting == "step":
            step_fn = fn
    between = {"peak": peak_timer()}
    if step_fn is not None:
        between["step"] = _stopwatch(step_fn)
    seconds, alongside = replay_seconds(kernels, calls, repeats, between)
    spread: dict[str, dict[str, Any]] = {}
    for name, values in alongside.items():
        values = [1e3 * v for v in values] if name == "step" else values
        q1, q3 = quartiles(values)
        spread[name] = {"median": statistics.median(values), "q1": q1, "q3": q3, "values": values}
    peak_gflops = float(spread["peak"]["median"])
    l2_bytes = _cache_bytes(2, 512 * 1024)
    rows = []
    step_total, step_seconds, step_bound = Work(), 0.0, 0.0
    for k in kernels:
        work = Work()
        for args in calls[k.row]:
            work += k.work(*args)
        n = len(calls[k.row])
        level, bw = (("L2", l2_bandwidth) if l2_bandwidth is not None and n and work.bytes / n <= l2_bytes
                     else ("mem", bandwidth))
        row = _row(k.row, k.label, k.units, k.setting, n, work, sum(seconds[k.row]), peak_gflops, bw, level)
        rows.append(row)
        if k.setting == "step":
            step_total += work
            step_seconds += sum(seconds[k.row])
            step_bound += row.get("bound_seconds", float("nan"))
    total = _row("step_kernels", "the step's kernels above, together (per step)", "-", "step", None, step_total,
                 step_seconds, peak_gflops, None, "each its own")
    if bandwidth is not None:
        total.update(bound_seconds=step_bound, bound_gflops=step_total.flops / step_bound / 1e9,
                     fraction_of_bound=step_bound / step_seconds)
    rows.append(total)
    out: dict[str, Any] = {"rows": rows, "peak_in_turn": {**spread["peak"], "gflops": peak_gflops}}
    if "step" in spread:
        out["step_ms_in_turn"] = spread["step"]
    return out


def _stopwatch(fn: Callable[[], object]) -> Callable[[], float]:
    """A callable that runs ``fn`` once and returns its wall time (s)."""
    def once() -> float:
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0
    return once


def _row(row, label, units, setting, n_calls, work: Work, seconds: float, peak_gflops: float, bandwidth,
         level: str) -> dict[str, Any]:
    """A table row from the work and time of a kernel's ``n_calls`` calls (None: a total,
    given per step); ``bandwidth`` the one its bound uses (``level``: 'L2' or 'mem')."""
    per = 1.0 / n_calls if n_calls else 1.0
    out: dict[str, Any] = {"kernel": row, "label": label, "setting": setting, "calls": n_calls,
                           "units_name": units, "ms_per_run": 1e3 * seconds,
                           **{f"{name}_per_call": value * per for name, value in asdict(work).items()},
                           "us_per_call": 1e6 * seconds * per, "bandwidth_level": level}
    out["gflops"] = work.flops / seconds / 1e9 if seconds > 0 else float("nan")
    out["gbs"] = work.bytes / seconds / 1e9 if seconds > 0 else float("nan")
    out["flops_per_byte"] = work.flops / work.bytes if work.bytes else float("inf")
    out["ns_per_unit"] = 1e9 * seconds / work.units if work.units else float("nan")
    out["peak_gflops"] = peak_gflops
    out["fraction_of_peak"] = out["gflops"] / peak_gflops
    if bandwidth is not None:
        out["bound_seconds"] = max(work.flops / (1e9 * peak_gflops), work.bytes / (1e9 * bandwidth["gbs"]))
        out["bound_gflops"] = min(peak_gflops, bandwidth["gbs"] * out["flops_per_byte"])
        out["fraction_of_bound"] = out["gflops"] / out["bound_gflops"]
    return out


# --- the compiled loops, counted ------------------------------------------------------------

LOOP_CODE = r'''
import json, re
import numpy as np
from numba import typeof
from escortopt import sampling
from escortopt.kernels import avoid, rollouts
from escortopt.kernels.avoid import _blocks, _chunk
rng = np.random.default_rng(0)
K, T, N = 128, 6, 3
X, Y = rng.uniform(0, 10, (T, K)), rng.uniform(0, 10, (T, K))
mean, var = rng.uniform(0, 10, (N, 2)), np.ones(N)
calls = (("_pa_reward", avoid._pa_reward, (X, Y, mean, var, np.zeros(2), 0.95, 3.0, 25.0, _chunk(0.95), _blocks(K))),
         ("_visit_counts", avoid._visit_counts, (X, Y, mean, 17.0, _blocks(K))),
         ("_rollout", rollouts._rollout, (np.zeros(3), rng.uniform(-0.6, 0.6, (T, K)), 2.0, 1.0, 0.6,
                                          np.empty((2, T, K)))),
         ("_fast", sampling._fast, (rng.bit_generator.random_raw(K), np.empty(K), np.empty(K, np.bool_), sampling._K,
                                    sampling._W)))
out = {}
for name, f, args in calls:  # compiled for these arguments' types, not run (the target may not be this CPU)
    sig = tuple(typeof(a) for a in args)
    f.compile(sig)
    out[name] = f.inspect_asm(sig)
print(json.dumps(out))
'''
"""What :func:`compiled_loops` runs in a subprocess with an empty numba cache (numba
cannot show the assembly of code it loaded from its cache).  It compiles the kernels
without running them, so a target numba is pinned to (``NUMBA_CPU_NAME``) need not be
this CPU."""

STEPS_A_PASS = 4
"""Steps of t (the avoid factors) and poses (the visit counts) the two loops take a pass
(``avoid._mul_factors``, ``avoid._visit_counts``: four independent chains)."""
LOOP_KERNELS = {"_pa_reward": (f"{STEPS_A_PASS} avoid factors (one pass)", STEPS_A_PASS * FACTOR_FLOPS),
                "_visit_counts": (f"{STEPS_A_PASS} distance tests (one pass)", STEPS_A_PASS * VISIT_FLOPS),
                "_rollout": ("a rollout pose", ROLLOUT_FLOPS), "_fast": ("a draw's rectangle test", DRAW_FLOPS)}
"""The kernels whose hottest loop :func:`compiled_loops` counts, with what one lane (or one
unrolled copy, in a scalar loop) of it computes and the flops counted for that from the
source.  The ziggurat's rectangle pass (``sampling._fast``, the first pass of ``_draw``) is there to
show whether it is vectorised: its 64-bit integer to double conversion has no packed
instruction before AVX-512."""


def _packed_flops(mnemonic: str) -> int:
    """Flops per lane of a packed double instruction: 2 for an FMA, 1 for an add, subtract,
    multiply, divide or square root, 0 otherwise."""
    if re.match(r"vfn?m(add|sub)\w*pd$", mnemonic):
        return 2
    return 1 if re.match(r"v(add|sub|mul|div|sqrt)pd$", mnemonic) else 0


def _scalar_flops(mnemonic: str) -> int:
    """:func:`_packed_flops` for the scalar double instructions (``sd``)."""
    return _packed_flops(mnemonic[:-2] + "pd") if mnemonic.endswith("sd") else 0


def innermost_loops(asm: str) -> list[dict[str, Any]]:
    """The innermost loops of ``asm`` (a backward jump to a label, with no other such loop
    inside), each with its instruction counts, its packed and its scalar floating-point
    arithmetic, its vector width (the widest register its packed instructions use: 2, 4 or
    8 doubles; 1 without packed arithmetic), its flops per lane (packed instructions) and
    its scalar flops an iteration."""
    lines = asm.splitlines()
    labels = {m.group(1): i for i, line in enumerate(lines) if (m := re.match(r"^(\.LBB\d+_\d+):", line.strip()))}
    loops = []
    for i, line in enumerate(lines):
        m = re.match(r"\s+j[a-z]+\s+(\.LBB\d+_\d+)", line)
        if m and m.group(1) in labels and labels[m.group(1)] < i:
            loops.append((labels[m.group(1)], i))
    out = []
    for start, end in loops:
        if any(start <= s and e <= end and (s, e) != (start, end) for s, e in loops):
            continue  # another loop inside: not innermost
        body = "\n".join(lines[start:end + 1])
        counts = _vector_instructions(body)
        packed = {k: n for k, n in counts.items() if _packed_flops(k)}
        scalar = {k: n for k, n in counts.items() if _scalar_flops(k)}
        width = (8 if "%zmm" in body else 4 if "%ymm" in body else 2) if packed else 1
        out.append({"lines": end - start + 1, "instructions": counts, "packed": packed, "scalar": scalar,
                    "lanes": width, "flops_per_lane": sum(_packed_flops(k) * n for k, n in packed.items()),
                    "scalar_flops": sum(_scalar_flops(k) * n for k, n in scalar.items())})
    return out


def compiled_loops(cpu: str | None = None) -> dict[str, dict[str, Any]]:
    """Each of :data:`LOOP_KERNELS` compiled afresh (a subprocess, an empty numba cache) and
    its hottest innermost loop (the most packed flops per lane, then the most scalar flops):
    its packed and scalar instructions, lanes and flops, beside the flops counted from the
    source for what a lane computes.  ``cpu``: compiled for that LLVM CPU with its own
    features (``NUMBA_CPU_NAME``; any x86-64 CPU from an x86-64 host), else for numba's target
    here."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="escortopt-roofline-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(root)}
        if cpu is not None:
            env.update(NUMBA_CPU_NAME=cpu, NUMBA_CPU_FEATURES="")
        res = subprocess.run([sys.executable, "-c", LOOP_CODE], cwd=root, env=env, capture_output=True, text=True,
                             check=True)
    asm = json.loads(res.stdout.strip().splitlines()[-1])
    out = {}
    for name, (what, counted) in LOOP_KERNELS.items():
        loops = innermost_loops(asm[name])
        hot = max(loops, key=lambda lp: (lp["flops_per_lane"], lp["scalar_flops"]))
        out[name] = {"lane": what, "counted_flops": counted, **hot}
    return out


# --- the command ----------------------------------------------------------------------------

def _fmt(x: float) -> str:
    """A number in 3 significant figures, k / M for thousands and millions."""
    if not math.isfinite(x):
        return "-"
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}"
    return f"{x:.3g}"


COLUMNS = ("kernel", "calls", "ms/run", "flops/call", "div+sqrt/call", "libm/call", "bytes/call", "flop/B", "us/call",
           "ns/unit", "GFLOP/s", "% peak", "GB/s", "bound GFLOP/s (bandwidth)", "% bound")


def _cells(r: dict[str, Any]) -> list[str]:
    return [r["kernel"], "-" if r["calls"] is None else str(r["calls"]), f"{r['ms_per_run']:.2f}",
            _fmt(r["flops_per_call"]),
            _fmt(r["div_per_call"] + r["sqrt_per_call"]), _fmt(r["libm_per_call"]), _fmt(r["bytes_per_call"]),
            f"{r['flops_per_byte']:.3g}", f"{r['us_per_call']:.1f}", f"{r['ns_per_unit']:.3g}", f"{r['gflops']:.2f}",
            f"{100 * r.get('fraction_of_peak', float('nan')):.1f}", f"{r['gbs']:.2f}",
            f"{r.get('bound_gflops', float('nan')):.1f} ({r['bandwidth_level']})",
            f"{100 * r.get('fraction_of_bound', float('nan')):.1f}"]


def _loop_instructions(lp: dict[str, Any]) -> str:
    """A compiled loop's floating-point arithmetic, packed or (without any) scalar."""
    return ", ".join(f"{n} {k}" for k, n in sorted((lp["packed"] or lp["scalar"]).items())) or "none"


def _loop_flops(lp: dict[str, Any]) -> str:
    return (f"{lp['flops_per_lane']} a lane" if lp["lanes"] > 1
            else f"{lp['scalar_flops']} an iteration (scalar; unrolled copies)")


def _limits(results: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """The limits' lines: (what, median, best or quartiles, how)."""
    pk, sc, turn = results["peak"], results["scalar"], results["peak_in_turn"]
    bw, l2 = results["bandwidth"], results["l2_bandwidth"]
    loop = pk["loop"]
    ins = ", ".join(f"{n} {k}" for k, n in sorted(loop["instructions"].items()) if _packed_flops(k))
    return [
        ("peak, one core, timed in turn with the kernels (the table's)", f"{turn['gflops']:.1f} GFLOP/s",
         f"quartiles {turn['q1']:.1f}-{turn['q3']:.1f}", f"one timing of the peak loop before each of the "
         f"{len(turn['values'])} replay passes"),
        ("peak, one core, alone", f"{pk['gflops']:.1f} GFLOP/s", f"best {pk['best_gflops']:.1f}",
         f"{PEAK_CHAINS} sums of x c_j over {PEAK_LANES} doubles in L1, {pk['repeats']} timings; its loop: "
         f"{ins} on {loop['lanes']} lanes, {loop['flops_per_lane']} flops a lane (as counted: "
         f"{'yes' if pk['vector_fma'] else 'NO'}); {pk['implied_ghz_at_16_flops_per_cycle']:.2f} GHz at 16 flops "
         f"a cycle"),
        ("the same loop without fastmath", f"{sc['gflops']:.1f} GFLOP/s", f"best {sc['best_gflops']:.1f}",
         "IEEE order: scalar multiplies and adds"),
        ("memory bandwidth, one core", f"{bw['gbs']:.1f} GB/s", f"best {bw['best_gbs']:.1f}",
         f"STREAM triad on 3 x {bw['array_mib']:.0f} MiB, 24 bytes an element"),
        ("L2-resident bandwidth", f"{l2['gbs']:.1f} GB/s", f"best {l2['best_gbs']:.1f}",
         f"the triad on 3 x {1024 * l2['array_mib']:.0f} KiB"),
        ("hardware counters", "-", "-", results["perf"]), *_step_line(results)]


def _step_line(results: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """The bench step timed in turn with the replays, beside its kernels' time."""
    step = results.get("step_ms_in_turn")
    if not step:
        return []
    kernels = next(r for r in results["rows"] if r["kernel"] == "step_kernels")["ms_per_run"]
    return [("the bench's Dec-CEM step, timed in turn with the kernels", f"{step['median']:.1f} ms",
             f"quartiles {step['q1']:.1f}-{step['q3']:.1f}",
             f"its kernels' replays {kernels:.1f} ms ({100 * kernels / step['median']:.0f}%); "
             f"{results['machine'].get('busy_cpus_during')} of {os.cpu_count()} CPUs busy meanwhile (this process "
             f"one of them); load average {results['machine'].get('load_average_before')} before, "
             f"{results['machine'].get('load_average_after')} after")]


def markdown(results: dict[str, Any]) -> str:
    """The roofline's tables in markdown: the limits, the kernels, the compiled loops."""
    m = results["machine"]
    lines = [f"{m['processor']}; Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}.", "",
             "| limit | median | spread | how |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in _limits(results)]
    lines += ["", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in results["rows"]]
    if results.get("loops"):
        lines += ["", "| compiled loop | lanes | floating-point arithmetic an iteration | flops | counted from "
                  "the source |", "|---|---|---|---|---|"]
        for name, lp in results["loops"].items():
            lines.append(f"| {name} ({lp['lane']}) | {lp['lanes']} | {_loop_instructions(lp)} | {_loop_flops(lp)} | "
                         f"{lp['counted_flops']} |")
    return "\n".join(lines) + "\n"


def print_table(results: dict[str, Any]) -> None:
    """The tables on stdout: the limits, the kernels, the compiled loops."""
    for a, b, c, d in _limits(results):
        print(f"{a}: {b} ({c}; {d})")
    print()
    cells = [list(COLUMNS)] + [_cells(r) for r in results["rows"]]
    widths = [max(len(c[j]) for c in cells) for j in range(len(COLUMNS))]
    for line in cells:
        print("  ".join(x.rjust(w) if j else x.ljust(w) for j, (x, w) in enumerate(zip(line, widths, strict=True))))
    for name, lp in (results.get("loops") or {}).items():
        print(f"compiled loop of {name} ({lp['lane']}): {lp['lanes']} lane(s), {_loop_instructions(lp)}: "
              f"{_loop_flops(lp)} (counted from the source: {lp['counted_flops']})")


def run_roofline(repeats: int = 7, json_path: str | None = None, markdown_path: str | None = None,
                 loops: bool = True) -> dict[str, Any]:
    """The tool's run: this core's limits (:func:`peak_flops`, the scalar loop,
    :func:`stream_bandwidth`, :func:`l2_bandwidth`, :func:`perf_counters`), the kernels'
    rows (:func:`roofline_rows`, ``repeats`` replays of every call, the peak timed in turn
    with them) and, with ``loops``, the compiled loops' count (:func:`compiled_loops`);
    printed, and written as JSON and markdown when asked."""
    import numba

    results: dict[str, Any] = {"machine": {"python": platform.python_version(), "numpy": np.__version__,
                                           "numba": numba.__version__, "processor": _processor()}}
    results["peak"] = peak_flops()
    results["scalar"] = peak_flops(scalar=True)
    results["bandwidth"] = stream_bandwidth()
    results["l2_bandwidth"] = l2_bandwidth()
    results["perf"] = perf_counters()
    results["machine"]["load_average_before"] = _load()
    before = _cpu_times()
    results.update(roofline_rows(repeats, results["bandwidth"], results["l2_bandwidth"]))
    results["machine"]["busy_cpus_during"] = _busy_cpus(before, _cpu_times())
    results["machine"]["load_average_after"] = _load()
    results["loops"] = compiled_loops() if loops else None
    print_table(results)
    from escortopt.studies.bench import write_results

    write_results(results, json_path, markdown_path, markdown)
    return results


def _cpu_times() -> tuple[float, float] | None:
    """(busy, total) jiffies of all CPUs so far (/proc/stat), None where there is none."""
    try:
        values = [float(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None
    idle = values[3] + (values[4] if len(values) > 4 else 0.0)  # idle and iowait
    return sum(values) - idle, sum(values)


def _busy_cpus(before, after) -> float | None:
    """How many CPUs were busy on average between two :func:`_cpu_times` (this process's
    one included)."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round((after[0] - before[0]) / (after[1] - before[1]) * (os.cpu_count() or 1), 2)


def runs_table(paths) -> str:
    """The fraction of the peak of every row over several runs' JSON files (``python
    tools/roofline.py --json FILE``), with each run's peak, step time and busy CPUs, as a
    markdown table: ``python -c "from tools.roofline import runs_table; print(runs_table(['a.json', 'b.json']))"``
    from the repository's root."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    cols = " | ".join(f"run {i + 1}" for i in range(len(runs)))
    lines = [f"| row | {cols} |", "|---|" + "---|" * len(runs),
             "| peak, timed in turn (GFLOP/s) | "
             + " | ".join(f"{r['peak_in_turn']['gflops']:.1f}" for r in runs) + " |",
             "| the bench step, timed in turn (ms) | "
             + " | ".join(f"{r['step_ms_in_turn']['median']:.1f}" for r in runs) + " |",
             f"| CPUs busy during the replays (of {os.cpu_count()}) | "
             + " | ".join(f"{r['machine'].get('busy_cpus_during')}" for r in runs) + " |"]
    for j, row in enumerate(runs[0]["rows"]):
        lines.append(f"| {row['kernel']}, % of the peak | "
                     + " | ".join(f"{100 * r['rows'][j]['fraction_of_peak']:.1f}" for r in runs) + " |")
    return "\n".join(lines) + "\n"


def _load() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the system does not tell)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _processor() -> str:
    """The CPU's model name (/proc/cpuinfo) and its AVX-512 / AVX2 / FMA flags."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    name = re.search(r"^model name\s*:\s*(.+)$", info, re.M)
    flag_line = re.search(r"^flags\s*:\s*(.+)$", info, re.M)
    flags = set(flag_line.group(1).split()) if flag_line else set()
    simd = [f for f in ("avx512f", "avx2", "fma") if f in flags]
    mhz = re.search(r"^cpu MHz\s*:\s*([0-9.]+)", info, re.M)
    clock = f"; {float(mhz.group(1)):.0f} MHz in /proc/cpuinfo" if mhz else ""
    return f"{name.group(1).strip() if name else platform.machine()} ({', '.join(simd) or 'no AVX2'}{clock})"


def main(argv: list[str] | None = None) -> int:
    """``python tools/roofline.py [--repeats R] [--json FILE] [--markdown FILE]``; a bad
    output file is one line ``error: ...`` and exit status 2."""
    import argparse

    from escortopt.params import ConfigError
    from escortopt.studies.files import check_output_file

    parser = argparse.ArgumentParser(description="each hot kernel of the bench's Dec-CEM step: its flops and bytes "
                                                 "per call, its rate and its fraction of this core's measured peak")
    parser.add_argument("--repeats", type=int, default=15, help="replays of every recorded call (default: 15)")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    parser.add_argument("--markdown", default=None, help="also write them as markdown tables")
    args = parser.parse_args(argv)
    try:
        if args.repeats < 1:
            raise ConfigError(f"--repeats must be an integer >= 1, got {args.repeats}")
        for path in (args.json, args.markdown):
            if path is not None:
                check_output_file(path)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    run_roofline(repeats=args.repeats, json_path=args.json, markdown_path=args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())

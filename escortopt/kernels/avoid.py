"""Compiled avoid terms and visit counts: everything that multiplies avoid factors over
(sample, object) pairs -- the PA's reward (closed form, isotropic and full covariance;
the exact estimator), the per-object terms the escort rewards start from, the pairs an
escort's plan changes -- and the in-range counts, which share the block culling.  The
tricks (the vectorisable exp, products not sums of logs, the pruning bound, the culling)
are described in :mod:`escortopt.kernels`.

Self-contained: its compiled functions call only compiled functions of this file (numba's
cache checks a function against its own file only); the escort rewards
(:mod:`escortopt.kernels.escort`) compose them from Python."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .layout import _planes

PRUNE_Z = 40.0
"""Avoid terms whose exponent is below -PRUNE_Z are skipped (each < 4.3e-18)."""


EXP_REL_ERROR = 5e-14
"""Bound on the relative error of :func:`_exp_neg` on [0, PRUNE_Z]."""


BLOCK = 64
"""Samples per block: the unit of the far-object culling."""


_SIMD = {"reassoc", "contract"}
"""Fast-math flags that let LLVM vectorise the product and sum reductions (reordering
them; NaN and infinity keep their meaning)."""


def _exp_coefficients(degree: int = 10, half: float = 0.3125) -> tuple[float, ...]:
    """Monomial coefficients of the degree-``degree`` Chebyshev truncation of exp(-d) on
    [-half, half] (its Chebyshev coefficients are (-1)^n 2 I_n(half), I_n the modified
    Bessel function): relative error 2.2e-16 for degree 10, about 2^10 below the Taylor
    polynomial of the same degree."""
    def bessel_i(n, x):
        return sum((x / 2) ** (2 * m + n) / (math.factorial(m) * math.factorial(m + n)) for m in range(30))
    cheb = [(1.0 if n == 0 else 2.0) * (-1) ** n * bessel_i(n, half) for n in range(degree + 1)]
    mono = np.polynomial.chebyshev.cheb2poly(cheb) / half ** np.arange(degree + 1)
    return tuple(float(c) for c in mono)


_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10 = _exp_coefficients()
_EXP_CENTRE = math.exp(-0.3125)


@njit(fastmath=_SIMD, cache=True)
def _exp_neg(z):
    """exp(-z) for 0 <= z <= PRUNE_Z, to EXP_REL_ERROR, with multiplies and adds only:
    (e^{-c} e^{-(w - c)})^64 with w = z / 64 and c = 0.3125, the inner exponential a
    degree-10 polynomial in d = w - c (|d| <= 0.3125)."""
    d = z * (1.0 / 64.0) - 0.3125
    p = _C10
    p = p * d + _C9
    p = p * d + _C8
    p = p * d + _C7
    p = p * d + _C6
    p = p * d + _C5
    p = p * d + _C4
    p = p * d + _C3
    p = p * d + _C2
    p = p * d + _C1
    p = p * d + _C0
    p *= _EXP_CENTRE
    p *= p
    p *= p
    p *= p
    p *= p
    p *= p
    return p * p


def _chunk(p_obstacle: float) -> int:
    """Factors per product: every factor is at least 1 - P_O, so a product of this many
    is at least 1e-300 (no underflow) before its logarithm is taken."""
    if p_obstacle <= 1e-100:
        return 1 << 30
    return int(min(max(1.0, math.log(1e-300) / math.log1p(-p_obstacle)), 1 << 30))


_BLOCKS: dict[int, np.ndarray] = {}


def _blocks(K: int) -> np.ndarray:
    """Start indices of the sample blocks, with K appended (one array per K, made once:
    the kernels only read it)."""
    blocks = _BLOCKS.get(K)
    if blocks is None:
        blocks = _BLOCKS[K] = np.append(np.arange(0, K, BLOCK), K).astype(np.int64)
    return blocks


# --- bounding boxes ------------------------------------------------------------------------

@njit(cache=True)
def _block_box(X, Y, k0, k1):
    """Bounding box (xmin, xmax, ymin, ymax) of samples k0..k1-1 of planes X, Y (T, K)."""
    x0 = x1 = X[0, k0]
    y0 = y1 = Y[0, k0]
    for t in range(X.shape[0]):
        for k in range(k0, k1):
            x0, x1 = min(x0, X[t, k]), max(x1, X[t, k])
            y0, y1 = min(y0, Y[t, k]), max(y1, Y[t, k])
    return x0, x1, y0, y1


@njit(cache=True)
def _box_d2(box, mx, my):
    """Squared distance from (mx, my) to the box: a lower bound on every position's."""
    dx = max(box[0] - mx, 0.0, mx - box[1])
    dy = max(box[2] - my, 0.0, my - box[3])
    return dx * dx + dy * dy


@njit(cache=True)
def _sample_boxes(X, Y):
    """Bounding box (A, K, 4) of every sample of the planes X, Y (A, T, K)."""
    A, T, K = X.shape
    out = np.empty((A, K, 4))
    for a in range(A):
        for k in range(K):
            out[a, k, 0] = out[a, k, 1] = X[a, 0, k]
            out[a, k, 2] = out[a, k, 3] = Y[a, 0, k]
            for t in range(1, T):
                out[a, k, 0], out[a, k, 1] = min(out[a, k, 0], X[a, t, k]), max(out[a, k, 1], X[a, t, k])
                out[a, k, 2], out[a, k, 3] = min(out[a, k, 2], Y[a, t, k]), max(out[a, k, 3], Y[a, t, k])
    return out


# --- the vectorised inner loops ------------------------------------------------------------

@njit(fastmath=_SIMD, cache=True, inline="always")
def _factor(x, y, mx, my, amp, inv):
    """One avoid factor 1 - amp exp(-d^2 inv), d the distance from (x, y) to (mx, my); 1
    past the pruning threshold."""
    dx = x - mx
    dy = y - my
    z = (dx * dx + dy * dy) * inv
    f = 1.0 - amp * _exp_neg(min(z, PRUNE_Z))
    return f if z < PRUNE_Z else 1.0


@njit(fastmath=_SIMD, cache=True)
def _mul_factors(X, Y, t0, t1, k0, mx, my, amp, inv, prod):
    """prod[j] *= prod over t in [t0, t1) of (1 - amp[j] exp(-d^2 inv[j])), d the distance
    from sample k0 + j to (mx[j], my[j]); terms past the pruning threshold left out.

    Four steps a pass: the exp's polynomial is one long chain of dependent multiply-adds,
    so a pass over the samples with one factor each is bound by its latency; four
    independent chains fill the pipelines.  The product is still taken in the order of t,
    one factor at a time, so the result is the one-step loop's bit for bit
    (``tests/test_kernels.py``)."""
    n = prod.shape[0]
    t = t0
    while t + 4 <= t1:
        x0, y0, x1, y1 = X[t, k0:k0 + n], Y[t, k0:k0 + n], X[t + 1, k0:k0 + n], Y[t + 1, k0:k0 + n]
        x2, y2, x3, y3 = X[t + 2, k0:k0 + n], Y[t + 2, k0:k0 + n], X[t + 3, k0:k0 + n], Y[t + 3, k0:k0 + n]
        for j in range(n):
            a, b, c, d = mx[j], my[j], amp[j], inv[j]
            f0 = _factor(x0[j], y0[j], a, b, c, d)
            f1 = _factor(x1[j], y1[j], a, b, c, d)
            f2 = _factor(x2[j], y2[j], a, b, c, d)
            f3 = _factor(x3[j], y3[j], a, b, c, d)
            p = prod[j] * f0
            p = p * f1
            p = p * f2
            prod[j] = p * f3
        t += 4
    while t < t1:
        xt, yt = X[t, k0:k0 + n], Y[t, k0:k0 + n]
        for j in range(n):
            prod[j] *= _factor(xt[j], yt[j], mx[j], my[j], amp[j], inv[j])
        t += 1


@njit(cache=True)
def _flush(prod, acc):
    """acc += log(prod); prod = 1 (elementwise)."""
    for j in range(prod.shape[0]):
        acc[j] += math.log(prod[j])
        prod[j] = 1.0


@njit(cache=True)
def _add_object(X, Y, k0, mx, my, amp, inv, prod, acc, count, chunk):
    """Multiply one object's factors along all T steps into prod, flushing into acc so
    that no more than chunk factors are ever multiplied; returns the new factor count."""
    T = X.shape[0]
    for t0 in range(0, T, chunk):
        t1 = min(T, t0 + chunk)
        if count + (t1 - t0) > chunk:
            _flush(prod, acc)
            count = 0
        _mul_factors(X, Y, t0, t1, k0, mx, my, amp, inv, prod)
        count += t1 - t0
    return count


# --- visit counts --------------------------------------------------------------------------

@njit(fastmath=_SIMD, cache=True, inline="always")
def _seen(x, y, mx, my, r2):
    """1.0 where (x, y) is within range of (mx, my) (squared range r2), else 0.0."""
    dx = x - mx
    dy = y - my
    return 1.0 if dx * dx + dy * dy < r2 else 0.0


@njit(fastmath=_SIMD, cache=True)
def _visit_counts(X, Y, mean, sensing_range, blocks):
    n_pose, K = X.shape
    N = mean.shape[0]
    r2 = sensing_range * sensing_range
    out = np.zeros((N, K))
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        box = _block_box(X, Y, k0, k1)
        for i in range(N):
            mx, my = mean[i, 0], mean[i, 1]
            if _box_d2(box, mx, my) >= r2:
                continue  # no pose can be in range
            row = out[i, k0:k1]
            p = 0  # four poses a pass (the counts are whole numbers: any order of adding is exact)
            while p + 4 <= n_pose:
                x0, y0, x1, y1 = X[p, k0:k1], Y[p, k0:k1], X[p + 1, k0:k1], Y[p + 1, k0:k1]
                x2, y2, x3, y3 = X[p + 2, k0:k1], Y[p + 2, k0:k1], X[p + 3, k0:k1], Y[p + 3, k0:k1]
                for j in range(k1 - k0):
                    c = _seen(x0[j], y0[j], mx, my, r2) + _seen(x1[j], y1[j], mx, my, r2)
                    c += _seen(x2[j], y2[j], mx, my, r2) + _seen(x3[j], y3[j], mx, my, r2)
                    row[j] += c
                p += 4
            while p < n_pose:
                xp, yp = X[p, k0:k1], Y[p, k0:k1]
                for j in range(k1 - k0):
                    row[j] += _seen(xp[j], yp[j], mx, my, r2)
                p += 1
    return out


def visit_counts_t(P, mean, sensing_range) -> np.ndarray:
    """In-range counts, objects first: (K, P, 2), (N, 2) -> (N, K)."""
    X, Y = _planes(P)
    return _visit_counts(X, Y, np.asarray(mean, dtype=float), float(sensing_range), _blocks(X.shape[1]))


def visit_counts(P, mean, sensing_range) -> np.ndarray:
    """In-range count per object of the poses of each row: (K, P, 2), (N, 2) -> (K, N)."""
    return visit_counts_t(P, mean, sensing_range).T


# --- closed-form avoid terms ---------------------------------------------------------------

@njit(cache=True)
def _log_reach(X, Y, goal, r_goal):
    """log P_reach (K,) of the planes X, Y (T, K): -sum_t |x_t - d|^2 / (2 r_D^2)."""
    T, K = X.shape
    out = np.zeros(K)
    for t in range(T):
        for k in range(K):
            gx, gy = X[t, k] - goal[0], Y[t, k] - goal[1]
            out[k] += gx * gx + gy * gy
    out *= -0.5 / (r_goal * r_goal)
    return out


@njit(cache=True)
def _pa_reward(X, Y, mean, var, goal, p_obstacle, r_obj, r_goal, chunk, blocks):
    N = mean.shape[0]
    r2 = r_obj * r_obj
    out = _log_reach(X, Y, goal, r_goal)
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        n = k1 - k0
        box = _block_box(X, Y, k0, k1)
        prod, acc = np.ones(n), np.zeros(n)
        mx, my, amp, inv = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        count = 0
        for i in range(N):
            bi = r2 + var[i]
            if _box_d2(box, mean[i, 0], mean[i, 1]) * (0.5 / bi) >= PRUNE_Z:
                continue
            mx[:], my[:], amp[:], inv[:] = mean[i, 0], mean[i, 1], p_obstacle * r2 / bi, 0.5 / bi
            count = _add_object(X, Y, k0, mx, my, amp, inv, prod, acc, count, chunk)
        _flush(prod, acc)
        out[k0:k1] += acc
    return out


def pa_reward(P, mean, var, goal, p_obstacle, r_obj, r_goal) -> np.ndarray:
    """log P_avoid (closed form) + log P_reach of each row of P (K, T, 2) -> (K,)."""
    X, Y = _planes(P)
    return _pa_reward(X, Y, np.asarray(mean, dtype=float), np.asarray(var, dtype=float),
                      np.asarray(goal, dtype=float), float(p_obstacle), float(r_obj), float(r_goal),
                      _chunk(p_obstacle), _blocks(X.shape[1]))


# --- closed-form avoid terms, full covariances ---------------------------------------------

CULL_MARGIN = 1e-9
"""Relative margin of the full-covariance block culling over the pruning threshold: it
covers the rounding of the quadratic form (relative error a few eps * cond(r_O^2 I + S)),
so that a culled object is one whose every term the per-term test would prune as well
(for cond(r_O^2 I + S) up to about 1e6, measured 1.3e-16 cond; note that
cond(r_O^2 I + S) <= 1 + lambda_max(S) / r_O^2)."""


@njit(fastmath=_SIMD, cache=True)
def _mul_factors_full(X, Y, t0, t1, k0, mx, my, amp, qxx, qxy, qyy, prod):
    """prod[j] *= prod over t in [t0, t1) of (1 - amp exp(-z)), z = qxx dx^2 + qxy dx dy +
    qyy dy^2 the quadratic form of sample k0 + j's offset (dx, dy) from (mx, my); terms
    with z past the pruning threshold left out."""
    n = prod.shape[0]
    for t in range(t0, t1):
        xt, yt = X[t, k0:k0 + n], Y[t, k0:k0 + n]
        for j in range(n):
            dx = xt[j] - mx
            dy = yt[j] - my
            z = (qxx * dx + qxy * dy) * dx + qyy * (dy * dy)
            f = 1.0 - amp * _exp_neg(min(max(z, 0.0), PRUNE_Z))
            prod[j] *= f if z < PRUNE_Z else 1.0


@njit(cache=True)
def _add_object_full(X, Y, k0, mx, my, amp, qxx, qxy, qyy, prod, acc, count, chunk):
    """:func:`_add_object` for one full-covariance object (its coefficients scalars)."""
    T = X.shape[0]
    for t0 in range(0, T, chunk):
        t1 = min(T, t0 + chunk)
        if count + (t1 - t0) > chunk:
            _flush(prod, acc)
            count = 0
        _mul_factors_full(X, Y, t0, t1, k0, mx, my, amp, qxx, qxy, qyy, prod)
        count += t1 - t0
    return count


@njit(cache=True)
def _pa_reward_full(X, Y, mean, coef, goal, r_goal, chunk, blocks):
    """:func:`_pa_reward` with the per-object coefficients coef (N, 5) of
    :func:`_full_coefficients` (amplitude, quadratic form, culling factor)."""
    N = mean.shape[0]
    out = _log_reach(X, Y, goal, r_goal)
    cull_z = PRUNE_Z * (1.0 + CULL_MARGIN)
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        n = k1 - k0
        box = _block_box(X, Y, k0, k1)
        prod, acc = np.ones(n), np.zeros(n)
        count = 0
        for i in range(N):
            mx, my = mean[i, 0], mean[i, 1]
            if _box_d2(box, mx, my) * coef[i, 4] >= cull_z:
                continue  # every term of the block is past the pruning threshold
            count = _add_object_full(X, Y, k0, mx, my, coef[i, 0], coef[i, 1], coef[i, 2], coef[i, 3], prod, acc,
                                     count, chunk)
        _flush(prod, acc)
        out[k0:k1] += acc
    return out


def _full_coefficients(cov, p_obstacle: float, r_obj: float) -> np.ndarray:
    """Per-object coefficients (N, 5) of the full-covariance avoid terms.

    With B = r_O^2 I + S and A = B^-1 (by the adjugate, as the numpy reference computes
    it), a term is ``log(1 - amp exp(-z))`` with ``amp = P_O r_O^2 / sqrt(det B)`` and
    ``z = e' A e / 2 = qxx dx^2 + qxy dx dy + qyy dy^2``; the last column is
    ``1 / (2 lambda_max(B))``, so that ``z >= |e|^2 / (2 lambda_max(B))`` bounds every
    term of a block from below by its bounding box.

    S must be symmetric positive semi-definite (its antisymmetric part, which only
    rounding would put there, is dropped); then ``det B >= r_O^4`` and ``amp <= P_O``,
    which the pruning bound and the product chunks rely on."""
    S = np.asarray(cov, dtype=float).reshape(-1, 2, 2)
    sxx, syy = S[:, 0, 0], S[:, 1, 1]
    sxy = 0.5 * (S[:, 0, 1] + S[:, 1, 0])
    mid = 0.5 * (sxx + syy)
    rad = np.hypot(0.5 * (sxx - syy), sxy)
    if np.any(mid - rad < -1e-12 * np.maximum(np.abs(mid), 1.0)) or not np.all(np.isfinite(S)):
        raise ValueError("covariances must be finite, symmetric and positive semi-definite")
    r2 = r_obj * r_obj
    bxx, byy = sxx + r2, syy + r2
    det = bxx * byy - sxy * sxy
    coef = np.empty((len(S), 5))
    coef[:, 0] = p_obstacle * r2 / np.sqrt(det)
    coef[:, 1] = 0.5 * (byy / det)
    coef[:, 2] = -(sxy / det)  # the two off-diagonal entries of A, halved, together
    coef[:, 3] = 0.5 * (bxx / det)
    coef[:, 4] = 0.5 / (mid + r2 + rad)
    return coef


def pa_reward_full(P, mean, cov, goal, p_obstacle, r_obj, r_goal) -> np.ndarray:
    """log P_avoid (closed form, full covariances) + log P_reach of each row of P
    (K, T, 2) -> (K,): the kernel of
    ``detection.log_avoid_closed_full(P, mean, cov, ...) + satisfaction.log_reach(P, goal, r_goal)``,
    and :func:`pa_reward` for ``cov = var I``.  mean (N, 2); cov (N, 2, 2), symmetric
    positive semi-definite.

    The tricks of :func:`pa_reward` carry over exactly: the per-term pruning tests the
    exact quadratic form, and ``amp <= P_O`` still holds (``det(r_O^2 I + S) >= r_O^4``), so
    a pruned term is below 4.3e-18 as before and every factor is at least ``1 - P_O``
    (the same ``_chunk``).  The block culling uses ``z >= |e|^2 / (2 lambda_max(r_O^2 I + S))``
    (the smallest eigenvalue of A), with the margin :data:`CULL_MARGIN`, so a culled object
    is one whose terms would all have been pruned: culling changes no result."""
    X, Y = _planes(P)
    mean = np.ascontiguousarray(np.asarray(mean, dtype=float).reshape(-1, 2))
    coef = _full_coefficients(cov, float(p_obstacle), float(r_obj))
    if len(coef) != len(mean):
        raise ValueError(f"{len(mean)} means but {len(coef)} covariances")
    return _pa_reward_full(X, Y, mean, coef, np.asarray(goal, dtype=float), float(r_goal), _chunk(p_obstacle),
                           _blocks(X.shape[1]))


@njit(cache=True)
def _log_avoid_terms(X, Y, mean, info, info_pairs, p_obstacle, r_obj, chunk, blocks, summed=False):
    """Per-object closed-form log avoid (A, N, K) of the trajectories X, Y (A, T, K) under
    the information info_pairs (N, K) -- or (N, 1), the same for every sample -- which is
    nowhere below info (N,).  With ``summed``, their sum over the objects instead, as
    (A, 1, K), without the (A, N, K) array (for the many objects out of an escort's reach)."""
    A, _T, K = X.shape
    N = mean.shape[0]
    wide = info_pairs.shape[1] > 1
    r2 = r_obj * r_obj
    out = np.zeros((A, 1 if summed else N, K))
    for a in range(A):
        Xa, Ya = X[a], Y[a]
        for b in range(blocks.shape[0] - 1):
            k0, k1 = blocks[b], blocks[b + 1]
            n = k1 - k0
            box = _block_box(Xa, Ya, k0, k1)
            prod = np.ones(n)
            mx, my, amp, inv = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
            count = 0
            for i in range(N):
                # no pair's variance exceeds 1/info[i], so an object culled at that
                # variance is culled for every pair
                if _box_d2(box, mean[i, 0], mean[i, 1]) * (0.5 / (r2 + 1.0 / info[i])) >= PRUNE_Z:
                    continue
                for j in range(n):
                    bj = r2 + 1.0 / (info_pairs[i, k0 + j] if wide else info_pairs[i, 0])
                    amp[j], inv[j] = p_obstacle * r2 / bj, 0.5 / bj
                mx[:], my[:] = mean[i, 0], mean[i, 1]
                if summed:
                    count = _add_object(Xa, Ya, k0, mx, my, amp, inv, prod, out[a, 0, k0:k1], count, chunk)
                else:
                    _add_object(Xa, Ya, k0, mx, my, amp, inv, prod, out[a, i, k0:k1], 0, chunk)
                    _flush(prod, out[a, i, k0:k1])
            if summed:
                _flush(prod, out[a, 0, k0:k1])
    return out


@njit(fastmath=_SIMD, cache=True)
def _mul_factors_two(X, Y, t0, t1, k0, mx, my, amp, inv, prod, prod_two):
    """:func:`_mul_factors` into two products at once (the same factors multiplied into
    prod and prod_two, each in the order of t)."""
    n = prod.shape[0]
    t = t0
    while t + 4 <= t1:
        x0, y0, x1, y1 = X[t, k0:k0 + n], Y[t, k0:k0 + n], X[t + 1, k0:k0 + n], Y[t + 1, k0:k0 + n]
        x2, y2, x3, y3 = X[t + 2, k0:k0 + n], Y[t + 2, k0:k0 + n], X[t + 3, k0:k0 + n], Y[t + 3, k0:k0 + n]
        for j in range(n):
            a, b, c, d = mx[j], my[j], amp[j], inv[j]
            f0 = _factor(x0[j], y0[j], a, b, c, d)
            f1 = _factor(x1[j], y1[j], a, b, c, d)
            f2 = _factor(x2[j], y2[j], a, b, c, d)
            f3 = _factor(x3[j], y3[j], a, b, c, d)
            p = prod[j] * f0
            p = p * f1
            p = p * f2
            prod[j] = p * f3
            q = prod_two[j] * f0
            q = q * f1
            q = q * f2
            prod_two[j] = q * f3
        t += 4
    while t < t1:
        xt, yt = X[t, k0:k0 + n], Y[t, k0:k0 + n]
        for j in range(n):
            f = _factor(xt[j], yt[j], mx[j], my[j], amp[j], inv[j])
            prod[j] *= f
            prod_two[j] *= f
        t += 1


@njit(cache=True)
def _log_avoid_summed_two(X, Y, mean, info, info_two, p_obstacle, r_obj, chunk, blocks):
    """Two sums over the objects of the closed-form log avoid of X, Y (A, T, K) at once,
    (A, K) each: under info (N,) and under info_two (N, K), nowhere below info -- bit for
    bit ``_log_avoid_terms(X, Y, mean, info, info[:, None], ..., True)`` and
    ``_log_avoid_terms(X, Y, mean, info, info_two, ..., True)``.  The two cull the same
    objects (by info) and so flush their products at the same factors; where an object's
    information is the same in both for every sample of a block (the escorts' far objects,
    which the mates mostly do not see either), its factors are computed once and multiplied
    into both products."""
    A, _T, K = X.shape
    N = mean.shape[0]
    r2 = r_obj * r_obj
    out, out_two = np.zeros((A, K)), np.zeros((A, K))
    for a in range(A):
        Xa, Ya = X[a], Y[a]
        for b in range(blocks.shape[0] - 1):
            k0, k1 = blocks[b], blocks[b + 1]
            n = k1 - k0
            box = _block_box(Xa, Ya, k0, k1)
            prod, prod_two = np.ones(n), np.ones(n)
            mx, my, amp, inv = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
            amp_two, inv_two = np.empty(n), np.empty(n)
            count = 0
            for i in range(N):
                if _box_d2(box, mean[i, 0], mean[i, 1]) * (0.5 / (r2 + 1.0 / info[i])) >= PRUNE_Z:
                    continue
                same = True
                for j in range(n):
                    bj = r2 + 1.0 / info[i]
                    amp[j], inv[j] = p_obstacle * r2 / bj, 0.5 / bj
                    bj = r2 + 1.0 / info_two[i, k0 + j]
                    amp_two[j], inv_two[j] = p_obstacle * r2 / bj, 0.5 / bj
                    same = same and info_two[i, k0 + j] == info[i]
                mx[:], my[:] = mean[i, 0], mean[i, 1]
                T = Xa.shape[0]
                for t0 in range(0, T, chunk):  # _add_object's chunks, for both products
                    t1 = min(T, t0 + chunk)
                    if count + (t1 - t0) > chunk:
                        _flush(prod, out[a, k0:k1])
                        _flush(prod_two, out_two[a, k0:k1])
                        count = 0
                    if same:
                        _mul_factors_two(Xa, Ya, t0, t1, k0, mx, my, amp, inv, prod, prod_two)
                    else:
                        _mul_factors(Xa, Ya, t0, t1, k0, mx, my, amp, inv, prod)
                        _mul_factors(Xa, Ya, t0, t1, k0, mx, my, amp_two, inv_two, prod_two)
                    count += t1 - t0
            _flush(prod, out[a, k0:k1])
            _flush(prod_two, out_two[a, k0:k1])
    return out, out_two


def log_avoid_terms(P, mean, var, p_obstacle, r_obj) -> np.ndarray:
    """Per-object closed-form log avoid summed over time: (K, A, T, 2) -> (K, A, N), a
    view of an (A, N, K) buffer."""
    X, Y = _planes(P)
    info = 1.0 / np.asarray(var, dtype=float)
    out = _log_avoid_terms(X, Y, np.asarray(mean, dtype=float), info, info[:, None], float(p_obstacle), float(r_obj),
                           _chunk(p_obstacle), _blocks(X.shape[2]))
    return out.transpose(2, 0, 1)


# --- exact (Gauss-Hermite) avoid terms -----------------------------------------------------

@njit(cache=True)
def _exact_object(X, Y, k0, box, mx, my, s, Z, logw, p_obstacle, inv, chunk, vals, out):
    """out[j] = log E_o[prod_t P_avoid(x_t, o)] for sample k0 + j, o ~ N((mx, my), s[j]^2 I),
    by the quadrature (Z, logw); vals (J, n) is scratch."""
    J, n = Z.shape[0], out.shape[0]
    prod = np.ones(n)
    nx, ny, amp, invs = np.empty(n), np.empty(n), np.full(n, p_obstacle), np.full(n, inv)
    smin, smax = s.min(), s.max()
    for q in range(J):
        vals[q, :] = logw[q]
        # nodes of the block's samples lie on the segment mean + [smin, smax] Z_q
        lo_x, hi_x = sorted((mx + smin * Z[q, 0], mx + smax * Z[q, 0]))
        lo_y, hi_y = sorted((my + smin * Z[q, 1], my + smax * Z[q, 1]))
        gx = max(box[0] - hi_x, 0.0, lo_x - box[1])
        gy = max(box[2] - hi_y, 0.0, lo_y - box[3])
        if (gx * gx + gy * gy) * inv >= PRUNE_Z:
            continue
        for j in range(n):
            nx[j], ny[j] = mx + s[j] * Z[q, 0], my + s[j] * Z[q, 1]
        _add_object(X, Y, k0, nx, ny, amp, invs, prod, vals[q], 0, chunk)
        _flush(prod, vals[q])
    for j in range(n):
        top = -np.inf
        for q in range(J):
            top = max(top, vals[q, j])
        total = 0.0
        for q in range(J):
            total += math.exp(vals[q, j] - top)
        out[j] = top + math.log(total)


@njit(cache=True)
def _log_avoid_exact_terms(X, Y, mean, std, Z, logw, p_obstacle, r_obj, chunk, blocks):
    """Per-object exact log avoid (A, N, K) of X, Y (A, T, K) with the object standard
    deviations std (N, K) -- or (N, 1), the same for every sample."""
    A, _T, K = X.shape
    N = mean.shape[0]
    wide = std.shape[1] > 1
    inv = 0.5 / (r_obj * r_obj)
    out = np.zeros((A, N, K))
    vals = np.empty((Z.shape[0], BLOCK))
    for a in range(A):
        for b in range(blocks.shape[0] - 1):
            k0, k1 = blocks[b], blocks[b + 1]
            n = k1 - k0
            box = _block_box(X[a], Y[a], k0, k1)
            for i in range(N):
                s = std[i, k0:k1] if wide else np.full(n, std[i, 0])
                _exact_object(X[a], Y[a], k0, box, mean[i, 0], mean[i, 1], s, Z, logw, p_obstacle, inv, chunk,
                              vals[:, :n], out[a, i, k0:k1])
    return out


def log_avoid_exact_terms(P, mean, var, Z, logw, p_obstacle, r_obj) -> np.ndarray:
    """Per-object exact (Gauss-Hermite) log avoid: (K, A, T, 2), var (N,) -> (K, A, N)."""
    X, Y = _planes(P)
    std = np.sqrt(np.asarray(var, dtype=float))[:, None]
    out = _log_avoid_exact_terms(X, Y, np.asarray(mean, dtype=float), std, Z, logw, float(p_obstacle),
                                 float(r_obj), _chunk(p_obstacle), _blocks(X.shape[2]))
    return out.transpose(2, 0, 1)


@njit(cache=True)
def _keep_unchanged(terms_new, terms_cur, info, info_pred):
    """sum over objects (A, K) of terms_new, with terms_cur where the information is unchanged."""
    A, N, K = terms_new.shape
    out = np.zeros((A, K))
    for a in range(A):
        for i in range(N):
            for k in range(K):
                out[a, k] += terms_cur[a, i, k] if info_pred[i, k] == info[i] else terms_new[a, i, k]
    return out


def log_avoid_exact_predicted(P, mean, info, info_pred, terms_cur, Z, logw, p_obstacle, r_obj) -> np.ndarray:
    """Exact log P_avoid (K, A) under the predicted information (K, N); unchanged pairs
    reuse terms_cur (K, A, N)."""
    X, Y = _planes(P)
    info_pred = np.ascontiguousarray(np.asarray(info_pred, dtype=float).T)
    new = _log_avoid_exact_terms(X, Y, np.asarray(mean, dtype=float), np.sqrt(1.0 / info_pred), Z, logw,
                                 float(p_obstacle), float(r_obj), _chunk(p_obstacle), _blocks(X.shape[2]))
    cur = np.ascontiguousarray(np.asarray(terms_cur, dtype=float).transpose(1, 2, 0))
    return _keep_unchanged(new, cur, np.asarray(info, dtype=float), info_pred).T


@njit(cache=True)
def _log_avoid_nodes(X, Y, nodes, logw, p_obstacle, inv, chunk, blocks):
    """sum over objects of log sum_q w_q prod_t P_avoid(x_t, node_iq), per sample (K,):
    X, Y (T, K); nodes (N, J, 2).  A node farther than the pruning bound from a block's
    bounding box contributes its weight alone (every factor is then 1 to 4.3e-18)."""
    _T, K = X.shape
    N, J = nodes.shape[0], nodes.shape[1]
    out = np.zeros(K)
    vals = np.empty((J, BLOCK))
    prod = np.empty(BLOCK)
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        n = k1 - k0
        box = _block_box(X, Y, k0, k1)
        amp, invs = np.full(n, p_obstacle), np.full(n, inv)
        for i in range(N):
            for q in range(J):
                vals[q, :n] = logw[q]
                mx, my = nodes[i, q, 0], nodes[i, q, 1]
                if _box_d2(box, mx, my) * inv >= PRUNE_Z:
                    continue
                prod[:n] = 1.0
                _add_object(X, Y, k0, np.full(n, mx), np.full(n, my), amp, invs, prod[:n], vals[q, :n], 0, chunk)
                _flush(prod[:n], vals[q, :n])
            for j in range(n):
                top = -np.inf
                for q in range(J):
                    top = max(top, vals[q, j])
                total = 0.0
                for q in range(J):
                    total += math.exp(vals[q, j] - top)
                out[k0 + j] += top + math.log(total)
    return out


def log_avoid_nodes(P, nodes, logw, p_obstacle, r_obj) -> np.ndarray:
    """Compiled :func:`escortopt.satisfaction.log_avoid_at_nodes`: P (K, T, 2), nodes
    (N, J, 2) -> (K,)."""
    X, Y = _planes(P)
    return _log_avoid_nodes(X, Y, np.ascontiguousarray(nodes, dtype=float), np.asarray(logw, dtype=float),
                            float(p_obstacle), 0.5 / (r_obj * r_obj), _chunk(p_obstacle), _blocks(X.shape[1]))


# --- the pairs an escort plan changes ------------------------------------------------------

PAIRS = 128
"""(sample, object) pairs evaluated together by :func:`_own_pairs_delta` (its scratch).  The
gather writes the scratch (T, PAIRS) a column at a time: at 256 pairs the two planes
(80 kB at T = 20) no longer stay in a core's 32 kB L1 cache, and the pair kernels took 1.3-1.4x
as long (issue 20; the grouping changes no result: each pair's product is its own)."""


class PaSamples(NamedTuple):
    """The PA samples as the pair kernels take them: ``XT``, ``YT`` (A, K, T) the
    positions sample-major, ``boxes`` (A, K, 4) each sample's bounding box."""

    XT: np.ndarray
    YT: np.ndarray
    boxes: np.ndarray


@njit(cache=True)
def _sample_major(X, Y):
    """The planes X, Y (A, T, K) sample-major, (A, K, T) each, and every sample's bounding
    box (A, K, 4) (:func:`_sample_boxes`), in one pass."""
    A, T, K = X.shape
    XT, YT = np.empty((A, K, T)), np.empty((A, K, T))
    for a in range(A):
        for t in range(T):
            for k in range(K):
                XT[a, k, t] = X[a, t, k]
                YT[a, k, t] = Y[a, t, k]
    return XT, YT, _sample_boxes(X, Y)


def pa_samples(pa_P) -> PaSamples:
    """:class:`PaSamples` of PA positions (K, A, T, 2)."""
    return PaSamples(*_sample_major(*_planes(pa_P)))


class AvoidModel(NamedTuple):
    """The avoid term's constants as the kernels take them: P_O, r_O and the factors per
    product (:func:`_chunk`)."""

    p_obstacle: float
    r_obj: float
    chunk: int


def avoid_model(p_obstacle: float, r_obj: float) -> AvoidModel:
    return AvoidModel(float(p_obstacle), float(r_obj), _chunk(p_obstacle))


@njit(cache=True)
def _pair_terms(pa, a, mean, pi, pk, info_new, model):
    """Log-avoid terms (M,) of the M (object pi[m], PA sample pk[m]) pairs of PA a, under
    the information info_new (M,); pa: the :class:`PaSamples`, model: the
    :class:`AvoidModel`.

    The pairs are gathered, PAIRS at a time, into contiguous scratch (T, PAIRS) so that the
    factor loop runs over pairs (a pair past the pruning threshold on its sample's box has
    a term of 0)."""
    XT, YT, boxes = pa.XT, pa.YT, pa.boxes
    p_obstacle, r_obj, chunk = model.p_obstacle, model.r_obj, model.chunk
    T = XT.shape[2]
    M = pi.shape[0]
    r2 = r_obj * r_obj
    out = np.zeros(M)
    xs, ys = np.empty((T, PAIRS)), np.empty((T, PAIRS))
    mx, my, amp, inv = np.empty(PAIRS), np.empty(PAIRS), np.empty(PAIRS), np.empty(PAIRS)
    prod, lg = np.empty(PAIRS), np.empty(PAIRS)
    sel = np.empty(PAIRS, np.int64)
    for c0 in range(0, M, PAIRS):
        n = 0  # the chunk's pairs that are not pruned, compacted
        for m in range(c0, min(M, c0 + PAIRS)):
            i, k = pi[m], pk[m]
            b = r2 + 1.0 / info_new[m]
            if _box_d2(boxes[a, k], mean[i, 0], mean[i, 1]) * (0.5 / b) >= PRUNE_Z:
                continue
            sel[n], mx[n], my[n], amp[n], inv[n] = m, mean[i, 0], mean[i, 1], p_obstacle * r2 / b, 0.5 / b
            for t in range(T):
                xs[t, n] = XT[a, k, t]
                ys[t, n] = YT[a, k, t]
            n += 1
        lg[:n] = 0.0
        for t0 in range(0, T, chunk):
            prod[:n] = 1.0
            _mul_factors(xs, ys, t0, min(T, t0 + chunk), 0, mx[:n], my[:n], amp[:n], inv[:n], prod[:n])
            for j in range(n):
                lg[j] += math.log(prod[j])
        for j in range(n):
            out[sel[j]] = lg[j]
    return out


@njit(cache=True)
def _pairs_where(mask):
    """(rows, cols) of the True entries of mask (N, K), row by row."""
    M = 0
    for i in range(mask.shape[0]):
        for k in range(mask.shape[1]):
            M += mask[i, k]
    pi, pk = np.empty(M, np.int64), np.empty(M, np.int64)
    M = 0
    for i in range(mask.shape[0]):
        for k in range(mask.shape[1]):
            if mask[i, k]:
                pi[M], pk[M] = i, k
                M += 1
    return pi, pk


@njit(cache=True)
def _pairs_positive(counts):
    """(rows, cols) of the entries of counts (N, K) above zero, row by row: _pairs_where(counts > 0)
    without the mask."""
    M = 0
    for i in range(counts.shape[0]):
        for k in range(counts.shape[1]):
            M += counts[i, k] > 0
    pi, pk = np.empty(M, np.int64), np.empty(M, np.int64)
    M = 0
    for i in range(counts.shape[0]):
        for k in range(counts.shape[1]):
            if counts[i, k] > 0:
                pi[M], pk[M] = i, k
                M += 1
    return pi, pk


@njit(cache=True)
def _own_pairs_delta(pa, mean, info_base, counts, w, terms_base, model, out):
    """out (A, K) += sum over the pairs (i, k) the own poses see (counts[i, k] > 0) of the
    change of PA sample k's term for object i from info_base (N, K) (terms terms_base
    (A, N, K)) to info_base + w counts."""
    pi, pk = _pairs_positive(counts)
    info_new = np.empty(pi.shape[0])
    for m in range(pi.shape[0]):
        info_new[m] = info_base[pi[m], pk[m]] + w * counts[pi[m], pk[m]]
    _pairs_delta(pa, mean, pi, pk, info_new, terms_base, model, out)


@njit(cache=True)
def _pairs_delta(pa, mean, pi, pk, info_new, terms_base, model, out):
    """out (A, K) += the change of PA sample pk[m]'s term for object pi[m] from terms_base
    (A, N, K) to its term under the information info_new[m], over the pairs m."""
    for a in range(pa.XT.shape[0]):
        new = _pair_terms(pa, a, mean, pi, pk, info_new, model)
        for m in range(pi.shape[0]):
            out[a, pk[m]] += new[m] - terms_base[a, pi[m], pk[m]]


@njit(cache=True)
def _base_terms(pa, mean, info, info_base, terms_cur, model):
    """The terms (A, N, K) under info_base (N, K): terms_cur where the information is
    unchanged, recomputed for the other pairs."""
    out = terms_cur.copy()
    pi, pk = _pairs_where(info_base != info.reshape(-1, 1))
    info_new = np.empty(pi.shape[0])
    for m in range(pi.shape[0]):
        info_new[m] = info_base[pi[m], pk[m]]
    for a in range(pa.XT.shape[0]):
        new = _pair_terms(pa, a, mean, pi, pk, info_new, model)
        for m in range(pi.shape[0]):
            out[a, pi[m], pk[m]] = new[m]
    return out


# --- moving objects (SPEC 8) ------------------------------------------------------------------
# The PA's reward on a moving belief, and the escorts' forward-backward prediction fused with
# the avoid terms it changes (the numpy reference: escortopt.motion).  The same vectorisable
# exp, products and pruning as the static terms (four factors a pass); the smoother runs over
# lanes, an object's (sample, object) pairs that look, 64 at a time, gathered into contiguous
# scratch.  Every result is bit for bit the one of the kernels as they were at 40ed1ff
# (tests/test_moving_kernels.py keeps those as its reference).

@njit(fastmath=_SIMD, cache=True)
def _mul_factors_steps(X, Y, k0, ts, mx, my, amp, inv, s0, s1, prod):
    """prod[j] *= prod over the terms u in [s0, s1) of (1 - amp[u] exp(-d^2 inv[u])), d the
    distance of sample k0 + j at step ts[u] of the planes X, Y (T, K) to (mx[u], my[u]); terms
    past the pruning threshold left out.  Four terms a pass, as :func:`_mul_factors`, the
    product still taken one term at a time in their order (bit for bit the one-term loop
    that it replaced, ``_mul_factors_at``)."""
    n = prod.shape[0]
    u = s0
    while u + 4 <= s1:
        t0, t1, t2, t3 = ts[u], ts[u + 1], ts[u + 2], ts[u + 3]
        x0, y0, x1, y1 = X[t0, k0:k0 + n], Y[t0, k0:k0 + n], X[t1, k0:k0 + n], Y[t1, k0:k0 + n]
        x2, y2, x3, y3 = X[t2, k0:k0 + n], Y[t2, k0:k0 + n], X[t3, k0:k0 + n], Y[t3, k0:k0 + n]
        a0, b0, c0, d0 = mx[u], my[u], amp[u], inv[u]
        a1, b1, c1, d1 = mx[u + 1], my[u + 1], amp[u + 1], inv[u + 1]
        a2, b2, c2, d2 = mx[u + 2], my[u + 2], amp[u + 2], inv[u + 2]
        a3, b3, c3, d3 = mx[u + 3], my[u + 3], amp[u + 3], inv[u + 3]
        for j in range(n):
            f0 = _factor(x0[j], y0[j], a0, b0, c0, d0)
            f1 = _factor(x1[j], y1[j], a1, b1, c1, d1)
            f2 = _factor(x2[j], y2[j], a2, b2, c2, d2)
            f3 = _factor(x3[j], y3[j], a3, b3, c3, d3)
            p = prod[j] * f0
            p = p * f1
            p = p * f2
            prod[j] = p * f3
        u += 4
    while u < s1:
        xt, yt = X[ts[u], k0:k0 + n], Y[ts[u], k0:k0 + n]
        a, b, c, d = mx[u], my[u], amp[u], inv[u]
        for j in range(n):
            prod[j] *= _factor(xt[j], yt[j], a, b, c, d)
        u += 1


@njit(cache=True)
def _terms_in_chunks(X, Y, k0, ts, mx, my, amp, inv, L, chunk, prod, acc):
    """Multiply the L terms (:func:`_mul_factors_steps`) into prod one after the other,
    flushing it into acc (:func:`_flush`) before every chunk-th term (prod and acc as they
    come: the caller flushes at its end)."""
    for u0 in range(0, L, chunk):
        if u0 > 0:
            _flush(prod, acc)
        _mul_factors_steps(X, Y, k0, ts, mx, my, amp, inv, u0, min(L, u0 + chunk), prod)


@njit(cache=True)
def _pa_reward_moving(X, Y, mean_t, amp, inv, goal, r_goal, chunk, blocks):
    """The PA's reward on a moving belief: per block, the (object, step) terms not culled by
    the block's box, in the order of the objects and then of the steps, multiplied into one
    product flushed before every chunk-th term."""
    T = X.shape[0]
    N = mean_t.shape[1]
    out = _log_reach(X, Y, goal, r_goal)
    ts = np.empty(N * T, np.int64)
    mxs, mys, amps, invs = np.empty(N * T), np.empty(N * T), np.empty(N * T), np.empty(N * T)
    for b in range(blocks.shape[0] - 1):
        k0, k1 = blocks[b], blocks[b + 1]
        box = _block_box(X, Y, k0, k1)
        prod, acc = np.ones(k1 - k0), np.zeros(k1 - k0)
        L = 0
        for i in range(N):
            for t in range(T):
                mx, my = mean_t[t, i, 0], mean_t[t, i, 1]
                if _box_d2(box, mx, my) * inv[t, i] >= PRUNE_Z:
                    continue
                ts[L], mxs[L], mys[L], amps[L], invs[L] = t, mx, my, amp[t, i], inv[t, i]
                L += 1
        _terms_in_chunks(X, Y, k0, ts, mxs, mys, amps, invs, L, chunk, prod, acc)
        _flush(prod, acc)
        out[k0:k1] += acc
    return out


def _coefficients(var_t, p_obstacle, r_obj):
    """amp = P_O r^2 / b and inv = 1 / (2 b), b = r^2 + var: (T, N) each."""
    b = r_obj * r_obj + np.asarray(var_t, dtype=float)
    return p_obstacle * r_obj * r_obj / b, 0.5 / b


def pa_reward_moving(P, tr, goal, p_obstacle, r_obj, r_goal) -> np.ndarray:
    """:func:`escortopt.motion.pa_reward_moving`, compiled: P (K, T, 2) -> (K,)."""
    X, Y = _planes(P)
    amp, inv = _coefficients(tr.var, float(p_obstacle), float(r_obj))
    return _pa_reward_moving(X, Y, tr.mean, amp, inv, np.asarray(goal, dtype=float), float(r_goal),
                             _chunk(p_obstacle), _blocks(X.shape[1]))


LOOKS_DTYPE = np.int16
"""The compiled look counts' type (:func:`look_counts_moving`): whole numbers, at most one a
teammate (escorts <= 100), and a quarter of float64's memory (an (N, T, K) array is written
for every mate every round; the kernels take either type, the counts convert exactly)."""


@njit(fastmath=_SIMD, cache=True)
def _look_counts_moving(X, Y, mean_t, R2):
    T, K = X.shape
    N = mean_t.shape[1]
    out = np.empty((N, T, K), LOOKS_DTYPE)
    for i in range(N):
        for t in range(T):
            mx, my = mean_t[t, i, 0], mean_t[t, i, 1]
            xt, yt, row = X[t], Y[t], out[i, t]
            for k in range(K):
                dx, dy = xt[k] - mx, yt[k] - my
                row[k] = 1 if dx * dx + dy * dy < R2 else 0
    return out


def look_counts_moving(P, mean_t, sensing_range) -> np.ndarray:
    """Planned looks against the moving means, objects first: P (K, T, 2) -> (N, T, K) of
    LOOKS_DTYPE (:func:`escortopt.motion.look_counts` is its (K, T, N) float twin)."""
    X, Y = _planes(P)
    return _look_counts_moving(X, Y, mean_t, float(sensing_range) ** 2)


LANES = 64
"""(sample, object) pairs of one object that :func:`_moving_pass` smooths together (its
scratch, (T, LANES) planes): the pairs that look at an object are gathered over all the
samples, not per block, so that the lanes are full (issue 20; the grouping changes no
result: each lane's smoothing and terms are its own)."""


@njit(fastmath=_SIMD, cache=True, error_model="numpy")
def _smooth_lanes(nn, m, c0, dt, q, noise_var, pred, filt, s, back, backward=True):
    """The forward-backward pass of SPEC 8 on m lanes at once: nn (T, >= m) looks per step,
    c0 (3,) the object's C now; pred, filt (3, T, >= m) scratch (each entry of C a plane);
    s (T, >= m) the smoothed position variance; back (3, >= m) scratch.  Without
    ``backward`` only s[T - 1] (the filtered variance at the horizon's end, which the
    backward pass does not change) is the smoothed one.

    Before the lanes' first look every lane has the track's C, so the forward pass starts
    there and the backward gains before it are computed once for all lanes; after a lane's
    last look its smoothed C is its filtered one (the backward step then changes nothing,
    exactly), so the backward pass starts at the lanes' last look.

    Compiled with numpy's error model: a division by zero gives inf or nan instead of
    raising (the divisors here are positive for every belief the configuration admits:
    q > 0, noise_std >= 1e-6), so the lane loops with their per-lane divisions vectorise;
    Python's model puts a zero test and a branch before each division, which kept every
    lane loop scalar (227 against 106 ns a lane at T = 20).  Each step reads its C from
    rows, the step from C now too (c0 copied into every lane): with c0's entries as loop
    invariants LLVM regroups ``kp * pp`` as ``w * (pp * pp)`` and rounds differently."""
    T = nn.shape[0]
    P0, P1, P2, F0, F1, F2 = pred[0], pred[1], pred[2], filt[0], filt[1], filt[2]
    qa, qb, qc = q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt
    first, last = T, -1
    for t in range(T):
        for c in range(m):
            if nn[t, c] > 0:
                first = min(first, t)
                last = max(last, t)
    # the shared prefix: the track's C, predicted without looks
    pp, pv, vv = c0[0], c0[1], c0[2]
    for t in range(first):
        pp, pv, vv = pp + 2.0 * dt * pv + dt * dt * vv + qa, pv + dt * vv + qb, vv + qc
        for c in range(m):
            P0[t, c], P1[t, c], P2[t, c] = pp, pv, vv
            F0[t, c], F1[t, c], F2[t, c] = pp, pv, vv
    if first == 0:  # the step from C now: c0 in every lane (loaded per lane, as every later step's C)
        for c in range(m):
            back[0, c], back[1, c], back[2, c] = c0[0], c0[1], c0[2]
    for t in range(first, T):
        if t > 0:
            f0, f1, f2 = F0[t - 1], F1[t - 1], F2[t - 1]
        else:
            f0, f1, f2 = back[0], back[1], back[2]
        p0, p1, p2, r0, r1, r2, nt = P0[t], P1[t], P2[t], F0[t], F1[t], F2[t], nn[t]
        for c in range(m):
            fp, fv, fw = f0[c], f1[c], f2[c]
            pp = fp + 2.0 * dt * fv + dt * dt * fw + qa
            pv = fv + dt * fw + qb
            vv = fw + qc
            p0[c], p1[c], p2[c] = pp, pv, vv
            n = nt[c]
            # the gain pp / (pp + noise_var / n), written for n = 0 too (gain 0)
            w = n / (n * pp + noise_var)
            kp, kv = w * pp, w * pv
            r0[c] = pp - kp * pp
            r1[c] = pv - kp * pv
            r2[c] = vv - kv * pv
    for t in range(T):
        for c in range(m):
            s[t, c] = F0[t, c]
    if last < 1 or not backward:
        return
    sp, sv, sw = back[0], back[1], back[2]
    for c in range(m):
        sp[c], sv[c], sw[c] = F0[last, c], F1[last, c], F2[last, c]
    for t in range(last - 1, first - 1, -1):
        f0, f1, f2, p0, p1, p2, st = F0[t], F1[t], F2[t], P0[t + 1], P1[t + 1], P2[t + 1], s[t]
        for c in range(m):
            g = _rts_gain(f0[c], f1[c], f2[c], p0[c], p1[c], p2[c], dt)
            a, b, d = _rts_apply(g, f0[c], f1[c], f2[c], p0[c], p1[c], p2[c], sp[c], sv[c], sw[c])
            sp[c], sv[c], sw[c] = a, b, d
            st[c] = a
    for t in range(first - 1, -1, -1):  # before the first look the gain is the same for every lane
        g = _rts_gain(F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0], P2[t + 1, 0], dt)
        fpp, fpv, fvv, ppp, ppv, pvv, st = F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0], P2[t + 1, 0], s[t]
        for c in range(m):
            a, b, d = _rts_apply(g, fpp, fpv, fvv, ppp, ppv, pvv, sp[c], sv[c], sw[c])
            sp[c], sv[c], sw[c] = a, b, d
            st[c] = a


@njit(fastmath=_SIMD, cache=True, inline="always", error_model="numpy")
def _rts_gain(fpp, fpv, fvv, ppp, ppv, pvv, dt):
    """The smoother's gain G = C F1' P^-1 (g00, g01, g10, g11) from the filtered C (f..) at t
    and the predicted C (p..) at t+1."""
    idet = 1.0 / (ppp * pvv - ppv * ppv)
    a00, a01, a10, a11 = fpp + dt * fpv, fpv, fpv + dt * fvv, fvv
    return ((a00 * pvv - a01 * ppv) * idet, (a01 * ppp - a00 * ppv) * idet,
            (a10 * pvv - a11 * ppv) * idet, (a11 * ppp - a10 * ppv) * idet)


@njit(fastmath=_SIMD, cache=True, inline="always", error_model="numpy")
def _rts_apply(g, fpp, fpv, fvv, ppp, ppv, pvv, sp, sv, sw):
    """The smoothed C at t: C + G (S - P) G' from the smoothed (sp, sv, sw) at t+1."""
    g00, g01, g10, g11 = g
    d00, d01, d11 = sp - ppp, sv - ppv, sw - pvv
    h00, h01 = g00 * d00 + g01 * d01, g00 * d01 + g01 * d11
    h10, h11 = g10 * d00 + g11 * d01, g10 * d01 + g11 * d11
    return fpp + h00 * g00 + h01 * g01, fpv + h00 * g10 + h01 * g11, fvv + h10 * g10 + h11 * g11


@njit(fastmath=_SIMD, cache=True, error_model="numpy")
def _lane_coefficients(s, m, p_obstacle, r2, amp, inv):
    """amp = P_O r^2 / b and inv = 1 / (2 b), b = r^2 + s, for the m lanes of s (T, >= m)
    (a loop of its own, compiled with numpy's error model (see :func:`_smooth_lanes`), so
    that the divisions vectorise; b >= r^2 > 0)."""
    for t in range(s.shape[0]):
        for c in range(m):
            b = r2 + s[t, c]
            amp[t, c] = p_obstacle * r2 / b
            inv[t, c] = 0.5 / b


@njit(fastmath=_SIMD, cache=True)
def _lane_factors(xs, ys, t0, t1, m, mean_t, i, amp, inv, prod):
    """prod[c] *= prod over t in [t0, t1) of (1 - amp[t, c] exp(-d^2 inv[t, c])), d the
    distance of lane c's position (xs[t, c], ys[t, c]) to object i's mean at t (terms past
    the pruning threshold left out): four steps a pass, as :func:`_mul_factors`, each
    lane's product still taken in the order of t."""
    t = t0
    while t + 4 <= t1:
        x0, y0, x1, y1 = xs[t], ys[t], xs[t + 1], ys[t + 1]
        x2, y2, x3, y3 = xs[t + 2], ys[t + 2], xs[t + 3], ys[t + 3]
        a0, i0, a1, i1 = amp[t], inv[t], amp[t + 1], inv[t + 1]
        a2, i2, a3, i3 = amp[t + 2], inv[t + 2], amp[t + 3], inv[t + 3]
        mx0, my0, mx1, my1 = mean_t[t, i, 0], mean_t[t, i, 1], mean_t[t + 1, i, 0], mean_t[t + 1, i, 1]
        mx2, my2, mx3, my3 = mean_t[t + 2, i, 0], mean_t[t + 2, i, 1], mean_t[t + 3, i, 0], mean_t[t + 3, i, 1]
        for c in range(m):
            f0 = _factor(x0[c], y0[c], mx0, my0, a0[c], i0[c])
            f1 = _factor(x1[c], y1[c], mx1, my1, a1[c], i1[c])
            f2 = _factor(x2[c], y2[c], mx2, my2, a2[c], i2[c])
            f3 = _factor(x3[c], y3[c], mx3, my3, a3[c], i3[c])
            p = prod[c] * f0
            p = p * f1
            p = p * f2
            prod[c] = p * f3
        t += 4
    while t < t1:
        xt, yt, at, it = xs[t], ys[t], amp[t], inv[t]
        mx, my = mean_t[t, i, 0], mean_t[t, i, 1]
        for c in range(m):
            prod[c] *= _factor(xt[c], yt[c], mx, my, at[c], it[c])
        t += 1


@njit(cache=True)
def _lane_terms(xs, ys, m, mean_t, i, amp, inv, chunk, prod, acc):
    """acc[:m] = object i's log avoid of the lanes' positions xs, ys (T, >= m) with the
    lanes' coefficients amp, inv (T, >= m) (:func:`_lane_coefficients`); prod scratch."""
    T = amp.shape[0]
    for c in range(m):
        prod[c], acc[c] = 1.0, 0.0
    for t0 in range(0, T, chunk):
        if t0 > 0:
            for c in range(m):
                acc[c] += math.log(prod[c])
                prod[c] = 1.0
        _lane_factors(xs, ys, t0, min(T, t0 + chunk), m, mean_t, i, amp, inv, prod)
    for c in range(m):
        acc[c] += math.log(prod[c])


@njit(fastmath=_SIMD, cache=True)
def _own_looks(OX, OY, mates, mean_t, i, R2, boxes, looks, hit):
    """looks[t, k] = the mates' looks mates[i, t, k] plus 1 where the own pose t of sample
    k is within range of object i's mean at t, hit[k] the own looks' number.  A step whose
    own poses are all farther (boxes (T, 4): the samples' box at every step) is not tested:
    its own looks are 0 (the margin LOOK_MARGIN covers the rounding of the two squared
    distances)."""
    T, K = OX.shape
    cull = R2 * (1.0 + LOOK_MARGIN)
    for k in range(K):
        hit[k] = 0.0
    for t in range(T):
        mx, my = mean_t[t, i, 0], mean_t[t, i, 1]
        xt, yt, mt, row = OX[t], OY[t], mates[i, t], looks[t]
        if _box_d2(boxes[t], mx, my) >= cull:
            for k in range(K):
                row[k] = mt[k] + 0.0
            continue
        for k in range(K):
            dx, dy = xt[k] - mx, yt[k] - my
            v = 1.0 if dx * dx + dy * dy < R2 else 0.0
            row[k] = mt[k] + v
            hit[k] += v


LOOK_MARGIN = 1e-9
"""Relative margin of the look tests' culling over the squared range: a pose's squared
distance, rounded (fused or not), is at least its box's, rounded, to a few ulps, so a
step culled past R^2 (1 + LOOK_MARGIN) has no pose within range."""


@njit(cache=True)
def _step_boxes(X, Y):
    """Bounding box (T, 4) of the samples at every step of the planes X, Y (T, K)."""
    T, K = X.shape
    out = np.empty((T, 4))
    for t in range(T):
        x0 = x1 = X[t, 0]
        y0 = y1 = Y[t, 0]
        for k in range(1, K):
            x0, x1 = min(x0, X[t, k]), max(x1, X[t, k])
            y0, y1 = min(y0, Y[t, k]), max(y1, Y[t, k])
        out[t, 0], out[t, 1], out[t, 2], out[t, 3] = x0, x1, y0, y1
    return out


@njit(fastmath=_SIMD, cache=True)
def _mates_looks(mates, i, hit):
    """hit[k] = the mates' looks at object i of sample k, over the horizon."""
    for k in range(hit.shape[0]):
        hit[k] = 0.0
    for t in range(mates.shape[1]):
        row = mates[i, t]
        for k in range(hit.shape[0]):
            hit[k] += row[k]


@njit(cache=True)
def _moving_pass(OX, OY, mates, XT, YT, mean_t, var_t, C, dt, q, noise_var, R2, p_obstacle, r_obj, base,
                 base_gain, want_avoid, want_gain, chunk, own):
    """The escorts' prediction on a moving belief for every (sample, object) pair that looks:
    XT, YT (A, K, T): the PA samples' positions, sample-major (:func:`moving_pa_positions`).
    own (True) -- the pairs the own poses OX, OY (T, K) look at, on top of the mates' looks
    mates (N, T, K), as the change (A, K), (K,) against base (A, N, K) and base_gain (N, K);
    own False -- the pairs the mates look at alone, as base and base_gain themselves (written
    in place, and the returned changes are zero).  Without want_avoid the log avoid (and the
    smoother's backward pass, which only it needs) is left out, without want_gain the
    information gain: those outputs are then not written.

    Per object, the samples whose pairs look are gathered into lanes, LANES at a time, the
    last group padded to a multiple of 4 with copies of its last lane (whose results are
    dropped), so that every lane loop runs on full vectors."""
    A, K, T = XT.shape
    N = mean_t.shape[1]
    r2 = r_obj * r_obj
    d_lp, d_gain = np.zeros((A, K)), np.zeros(K)
    B = LANES
    nn, s = np.zeros((T, B)), np.zeros((T, B))
    amp, inv = np.zeros((T, B)), np.zeros((T, B))
    pred, filt, back = np.zeros((3, T, B)), np.zeros((3, T, B)), np.zeros((3, B))
    xs, ys = np.zeros((T, B)), np.zeros((T, B))
    lane = np.zeros(B, dtype=np.int64)
    prod, acc = np.zeros(B), np.zeros(B)
    sel = np.zeros(K, dtype=np.int64)
    hit = np.zeros(K)
    looks = np.zeros((T, K))  # the own and the mates' looks of one object (own)
    boxes = _step_boxes(OX, OY) if own else np.zeros((T, 4))
    for i in range(N):
        if own:
            _own_looks(OX, OY, mates, mean_t, i, R2, boxes, looks, hit)
        else:
            _mates_looks(mates, i, hit)
        M = 0
        for k in range(K):
            if hit[k] > 0:
                sel[M] = k
                M += 1
        for g0 in range(0, M, B):
            m = min(B, M - g0)
            mp = min(B, (m + 3) // 4 * 4)
            for c in range(mp):
                lane[c] = sel[g0 + min(c, m - 1)]
            for t in range(T):
                nt = nn[t]
                if own:
                    row = looks[t]
                    for c in range(mp):
                        nt[c] = row[lane[c]]
                else:
                    mrow = mates[i, t]
                    for c in range(mp):
                        nt[c] = mrow[lane[c]]
            _smooth_lanes(nn, mp, C[i], dt, q, noise_var, pred, filt, s, back, want_avoid)
            if want_gain:
                for c in range(m):
                    k = lane[c]
                    g = math.log(var_t[T - 1, i] / s[T - 1, c])
                    if own:
                        d_gain[k] += g - base_gain[i, k]
                    else:
                        base_gain[i, k] = g
            if want_avoid:
                _lane_coefficients(s, mp, p_obstacle, r2, amp, inv)
                for a in range(A):
                    for c in range(mp):  # each lane's positions are contiguous in XT, YT
                        xk, yk = XT[a, lane[c]], YT[a, lane[c]]
                        for t in range(T):
                            xs[t, c] = xk[t]
                            ys[t, c] = yk[t]
                    _lane_terms(xs, ys, m, mean_t, i, amp, inv, chunk, prod, acc)
                    for c in range(m):
                        k = lane[c]
                        if own:
                            d_lp[a, k] += acc[c] - base[a, i, k]
                        else:
                            base[a, i, k] = acc[c]
    return d_lp, d_gain


@njit(cache=True)
def _moving_terms_cur(PX, PY, mean_t, amp, inv, chunk):
    """Every PA sample's per-object log avoid under the track: (A, N, K)."""
    A, T, K = PX.shape
    N = mean_t.shape[1]
    out = np.zeros((A, N, K))
    prod, acc = np.ones(K), np.zeros(K)
    ts = np.arange(T)
    mxs, mys, amps, invs = np.empty(T), np.empty(T), np.empty(T), np.empty(T)
    for a in range(A):
        for i in range(N):
            for t in range(T):
                mxs[t], mys[t], amps[t], invs[t] = mean_t[t, i, 0], mean_t[t, i, 1], amp[t, i], inv[t, i]
            prod[:], acc[:] = 1.0, 0.0
            _terms_in_chunks(PX[a], PY[a], 0, ts, mxs, mys, amps, invs, T, chunk, prod, acc)
            _flush(prod, acc)
            out[a, i] = acc
    return out


@njit(cache=True)
def _positions_sample_major(X, Y):
    """The planes X, Y (A, T, K) sample-major, (A, K, T) each."""
    A, T, K = X.shape
    XT, YT = np.empty((A, K, T)), np.empty((A, K, T))
    for a in range(A):
        for t in range(T):
            for k in range(K):
                XT[a, k, t] = X[a, t, k]
                YT[a, k, t] = Y[a, t, k]
    return XT, YT


def moving_pa_positions(pa_P) -> tuple[np.ndarray, np.ndarray]:
    """The PA positions (K, A, T, 2) sample-major, (XT, YT) (A, K, T) each: what
    :func:`moving_base` and :func:`escort_moving` gather a pair's positions from (each
    pair's contiguous), made once for the calls on one pa_P."""
    return _positions_sample_major(*_planes(pa_P))


def moving_base(mates_nt, pa_P, tr, noise_var, p_obstacle, r_obj, want_avoid=True, want_gain=True, pa_xy=None):
    """Compiled: (terms_cur (A, N, K), base_terms (A, N, K), base_gain (N, K)) -- the PA
    samples' per-object log avoid under the track, and under the mates' looks alone
    mates_nt (N, T, K) (:func:`look_counts_moving`), with those looks' information gain.
    Without want_avoid (MI-UCB) the two log avoids are zeros, without want_gain (SI, SE)
    the gain: what the method does not use is not computed.  pa_xy: ``moving_pa_positions(pa_P)``,
    if the caller has it (:func:`escort_moving` takes it too)."""
    PX, PY = _planes(pa_P)
    XT, YT = moving_pa_positions(pa_P) if pa_xy is None else pa_xy
    amp, inv = _coefficients(tr.var, float(p_obstacle), float(r_obj))
    chunk = _chunk(p_obstacle)
    if want_avoid:
        cur = _moving_terms_cur(PX, PY, tr.mean, amp, inv, chunk)
        base = cur.copy()
    else:
        cur = base = np.zeros((PX.shape[0], tr.mean.shape[1], PX.shape[2]))
    gain = np.zeros((tr.mean.shape[1], PX.shape[2]))
    dummy = np.zeros((PX.shape[1], PX.shape[2]))
    _moving_pass(dummy, dummy, mates_nt, XT, YT, tr.mean, tr.var, tr.C, tr.dt, tr.q, float(noise_var), 0.0,
                 float(p_obstacle), float(r_obj), base, gain, bool(want_avoid), bool(want_gain), chunk, False)
    return cur, base, gain


def escort_moving(own_P, mates_nt, pa_P, tr, noise_var, sensing_range, p_obstacle, r_obj, base_terms, base_gain,
                  want_avoid=True, want_gain=True, pa_xy=None):
    """Compiled: the change against :func:`moving_base` of the PA samples' log avoid (A, K)
    and of the information gain (K,) that the own planned positions (K, T, 2) add (zeros
    for the one not wanted).  pa_xy: :func:`moving_pa_positions` of pa_P (None: made here)."""
    OX, OY = _planes(own_P)
    XT, YT = moving_pa_positions(pa_P) if pa_xy is None else pa_xy
    return _moving_pass(OX, OY, mates_nt, XT, YT, tr.mean, tr.var, tr.C, tr.dt, tr.q, float(noise_var),
                        float(sensing_range) ** 2, float(p_obstacle), float(r_obj), base_terms, base_gain,
                        bool(want_avoid), bool(want_gain), _chunk(p_obstacle), True)

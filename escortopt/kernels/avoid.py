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
as long (the grouping changes no result: each pair's product is its own)."""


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

"""Compiled (numba) kernels for the sampler's hot path.

They compute what the numpy functions of :mod:`escortopt.dynamics`,
:mod:`escortopt.belief` and :mod:`escortopt.satisfaction` compute -- those stay the
reference, and ``tests/test_kernels.py`` checks agreement to 1e-9 -- but in fused loops
that the compiler turns into SIMD code, with no temporary arrays.  What makes them
cheaper than the reference, and what each costs in accuracy:

**A vectorisable exp.** ``math.exp`` is a scalar libm call (about 5 ns here); LLVM cannot
vectorise a loop that calls it, and the SIMD maths library it would need (SVML) is not in
pip's llvmlite.  :func:`_exp_neg` computes ``exp(-z)`` on the only range the avoid terms
use, ``0 <= z <= PRUNE_Z``, as ``(e^{-c} e^{-(w - c)})^64`` with ``w = z / 64``,
``c = 0.3125`` and a degree-10 Chebyshev polynomial for the inner exponential: only
multiplies and adds, so the loops around it vectorise (under 1 ns a term).  Its relative
error is below ``EXP_REL_ERROR = 5e-14`` (2.1e-14 measured; tested on a dense grid).  A
log-avoid term ``log(1 - a e^{-z})`` then differs from the libm value by at most
``EXP_REL_ERROR * a / (1 - a)`` with ``a <= P_O``: 1e-12 for the default ``P_O = 0.95``.
As ``P_O`` approaches 1 the term itself becomes ill-conditioned (the same holds for the
reference at libm's own rounding), and the agreement with the numpy reference is only
this bound.

**Products, not sums of logs.** The avoid factors are multiplied and the logarithm taken
once per product (each factor is at least ``1 - P_O``; a product of at most
``_chunk(P_O)`` factors is flushed into the log sum, so it cannot underflow), so a term
costs one ``exp`` instead of ``exp`` and ``log1p``.

**Pruning bound.** A closed-form avoid term is ``log1p(-a exp(-z))`` with ``a < 1`` and
``z = d^2 / (2 (r_O^2 + s^2))``.  A term with ``z >= PRUNE_Z = 40`` is skipped; its
magnitude is below ``exp(-40) / (1 - P_O exp(-40)) < 4.3e-18``, so a trajectory of T steps
among N objects changes by less than ``T * N * 4.3e-18`` (1.7e-15 for T = N = 20).

**Culling far objects.** The samples are taken in blocks of ``BLOCK``; the bounding box
of a block's trajectories is computed once, and an object whose distance to the box
already puts every term past the pruning threshold (or every pose out of sensing range)
is skipped for the whole block.  It would have contributed exactly nothing; this only
saves the work, which matters with many objects.

**Full covariances** (the PA's reward on a belief with ``belief.negative_information``,
:meth:`escortopt.problem.PlanningContext.objective`).  :func:`pa_reward_full` is
:func:`pa_reward` for beliefs ``N(mu_i, S_i)``: the term is ``log(1 - amp_i exp(-z))`` with
``amp_i = P_O r_O^2 / sqrt(det B_i)``, ``B_i = r_O^2 I + S_i`` and ``z = e' B_i^-1 e / 2`` (both
precomputed per object), so the same exp, products and chunks apply (``amp_i <= P_O``
still, as ``det B_i >= r_O^4``), the per-term pruning tests the exact ``z`` (the same bound),
and the culling bounds ``z >= |e|^2 / (2 lambda_max(B_i))`` -- with a margin
(:data:`CULL_MARGIN`) over the rounding of ``z``, so that it still only saves work.

**Only what the own controls change, per CEM iteration.** :class:`EscortKernel` computes,
once per set of joint samples, the PA samples' terms under the current belief and under
the information the other escorts' samples predict; a call then re-evaluates only the
(sample, object) pairs that its own poses see (a third of them in the bench setting),
gathered into contiguous scratch so the factor loop stays vectorised.  An escort's own
poses stay within its speed times the horizon of where it is, so objects farther than
that plus the sensing range are never visited per iteration at all.

**Unicycle rollout without trig calls.** The heading is carried as ``(cos, sin)`` and
rotated by the half-step angle ``a = u dt / 2`` (whose sine, cosine and ``sin(a)/a`` are
short Taylor polynomials for ``|a| <= 1/2``, ``math`` calls above), so a step is about 30
multiplies and adds and no libm call.

**Samples innermost.** The compiled loops run over the K samples innermost: long,
branch-free loops that the compiler vectorises fully (a loop over the 20 time steps of
one trajectory would leave a scalar remainder of the expensive polynomial).  The public
functions take and return arrays shaped like the numpy functions' -- positions
``(K, T, 2)`` or ``(K, A, T, 2)``, means ``(N, 2)``, terms ``(K, A, N)`` -- but
:func:`rollout_positions` and :func:`stack_positions` return views of buffers whose
coordinate planes are ``(T, K)`` or ``(A, T, K)``, which the other functions take
without a copy (any other array is rearranged once).

Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import prediction
from .methods import escort_method, not_implemented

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




# --- layout -----------------------------------------------------------------------------

def _planes(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x and y planes of positions P (K, T, 2) or (K, A, T, 2), samples last:
    (T, K) or (A, T, K), C-contiguous (no copy for the views this module returns)."""
    Q = np.asarray(P, dtype=float)
    Q = Q.transpose((Q.ndim - 1, *tuple(range(1, Q.ndim - 1)), 0))  # (2, ..., K)
    if not Q.flags.c_contiguous:
        Q = np.ascontiguousarray(Q)
    return Q[0], Q[1]


def stack_positions(paths: list[np.ndarray]) -> np.ndarray:
    """Stack A position arrays (K, T, 2) into (K, A, T, 2), as a view of a (2, A, T, K)
    buffer (see the module docstring)."""
    K, T = np.shape(paths[0])[:2]
    buf = np.empty((2, len(paths), T, K))
    for a, p in enumerate(paths):
        buf[:, a] = np.asarray(p, dtype=float).transpose(2, 1, 0)
    return buf.transpose(3, 1, 2, 0)


def _blocks(K: int) -> np.ndarray:
    """Start indices of the sample blocks, with K appended."""
    return np.append(np.arange(0, K, BLOCK), K).astype(np.int64)


# --- rollout ------------------------------------------------------------------------------

@njit(cache=True)
def _half_turn(a):
    """(sin a, cos a, sin(a)/a) for |a| <= 1/2 by Taylor polynomials (error < 1e-17)."""
    a2 = a * a
    sinc = 1.0 + a2 * (-1.0 / 6 + a2 * (1.0 / 120 + a2 * (-1.0 / 5040 + a2 * (
        1.0 / 362880 + a2 * (-1.0 / 39916800 + a2 * (1.0 / 6227020800 + a2 * (-1.0 / 1307674368000)))))))
    cos = 1.0 + a2 * (-0.5 + a2 * (1.0 / 24 + a2 * (-1.0 / 720 + a2 * (1.0 / 40320 + a2 * (
        -1.0 / 3628800 + a2 * (1.0 / 479001600 + a2 * (-1.0 / 87178291200 + a2 / 20922789888000)))))))
    return a * sinc, cos, sinc


@njit(cache=True)
def _rollout(x0, Ut, v, dt, u_max, out):
    """Fill out (2, T, K) with the positions after each control of Ut (T, K)."""
    T, K = Ut.shape
    x, y = np.full(K, x0[0]), np.full(K, x0[1])
    c, s = np.full(K, math.cos(x0[2])), np.full(K, math.sin(x0[2]))
    step = v * dt
    small = 0.5 * dt * u_max <= 0.5  # every half-turn angle is in the polynomials' range
    for t in range(T):
        for k in range(K):
            a = 0.5 * dt * min(max(Ut[t, k], -u_max), u_max)
            if small:
                sa, ca, sinc = _half_turn(a)
            else:
                sa, ca = math.sin(a), math.cos(a)
                sinc = sa / a if a != 0.0 else 1.0
            cm, sm = c[k] * ca - s[k] * sa, s[k] * ca + c[k] * sa  # heading at mid-step, th + a
            x[k] += step * sinc * cm
            y[k] += step * sinc * sm
            c[k], s[k] = cm * ca - sm * sa, sm * ca + cm * sa  # th + 2a
            out[0, t, k] = x[k]
            out[1, t, k] = y[k]


def rollout_positions(x0, U, v, dt, u_max) -> np.ndarray:
    """Positions (K, T, 2) after each of the T controls of every row of U (K, T): a view
    of a (2, T, K) buffer (see the module docstring)."""
    Ut = np.ascontiguousarray(np.asarray(U, dtype=float).T)
    out = np.empty((2, *Ut.shape))
    _rollout(np.asarray(x0, dtype=float), Ut, float(v), float(dt), float(u_max), out)
    return out.transpose(2, 1, 0)


@njit(cache=True)
def _bicycle(x0, At, Dt, dt, l_f, l_r, delta_max, a_min, a_max, v_max, out):
    """Fill out (2, T, K) with the bicycle's positions under accelerations At and steering
    angles Dt (T, K): the exact arc of each step, the speed clipped to [0, v_max] inside
    the step (escortopt.robots.bicycle_arc).  The heading is carried as (cos, sin)."""
    T, K = At.shape
    x, y = np.full(K, x0[0]), np.full(K, x0[1])
    c, s = np.full(K, math.cos(x0[2])), np.full(K, math.sin(x0[2]))
    v = np.full(K, min(max(x0[3], 0.0), v_max))
    ratio = l_r / (l_f + l_r)
    for t in range(T):
        for k in range(K):
            a = min(max(At[t, k], a_min), a_max)
            q = ratio * math.tan(min(max(Dt[t, k], -delta_max), delta_max))  # tan(beta)
            r = 1.0 / math.sqrt(1.0 + q * q)
            cb, sb = r, q * r  # cos(beta), sin(beta)
            v0 = v[k]
            v1 = v0 + a * dt
            if a < 0.0 and v1 < 0.0:
                arc, v1 = v0 * v0 / (-2.0 * a), 0.0
            elif a > 0.0 and v1 > v_max:
                ts = (v_max - v0) / a
                arc, v1 = v0 * ts + 0.5 * a * ts * ts + v_max * (dt - ts), v_max
            else:
                arc = v0 * dt + 0.5 * a * dt * dt
            h = 0.5 * sb / l_r * arc
            if abs(h) <= 0.5:
                sh, ch, sinc = _half_turn(h)
            else:
                sh, ch = math.sin(h), math.cos(h)
                sinc = sh / h
            cd, sd = c[k] * cb - s[k] * sb, s[k] * cb + c[k] * sb  # psi + beta
            cm, sm = cd * ch - sd * sh, sd * ch + cd * sh  # psi + beta + h
            x[k] += arc * sinc * cm
            y[k] += arc * sinc * sm
            ch2, sh2 = ch * ch - sh * sh, 2.0 * sh * ch  # psi + 2h
            c[k], s[k] = c[k] * ch2 - s[k] * sh2, s[k] * ch2 + c[k] * sh2
            v[k] = v1
            out[0, t, k] = x[k]
            out[1, t, k] = y[k]


def bicycle_positions(x0, U, dt, l_f, l_r, delta_max, a_min, a_max, v_max) -> np.ndarray:
    """Bicycle positions (K, T, 2) under controls U (K, T, 2) = (a, delta): a view of a
    (2, T, K) buffer (see the module docstring)."""
    U = np.asarray(U, dtype=float)
    At, Dt = np.ascontiguousarray(U[..., 0].T), np.ascontiguousarray(U[..., 1].T)
    out = np.empty((2, *At.shape))
    _bicycle(np.asarray(x0, dtype=float), At, Dt, float(dt), float(l_f), float(l_r), float(delta_max), float(a_min),
             float(a_max), float(v_max), out)
    return out.transpose(2, 1, 0)


# --- bounding boxes ----------------------------------------------------------------------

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


# --- the vectorised inner loops ------------------------------------------------------

@njit(fastmath=_SIMD, cache=True)
def _mul_factors(X, Y, t0, t1, k0, mx, my, amp, inv, prod):
    """prod[j] *= prod over t in [t0, t1) of (1 - amp[j] exp(-d^2 inv[j])), d the distance
    from sample k0 + j to (mx[j], my[j]); terms past the pruning threshold left out."""
    n = prod.shape[0]
    for t in range(t0, t1):
        xt, yt = X[t, k0:k0 + n], Y[t, k0:k0 + n]
        for j in range(n):
            dx = xt[j] - mx[j]
            dy = yt[j] - my[j]
            z = (dx * dx + dy * dy) * inv[j]
            f = 1.0 - amp[j] * _exp_neg(min(z, PRUNE_Z))
            prod[j] *= f if z < PRUNE_Z else 1.0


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


# --- visit counts ------------------------------------------------------------------------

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
            for p in range(n_pose):
                xp, yp = X[p, k0:k1], Y[p, k0:k1]
                for j in range(k1 - k0):
                    dx = xp[j] - mx
                    dy = yp[j] - my
                    row[j] += dx * dx + dy * dy < r2
    return out


def visit_counts_t(P, mean, sensing_range) -> np.ndarray:
    """In-range counts, objects first: (K, P, 2), (N, 2) -> (N, K)."""
    X, Y = _planes(P)
    return _visit_counts(X, Y, np.asarray(mean, dtype=float), float(sensing_range), _blocks(X.shape[1]))


def visit_counts(P, mean, sensing_range) -> np.ndarray:
    """In-range count per object of the poses of each row: (K, P, 2), (N, 2) -> (K, N)."""
    return visit_counts_t(P, mean, sensing_range).T


# --- closed-form avoid terms -------------------------------------------------------------

@njit(cache=True)
def _pa_reward(X, Y, mean, var, goal, p_obstacle, r_obj, r_goal, chunk, blocks):
    T, K = X.shape
    N = mean.shape[0]
    r2 = r_obj * r_obj
    out = np.zeros(K)
    for t in range(T):
        for k in range(K):
            gx, gy = X[t, k] - goal[0], Y[t, k] - goal[1]
            out[k] += gx * gx + gy * gy
    out *= -0.5 / (r_goal * r_goal)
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


# --- closed-form avoid terms, full covariances ------------------------------------------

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
    T, K = X.shape
    N = mean.shape[0]
    out = np.zeros(K)
    for t in range(T):
        for k in range(K):
            gx, gy = X[t, k] - goal[0], Y[t, k] - goal[1]
            out[k] += gx * gx + gy * gy
    out *= -0.5 / (r_goal * r_goal)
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


def log_avoid_terms(P, mean, var, p_obstacle, r_obj) -> np.ndarray:
    """Per-object closed-form log avoid summed over time: (K, A, T, 2) -> (K, A, N), a
    view of an (A, N, K) buffer."""
    X, Y = _planes(P)
    info = 1.0 / np.asarray(var, dtype=float)
    out = _log_avoid_terms(X, Y, np.asarray(mean, dtype=float), info, info[:, None], float(p_obstacle), float(r_obj),
                           _chunk(p_obstacle), _blocks(X.shape[2]))
    return out.transpose(2, 0, 1)


# --- exact (Gauss-Hermite) avoid terms ---------------------------------------------------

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


# --- the escort rewards, fused ---------------------------------------------------------



@njit(cache=True)
def _entropy_from_log(lp):
    """h(p) from log p, as :func:`escortopt.rewards.binary_entropy_from_log` (nats)."""
    lp = min(lp, 0.0)
    p = math.exp(lp)
    if p < 0.5:
        q, lq = 1.0 - p, math.log1p(-p)
    else:
        q = -math.expm1(lp)
        lq = math.log(q) if q > 0 else 0.0
    return -((p * lp if p > 0 else 0.0) + (q * lq if q > 0 else 0.0))


PAIRS = 256
"""(sample, object) pairs evaluated together by :func:`_own_pairs_delta` (its scratch)."""


@njit(cache=True)
def _pair_terms(XT, YT, boxes, a, mean, pi, pk, info_new, p_obstacle, r_obj, chunk):
    """Log-avoid terms (M,) of the M (object pi[m], PA sample pk[m]) pairs of PA a, under
    the information info_new (M,).

    The pairs are gathered, PAIRS at a time, into contiguous scratch (T, PAIRS) so that the
    factor loop runs over pairs; XT, YT (A, K, T) are the PA samples sample-major and
    boxes (A, K, 4) their bounding boxes (a pair past the pruning threshold on its box
    has a term of 0)."""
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
def _own_pairs_delta(XT, YT, boxes, mean, info_base, counts, w, terms_base, p_obstacle, r_obj, chunk, out):
    """out (A, K) += sum over the pairs (i, k) the own poses see (counts[i, k] > 0) of the
    change of PA sample k's term for object i from info_base (N, K) (terms terms_base
    (A, N, K)) to info_base + w counts."""
    pi, pk = _pairs_where(counts > 0)
    info_new = np.empty(pi.shape[0])
    for m in range(pi.shape[0]):
        info_new[m] = info_base[pi[m], pk[m]] + w * counts[pi[m], pk[m]]
    _pairs_delta(XT, YT, boxes, mean, pi, pk, info_new, terms_base, p_obstacle, r_obj, chunk, out)


@njit(cache=True)
def _pairs_delta(XT, YT, boxes, mean, pi, pk, info_new, terms_base, p_obstacle, r_obj, chunk, out):
    """out (A, K) += the change of PA sample pk[m]'s term for object pi[m] from terms_base
    (A, N, K) to its term under the information info_new[m], over the pairs m."""
    for a in range(XT.shape[0]):
        new = _pair_terms(XT, YT, boxes, a, mean, pi, pk, info_new, p_obstacle, r_obj, chunk)
        for m in range(pi.shape[0]):
            out[a, pk[m]] += new[m] - terms_base[a, pi[m], pk[m]]


MI_UCB_CODE, SI_CODE, SE_CODE = 0, 1, 2
"""The kernel codes of the methods the compiled rewards implement: literals here, not read
from :mod:`escortopt.methods` (numba's cache would not see a change there); a test checks
them against the methods' codes.  Every fused kernel branches on each and raises for any
other code."""

KERNEL_CODES = {"mi-ucb": MI_UCB_CODE, "si": SI_CODE, "se": SE_CODE}
"""The escort methods the compiled rewards implement, with their codes."""


def kernel_code(method: str) -> int:
    """The kernel code of escort method ``method``; a ValueError for a method the compiled
    rewards do not implement."""
    m = escort_method(method)
    if KERNEL_CODES.get(m.name) != m.code:
        raise not_implemented(m.name, "compiled", KERNEL_CODES)
    return m.code


@njit(cache=True)
def _method_reward(method, lp, lp_cur):
    """SI (SI_CODE) or SE (SE_CODE) per sample (K,) from the PA samples' predicted and
    current log avoid (A, K), summed over the PAs; any other code raises."""
    K = lp.shape[1]
    out = np.zeros(K)
    if method == SI_CODE:
        for a in range(lp.shape[0]):
            for k in range(K):
                out[k] += math.exp(lp[a, k]) - math.exp(lp_cur[a, k])
    elif method == SE_CODE:
        for a in range(lp.shape[0]):
            for k in range(K):
                out[k] += _entropy_from_log(lp_cur[a, k]) - _entropy_from_log(lp[a, k])
    else:
        raise ValueError("unknown escort method code (escortopt.kernels.KERNEL_CODES)")
    return out


@njit(cache=True)
def _base_terms(XT, YT, boxes, mean, info, info_base, terms_cur, p_obstacle, r_obj, chunk):
    """The terms (A, N, K) under info_base (N, K): terms_cur where the information is
    unchanged, recomputed for the other pairs."""
    out = terms_cur.copy()
    pi, pk = _pairs_where(info_base != info.reshape(-1, 1))
    info_new = np.empty(pi.shape[0])
    for m in range(pi.shape[0]):
        info_new[m] = info_base[pi[m], pk[m]]
    for a in range(XT.shape[0]):
        new = _pair_terms(XT, YT, boxes, a, mean, pi, pk, info_new, p_obstacle, r_obj, chunk)
        for m in range(pi.shape[0]):
            out[a, pi[m], pk[m]] = new[m]
    return out


@njit(cache=True)
def _escort_reward(method, OX, OY, mean, sensing_range, w, info, base_info, XT, YT, boxes, terms_base, lp_cur,
                   lp_base, p_obstacle, r_obj, chunk, blocks):
    """The escort reward (K,) of own positions (planes OX, OY (T, K)) over the objects the
    escort can reach (mean, info); base_info (N, K) is the information the others' samples
    predict, lp_base (A, K) the PA samples' log avoid under it (for MI-UCB, (1, K): the
    information gain it brings), terms_base (A, N, K) its terms, lp_cur (A, K) the current
    log avoid."""
    K = OX.shape[1]
    if method != MI_UCB_CODE and method != SI_CODE and method != SE_CODE:
        raise ValueError("unknown escort method code (escortopt.kernels.KERNEL_CODES)")
    counts = _visit_counts(OX, OY, mean, sensing_range, blocks)
    if method == MI_UCB_CODE:
        out = lp_base[0].copy()
        for i in range(counts.shape[0]):
            for k in range(K):
                if counts[i, k] > 0:
                    out[k] += math.log1p(w * counts[i, k] / base_info[i, k])
        return out
    lp = lp_base.copy()
    _own_pairs_delta(XT, YT, boxes, mean, base_info, counts, w, terms_base, p_obstacle, r_obj, chunk, lp)
    return _method_reward(method, lp, lp_cur)


# --- the detection-aware prediction, compiled (escortopt.prediction is its numpy reference) ---

@njit(cache=True)
def _phi_k(x, rule):
    """The normal cdf by linear interpolation in rule.phi_table (rule: a prediction.LookRule)."""
    table, lo = rule.phi_table, rule.phi_lo
    t = (min(max(x, lo), -lo) - lo) * rule.phi_scale
    i = min(int(t), table.shape[0] - 2)
    f = t - i
    return table[i] + f * (table[i + 1] - table[i])


@njit(cache=True)
def _mass_k(lo, hi, rule):
    return _phi_k(hi, rule) - _phi_k(lo, rule)


@njit(cache=True)
def _geometry_k(R, rule):
    """The quadratures' nodes for range R: half-disc along nodes, their half chords and
    weights; chord nodes and weights times the chord (6 each)."""
    gx, gw = rule.gl_x, rule.gl_w
    n = gx.shape[0]
    al, half, wa, xc, wc = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for g in range(n):
        al[g] = (gx[g] + 1.0) * 0.5 * R
        half[g] = math.sqrt(R * R - al[g] * al[g])
        wa[g] = gw[g] * 0.5 * R / math.sqrt(2.0 * math.pi)
        xc[g] = gx[g] * R
        wc[g] = gw[g] * R / math.sqrt(2.0 * math.pi) * 2.0 * math.sqrt(R * R - xc[g] * xc[g])
    return al, half, wa, xc, wc


@njit(cache=True)
def _half_disc_k(a, p, s, sign, al, half, wa, rule):
    out = 0.0
    for g in range(al.shape[0]):
        z = (sign * al[g] - a) / s
        out += wa[g] * math.exp(-0.5 * z * z) * _mass_k((-half[g] - p) / s, (half[g] - p) / s, rule)
    return out / s


@njit(cache=True)
def _chord_mean_k(p, s, xc, wc):
    out = 0.0
    for g in range(xc.shape[0]):
        z = (xc[g] - p) / s
        out += wc[g] * math.exp(-0.5 * z * z)
    return out / s


@njit(cache=True)
def _segments_k(X, Y):
    """Per sample k of the planes X, Y (T, K): segment unit vectors and lengths (T-1, K),
    each pose's arclength (T, K) and the bounding box (K, 4)."""
    T, K = X.shape
    ux, uy, ln = np.empty((max(T - 1, 1), K)), np.empty((max(T - 1, 1), K)), np.zeros((max(T - 1, 1), K))
    arc = np.zeros((T, K))
    box = np.empty((K, 4))
    for k in range(K):
        box[k, 0] = box[k, 1] = X[0, k]
        box[k, 2] = box[k, 3] = Y[0, k]
        for j in range(T - 1):
            sx, sy = X[j + 1, k] - X[j, k], Y[j + 1, k] - Y[j, k]
            length = math.hypot(sx, sy)
            if length > 1e-12:
                ux[j, k], uy[j, k] = sx / length, sy / length
            else:
                ux[j, k], uy[j, k] = 1.0, 0.0
            ln[j, k] = length
            arc[j + 1, k] = arc[j, k] + length
            box[k, 0], box[k, 1] = min(box[k, 0], X[j + 1, k]), max(box[k, 1], X[j + 1, k])
            box[k, 2], box[k, 3] = min(box[k, 2], Y[j + 1, k]), max(box[k, 3], Y[j + 1, k])
        if T == 1:
            ux[0, k], uy[0, k] = 1.0, 0.0
    return ux, uy, ln, arc, box


@njit(cache=True)
def _corridor_k(X, Y, ux, uy, ln, arc, k, mx, my, s, R, geo, rule):
    """(P_geom, looks) of object (mx, my, std s) for sample k of the planes X, Y (T, K)."""
    T = X.shape[0]
    if T == 1:
        a, p = mx - X[0, k], -(my - Y[0, k])
        dist, L, spacing = math.hypot(a, p), 0.0, 0.0
    else:
        best, a, p, bt, bj = np.inf, 0.0, 0.0, 0.0, 0
        for j in range(T - 1):
            vx, vy = ux[j, k], uy[j, k]
            ex, ey = mx - X[j, k], my - Y[j, k]
            al = ex * vx + ey * vy
            t = min(max(al, 0.0), ln[j, k])
            d2 = (ex - t * vx) ** 2 + (ey - t * vy) ** 2
            if d2 < best:
                best, a, p, bt, bj = d2, arc[j, k] + al, ex * vy - ey * vx, t, j
        L = arc[T - 1, k]
        dist, spacing = math.sqrt(best), L / (T - 1)
        if (bt >= ln[bj, k] and bj < T - 2) or (bt <= 0.0 and bj > 0):  # an interior vertex (see corridor)
            a, p = arc[bj, k] + bt, dist
    cut = R + rule.cut_std * s
    if dist > cut:
        return 0.0, 0.0
    across = _mass_k((-R - p) / s, (R - p) / s, rule)
    along = _mass_k(-a / s, (L - a) / s, rule)
    pg = along * across
    # a half disc farther than the cut from the mean holds nothing (its end pose is its centre)
    # and one the mean is CAP_STD std ahead of (behind, at the far end) holds below 1e-9
    al, half, wa, xc, wc = geo
    if math.hypot(mx - X[0, k], my - Y[0, k]) <= cut and a < rule.cap_std * s:
        pg += _half_disc_k(a, p, s, -1.0, al, half, wa, rule)
    if math.hypot(mx - X[T - 1, k], my - Y[T - 1, k]) <= cut and a - L > -rule.cap_std * s:
        pg += _half_disc_k(a - L, p, s, 1.0, al, half, wa, rule)
    pg = min(pg, 1.0)
    looks = along * _chord_mean_k(p, s, xc, wc) / spacing if spacing > 0.0 else 0.0
    return pg, min(max(looks, pg), T * pg)


@njit(cache=True)
def _escort_looks_k(X, Y, mean, std, R, p_D, rule, log_miss, detections, seen):
    """Add one escort's terms (planes X, Y (T, K)) to log_miss and detections (N, K), in
    place; seen (N, K) is set where the escort's term is not zero.  rule: the estimator's
    constants (a prediction.LookRule)."""
    K = X.shape[1]
    lq = math.log1p(-p_D) if p_D < 1.0 else 0.0
    ux, uy, ln, arc, box = _segments_k(X, Y)
    geo = _geometry_k(R, rule)
    for i in range(mean.shape[0]):
        mx, my, s = mean[i, 0], mean[i, 1], std[i]
        cut = R + rule.cut_std * s
        for k in range(K):
            dx = max(box[k, 0] - mx, 0.0, mx - box[k, 1])
            dy = max(box[k, 2] - my, 0.0, my - box[k, 3])
            if dx * dx + dy * dy > cut * cut:
                continue
            pg, looks = _corridor_k(X, Y, ux, uy, ln, arc, k, mx, my, s, R, geo, rule)
            if pg <= 0.0:
                continue
            pe = pg
            if p_D < 1.0:
                pe = pg * -math.expm1(looks / pg * lq)
            log_miss[i, k] += math.log1p(-min(pe, 1.0 - 1e-15))
            detections[i, k] += p_D * looks
            seen[i, k] = True


def looks_kernel(P: np.ndarray, mean: np.ndarray, std: np.ndarray, R: float, p_D: float = 1.0):
    """Compiled :func:`escortopt.prediction.escort_looks`, objects first: two (N, K) arrays."""
    X, Y = _planes(P)
    N, K = len(mean), X.shape[1]
    log_miss, det = np.zeros((N, K)), np.zeros((N, K))
    _escort_looks_k(X, Y, np.ascontiguousarray(mean, dtype=float), np.ascontiguousarray(std, dtype=float),
                    float(R), float(p_D), prediction.look_rule(), log_miss, det, np.zeros((N, K), np.bool_))
    return log_miss, det


@njit(cache=True)
def predicted_info_k(info, log_miss, detections, w, max_looks):
    """:func:`predicted_info` for one (object, sample): scalars."""
    if log_miss == 0.0:
        return info
    P = -math.expm1(log_miss)
    c = min(max(detections / P, 1.0), max_looks)
    ev = (1.0 - P) / info + P / (info + c * w)
    return 1.0 / ev


@njit(cache=True)
def _detection_reward(method, OX, OY, mean, std, sensing_range, p_D, rule, w, max_looks, info, base_lm, base_det,
                      base_info, XT, YT, boxes, terms_base, lp_cur, lp_base, p_obstacle, r_obj, chunk):
    """The escort reward (K,) with the detection-aware prediction: own positions (planes
    OX, OY (T, K)) add their terms (escortopt.prediction) to the others' sums base_lm,
    base_det (N, K); the pairs the own plan sees get the information 1 / E[v'] and their
    PA terms recomputed; the rest keep base_info (N, K) and terms_base (A, N, K)."""
    N, K = base_info.shape
    if method != MI_UCB_CODE and method != SI_CODE and method != SE_CODE:
        raise ValueError("unknown escort method code (escortopt.kernels.KERNEL_CODES)")
    lm, det = base_lm.copy(), base_det.copy()
    seen = np.zeros((N, K), np.bool_)
    _escort_looks_k(OX, OY, mean, std, sensing_range, p_D, rule, lm, det, seen)
    pi, pk = _pairs_where(seen)
    M = pi.shape[0]
    info_new = np.empty(M)
    for m in range(M):
        info_new[m] = predicted_info_k(info[pi[m]], lm[pi[m], pk[m]], det[pi[m], pk[m]], w, max_looks)
    if method == MI_UCB_CODE:
        out = lp_base[0].copy()
        for m in range(M):
            out[pk[m]] += math.log(info_new[m] / base_info[pi[m], pk[m]])
        return out
    lp = lp_base.copy()
    _pairs_delta(XT, YT, boxes, mean, pi, pk, info_new, terms_base, p_obstacle, r_obj, chunk, lp)
    return _method_reward(method, lp, lp_cur)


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


class EscortKernel:
    """The compiled escort reward against fixed PA samples and others' counts: the fast
    path of :class:`escortopt.rewards.EscortScorer` (closed-form estimator).

    Everything the own controls cannot change is computed here, once per set of joint
    samples: the current log avoid of the PA samples, and their log avoid under the
    information the others' samples predict (``base``).  A call then re-evaluates only
    the (sample, object) pairs the own poses see -- a third of them in the bench setting.

    ``reach = (x, y, radius)``, when given, bounds where the escort's own poses can be
    (its position and its speed times the horizon); objects farther than that plus the
    sensing range are never seen by it, so only their base terms enter, here.
    """

    def __init__(self, method, mean, info, pa_P, other_counts, sensing_range, noise_std, p_obstacle, r_obj,
                 reach=None):
        self.method = kernel_code(method)
        mean, info = np.asarray(mean, dtype=float), np.asarray(info, dtype=float)
        self.range, self.w = float(sensing_range), float(noise_std) ** -2
        self.p_obstacle, self.r_obj = float(p_obstacle), float(r_obj)
        K = pa_P.shape[0]
        self.blocks, self.chunk = _blocks(K), _chunk(p_obstacle)
        if reach is None:
            near = np.ones(len(info), dtype=bool)
        else:
            limit = (reach[2] + self.range) * (1 + 1e-9) + 1e-9  # (a margin for rounding)
            near = np.hypot(mean[:, 0] - reach[0], mean[:, 1] - reach[1]) < limit
        far = ~near
        counts = np.asarray(other_counts, dtype=float).T  # (N, K); no copy for the problem's view
        self.mean, self.info = np.ascontiguousarray(mean[near]), info[near]
        self.base_info = np.ascontiguousarray(self.info[:, None] + self.w * counts[near])  # (N_near, K)
        base_far = np.ascontiguousarray(info[far, None] + self.w * counts[far])
        self._fix_pa_samples(pa_P, mean, info, far, base_far)

    def _fix_pa_samples(self, pa_P, mean, info, far, base_far) -> None:
        """Everything the own controls cannot change, from the near objects (self.mean,
        self.info, self.base_info (N_near, K)) and the far ones (mean[far], info[far],
        base_far): the PA samples' planes and boxes, their current log avoid and their log
        avoid under base_info (for MI-UCB, the information gain the others bring)."""
        PX, PY = _planes(pa_P)
        self.XT, self.YT = np.ascontiguousarray(PX.transpose(0, 2, 1)), np.ascontiguousarray(PY.transpose(0, 2, 1))
        self.boxes = _sample_boxes(PX, PY)
        if self.method == MI_UCB_CODE:
            self.terms_base, self.lp_cur = np.zeros((0, 0, 0)), np.zeros((0, 0))
            gain = np.log(self.base_info / self.info[:, None]).sum(0) + np.log(base_far / info[far, None]).sum(0)
            self.lp_base = gain[None, :]
            return
        blocks, chunk, p_o, r_o = self.blocks, self.chunk, self.p_obstacle, self.r_obj
        mean_far, info_far = np.ascontiguousarray(mean[far]), info[far]
        terms_cur = _log_avoid_terms(PX, PY, self.mean, self.info, self.info[:, None], p_o, r_o, chunk, blocks)
        self.lp_cur = terms_cur.sum(1) + _log_avoid_terms(PX, PY, mean_far, info_far, info_far[:, None], p_o, r_o,
                                                          chunk, blocks, True)[:, 0]
        self.terms_base = _base_terms(self.XT, self.YT, self.boxes, self.mean, self.info, self.base_info, terms_cur,
                                      p_o, r_o, chunk)
        self.lp_base = self.terms_base.sum(1) + _log_avoid_terms(PX, PY, mean_far, info_far, base_far, p_o, r_o,
                                                                 chunk, blocks, True)[:, 0]

    def __call__(self, own_P) -> np.ndarray:
        OX, OY = _planes(own_P)
        return _escort_reward(self.method, OX, OY, self.mean, self.range, self.w, self.info, self.base_info, self.XT,
                              self.YT, self.boxes, self.terms_base, self.lp_cur, self.lp_base, self.p_obstacle,
                              self.r_obj, self.chunk, self.blocks)


class DetectionKernel(EscortKernel):
    """:class:`EscortKernel` (whose fixed part it shares) with the detection-aware prediction (planner.prediction =
    'detection', :mod:`escortopt.prediction`): the others' per-(object, sample) sums
    ``log_miss``, ``detections`` (N, K) are fixed here, with the PA samples' terms under
    the information they alone predict; a call adds the own plan's terms and recomputes
    the pairs it sees.  ``std`` (N,) is the belief's isotropic-equivalent std;
    ``max_looks`` every escort pose planned.  ``reach`` as for EscortKernel: objects
    farther than reach + R + CUT_STD std are never seen by the own plan."""

    def __init__(self, method, mean, info, std, pa_P, others_lm, others_det, sensing_range, noise_std, p_D,
                 max_looks, p_obstacle, r_obj, reach=None):
        self.method = kernel_code(method)
        mean, info, std = (np.asarray(x, dtype=float) for x in (mean, info, std))
        self.range, self.w, self.noise_std = float(sensing_range), float(noise_std) ** -2, float(noise_std)
        self.p_D, self.max_looks = float(p_D), float(max_looks)
        self.rule = prediction.look_rule()
        self.p_obstacle, self.r_obj = float(p_obstacle), float(r_obj)
        K = pa_P.shape[0]
        self.blocks, self.chunk = _blocks(K), _chunk(p_obstacle)
        if reach is None:
            near = np.ones(len(info), dtype=bool)
        else:
            limit = (reach[2] + self.range + self.rule.cut_std * std) * (1 + 1e-9) + 1e-9
            near = np.hypot(mean[:, 0] - reach[0], mean[:, 1] - reach[1]) < limit
        far = ~near
        lm, det = np.asarray(others_lm, dtype=float), np.asarray(others_det, dtype=float)  # (N, K)
        base_all = prediction.predicted_info(info, lm.T, det.T, self.noise_std, self.max_looks).T  # (N, K)
        self.mean, self.info, self.std = np.ascontiguousarray(mean[near]), info[near], std[near]
        self.base_lm, self.base_det = np.ascontiguousarray(lm[near]), np.ascontiguousarray(det[near])
        self.base_info = np.ascontiguousarray(base_all[near])
        base_far = np.ascontiguousarray(base_all[far])
        self._fix_pa_samples(pa_P, mean, info, far, base_far)

    def __call__(self, own_P) -> np.ndarray:
        OX, OY = _planes(own_P)
        return _detection_reward(self.method, OX, OY, self.mean, self.std, self.range, self.p_D, self.rule,
                                 self.w, self.max_looks, self.info, self.base_lm, self.base_det, self.base_info,
                                 self.XT, self.YT, self.boxes, self.terms_base, self.lp_cur, self.lp_base,
                                 self.p_obstacle, self.r_obj, self.chunk)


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

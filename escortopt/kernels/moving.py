"""Compiled moving-object kernels (docs/model.md, Moving objects): the PA's reward on a
moving belief, the looks against the moving means, and the escorts' forward-backward
prediction fused with the avoid terms it changes (the numpy reference:
:mod:`escortopt.motion`).  The same vectorisable exp, products and pruning as the static
terms of :mod:`escortopt.kernels.avoid` (four factors a pass); the smoother runs over lanes,
an object's (sample, object) pairs that look, 64 at a time, gathered into contiguous
scratch.  Every result is bit for bit that of the reference copy in
``tests/test_moving_kernels.py``.

Self-contained: its compiled functions call only compiled functions of this file (numba's
cache checks a function against its own file only), so the few primitives it shares with
:mod:`escortopt.kernels.avoid` (the exp, the factor, the flush, the boxes, log P_reach and
their constants) are copies of that file's, the same code (``tests/test_kernels.py`` checks
that they are and that they give the same bits); it imports only avoid's plain Python
helpers (:func:`~escortopt.kernels.avoid._chunk`, :func:`~escortopt.kernels.avoid._blocks`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import credit as credit_model
from .avoid import _blocks, _chunk
from .layout import _planes

# --- copies of escortopt/kernels/avoid.py's primitives (the same code) ---------------------

PRUNE_Z = 40.0
"""Avoid terms whose exponent is below -PRUNE_Z are skipped (each < 4.3e-18)."""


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


@njit(fastmath=_SIMD, cache=True, inline="always")
def _factor(x, y, mx, my, amp, inv):
    """One avoid factor 1 - amp exp(-d^2 inv), d the distance from (x, y) to (mx, my); 1
    past the pruning threshold."""
    dx = x - mx
    dy = y - my
    z = (dx * dx + dy * dy) * inv
    f = 1.0 - amp * _exp_neg(min(z, PRUNE_Z))
    return f if z < PRUNE_Z else 1.0


@njit(cache=True)
def _flush(prod, acc):
    """acc += log(prod); prod = 1 (elementwise)."""
    for j in range(prod.shape[0]):
        acc[j] += math.log(prod[j])
        prod[j] = 1.0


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


# --- moving objects ------------------------------------------------------------------------

@njit(fastmath=_SIMD, cache=True)
def _mul_factors_steps(X, Y, k0, ts, mx, my, amp, inv, s0, s1, prod):
    """prod[j] *= prod over the terms u in [s0, s1) of (1 - amp[u] exp(-d^2 inv[u])), d the
    distance of sample k0 + j at step ts[u] of the planes X, Y (T, K) to (mx[u], my[u]); terms
    past the pruning threshold left out.  Four terms a pass, as
    :func:`escortopt.kernels.avoid._mul_factors`, the product still taken one term at a time
    in their order (bit for bit the loop of one term a pass)."""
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
samples, not per block, so that the lanes are full (the grouping changes no
result: each lane's smoothing and terms are its own)."""


@njit(fastmath=_SIMD, cache=True, error_model="numpy")
def _smooth_lanes(nn, m, c0, dt, q, noise_var, pred, filt, s, back, backward, ou, step):
    """The forward-backward pass (docs/model.md, Moving objects) on m lanes at once: nn (T, >= m) looks per step,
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
    invariants LLVM regroups ``kp * pp`` as ``w * (pp * pp)`` and rounds differently.

    ``ou``: the integrated Ornstein-Uhlenbeck model's step ``step`` = (f01, f11, q00, q01,
    q11) (:func:`escortopt.motion.ou_transition`) in place of the constant-velocity one of
    (dt, q), whose loops are kept apart, as they were."""
    T = nn.shape[0]
    P0, P1, P2, F0, F1, F2 = pred[0], pred[1], pred[2], filt[0], filt[1], filt[2]
    qa, qb, qc = q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt
    f01, f11, q00, q01, q11 = step[0], step[1], step[2], step[3], step[4]
    first, last = T, -1
    for t in range(T):
        for c in range(m):
            if nn[t, c] > 0:
                first = min(first, t)
                last = max(last, t)
    # the shared prefix: the track's C, predicted without looks
    pp, pv, vv = c0[0], c0[1], c0[2]
    for t in range(first):
        if ou:
            pp, pv, vv = (pp + 2.0 * f01 * pv + f01 * f01 * vv + q00, f11 * pv + f01 * f11 * vv + q01,
                          f11 * f11 * vv + q11)
        else:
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
        if ou:
            _ou_step(f0, f1, f2, p0, p1, p2, r0, r1, r2, nt, m, step, noise_var)
            continue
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
            if ou:
                g = _rts_gain_ou(f0[c], f1[c], f2[c], p0[c], p1[c], p2[c], f01, f11)
            else:
                g = _rts_gain(f0[c], f1[c], f2[c], p0[c], p1[c], p2[c], dt)
            a, b, d = _rts_apply(g, f0[c], f1[c], f2[c], p0[c], p1[c], p2[c], sp[c], sv[c], sw[c])
            sp[c], sv[c], sw[c] = a, b, d
            st[c] = a
    for t in range(first - 1, -1, -1):  # before the first look the gain is the same for every lane
        if ou:
            g = _rts_gain_ou(F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0], P2[t + 1, 0], f01, f11)
        else:
            g = _rts_gain(F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0], P2[t + 1, 0], dt)
        fpp, fpv, fvv, ppp, ppv, pvv, st = F0[t, 0], F1[t, 0], F2[t, 0], P0[t + 1, 0], P1[t + 1, 0], P2[t + 1, 0], s[t]
        for c in range(m):
            a, b, d = _rts_apply(g, fpp, fpv, fvv, ppp, ppv, pvv, sp[c], sv[c], sw[c])
            sp[c], sv[c], sw[c] = a, b, d
            st[c] = a


@njit(fastmath=_SIMD, cache=True, error_model="numpy")
def _ou_step(f0, f1, f2, p0, p1, p2, r0, r1, r2, nt, m, step, noise_var):
    """One forward step on m lanes for the integrated Ornstein-Uhlenbeck step (f01, f11, q00,
    q01, q11): the predicted C (p..) from the filtered one (f..), then the update with the
    looks nt into r.. (the gain as :func:`_smooth_lanes` writes it)."""
    f01, f11, q00, q01, q11 = step[0], step[1], step[2], step[3], step[4]
    for c in range(m):
        fp, fv, fw = f0[c], f1[c], f2[c]
        pp = fp + 2.0 * f01 * fv + f01 * f01 * fw + q00
        pv = f11 * fv + f01 * f11 * fw + q01
        vv = f11 * f11 * fw + q11
        p0[c], p1[c], p2[c] = pp, pv, vv
        n = nt[c]
        w = n / (n * pp + noise_var)
        kp, kv = w * pp, w * pv
        r0[c] = pp - kp * pp
        r1[c] = pv - kp * pv
        r2[c] = vv - kv * pv


@njit(fastmath=_SIMD, cache=True, inline="always", error_model="numpy")
def _rts_gain_ou(fpp, fpv, fvv, ppp, ppv, pvv, f01, f11):
    """:func:`_rts_gain` with F1 = [[1, f01], [0, f11]] (the Ornstein-Uhlenbeck step)."""
    idet = 1.0 / (ppp * pvv - ppv * ppv)
    a00, a01, a10, a11 = fpp + f01 * fpv, f11 * fpv, fpv + f01 * fvv, f11 * fvv
    return ((a00 * pvv - a01 * ppv) * idet, (a01 * ppp - a00 * ppv) * idet,
            (a10 * pvv - a11 * ppv) * idet, (a11 * ppp - a10 * ppv) * idet)


@njit(fastmath=_SIMD, cache=True)
def _lead_lanes(s, filt, m, lead, ahead, var_t, i):
    """Causal credit's lead on m lanes: s[t] = the filtered C at t - lead (filt (3, T, >= m))
    predicted lead steps on by ``ahead`` (f01, f11, q00, q01, q11); s[t] for t < lead the
    track's variance var_t[t, i] (no look comes lead steps before)."""
    f01, q00 = ahead[0], ahead[2]
    F0, F1, F2 = filt[0], filt[1], filt[2]
    T = s.shape[0]
    for t in range(T - 1, lead - 1, -1):
        u = t - lead
        for c in range(m):
            s[t, c] = F0[u, c] + 2.0 * f01 * F1[u, c] + f01 * f01 * F2[u, c] + q00
    for t in range(min(lead, T)):
        for c in range(m):
            s[t, c] = var_t[t, i]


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
    the pruning threshold left out): four steps a pass, as
    :func:`escortopt.kernels.avoid._mul_factors`, each lane's product still taken in the
    order of t."""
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
                 base_gain, want_avoid, want_gain, chunk, own, lead, ahead, ou, step):
    """The escorts' prediction on a moving belief for every (sample, object) pair that looks:
    XT, YT (A, K, T): the PA samples' positions, sample-major (:func:`moving_pa_positions`).
    own (True) -- the pairs the own poses OX, OY (T, K) look at, on top of the mates' looks
    mates (N, T, K), as the change (A, K), (K,) against base (A, N, K) and base_gain (N, K);
    own False -- the pairs the mates look at alone, as base and base_gain themselves (written
    in place, and the returned changes are zero).  Without want_avoid the log avoid (and the
    smoother's backward pass, which only it needs) is left out, without want_gain the
    information gain: those outputs are then not written.  lead >= 0: causal credit
    (:mod:`escortopt.credit`), the filtered variance with that lead (ahead: the lead's
    transition (f01, f11, q00, q01, q11)), in place of the smoothed one (lead < 0).  ou:
    the belief's model is the integrated Ornstein-Uhlenbeck one, its step ``step``.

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
            _smooth_lanes(nn, mp, C[i], dt, q, noise_var, pred, filt, s, back, want_avoid and lead < 0, ou, step)
            if lead > 0:
                _lead_lanes(s, filt, mp, lead, ahead, var_t, i)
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


def _credit(tr, credit, lead):
    """_moving_pass's (lead, ahead, ou, step): lead -1 for the smoothed credit; the model's
    step (its Ornstein-Uhlenbeck one where ``tr.a`` > 0)."""
    ou = tr.a != 0.0
    step = np.array(credit_model.transition(tr.dt, tr.q, tr.a)) if ou else np.zeros(5)
    if credit != "causal":
        return -1, np.zeros(5), ou, step
    return int(lead), np.array(credit_model.transition(lead * tr.dt, tr.q, tr.a)), ou, step


def moving_base(mates_nt, pa_P, tr, noise_var, p_obstacle, r_obj, want_avoid=True, want_gain=True, pa_xy=None,
                credit="smoothed", lead=0):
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
                 float(p_obstacle), float(r_obj), base, gain, bool(want_avoid), bool(want_gain), chunk, False,
                 *_credit(tr, credit, lead))
    return cur, base, gain


def escort_moving(own_P, mates_nt, pa_P, tr, noise_var, sensing_range, p_obstacle, r_obj, base_terms, base_gain,
                  want_avoid=True, want_gain=True, pa_xy=None, credit="smoothed", lead=0):
    """Compiled: the change against :func:`moving_base` of the PA samples' log avoid (A, K)
    and of the information gain (K,) that the own planned positions (K, T, 2) add (zeros
    for the one not wanted).  pa_xy: :func:`moving_pa_positions` of pa_P (None: made here)."""
    OX, OY = _planes(own_P)
    XT, YT = moving_pa_positions(pa_P) if pa_xy is None else pa_xy
    return _moving_pass(OX, OY, mates_nt, XT, YT, tr.mean, tr.var, tr.C, tr.dt, tr.q, float(noise_var),
                        float(sensing_range) ** 2, float(p_obstacle), float(r_obj), base_terms, base_gain,
                        bool(want_avoid), bool(want_gain), _chunk(p_obstacle), True, *_credit(tr, credit, lead))

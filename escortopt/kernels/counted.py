"""Compiled twins of :mod:`escortopt.credit` for a PA that counts on its escorts
(docs/model.md, When information arrives): the causal variance of many (sample, object)
pairs at once (plain loops), and the PA's time-indexed avoid term with a variance per
sample (a vectorised product per step, its exp the polynomial of the other kernels): they
agree with the numpy reference to 1e-12 (``tests/test_credit.py``).  Self-contained: its compiled functions call
only compiled functions of this file (numba's cache checks a function against its own file)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

PRUNE_Z = 40.0
"""Avoid terms whose exponent is below -PRUNE_Z are left out (each < 4.3e-18)."""


@njit(cache=True)
def _causal_pairs(C, counts, step, ahead, noise_var, lead, track_var, out):
    """out[m, t] = the causal position variance of pair m at step t (C (M, 3) now, counts
    (M, T) looks, step / ahead the one-step and lead-step transitions (f01, f11, q00, q01,
    q11), track_var (M, T) the prediction without a look, kept for t < lead)."""
    M, T = counts.shape
    f01, f11, q00, q01, q11 = step[0], step[1], step[2], step[3], step[4]
    a01, a00 = ahead[0], ahead[2]  # (the lead's f11 does not enter the position variance)
    filt = np.empty((T, 3))
    for m in range(M):
        pp, pv, vv = C[m, 0], C[m, 1], C[m, 2]
        for t in range(T - lead):
            pp, pv, vv = (pp + 2.0 * f01 * pv + f01 * f01 * vv + q00, f11 * pv + f01 * f11 * vv + q01,
                          f11 * f11 * vv + q11)
            n = counts[m, t]
            if n > 0:
                S = pp + noise_var / n
                kp, kv = pp / S, pv / S
                pp, pv, vv = pp - kp * pp, pv - kp * pv, vv - kv * pv
            filt[t, 0], filt[t, 1], filt[t, 2] = pp, pv, vv
        for t in range(T):
            if t < lead:
                out[m, t] = track_var[m, t]
            elif lead == 0:
                out[m, t] = filt[t, 0]
            else:
                u = t - lead
                out[m, t] = filt[u, 0] + 2.0 * a01 * filt[u, 1] + a01 * a01 * filt[u, 2] + a00


def causal_pairs(C, counts, step, ahead, noise_var, lead, track_var) -> np.ndarray:
    """:func:`escortopt.credit.causal_variance` of M pairs, compiled: C (M, 3), counts (M, T),
    track_var (M, T) -> (M, T)."""
    counts = np.ascontiguousarray(counts, dtype=float)
    out = np.empty(counts.shape)
    _causal_pairs(np.ascontiguousarray(C, dtype=float), counts, np.asarray(step, float), np.asarray(ahead, float),
                  float(noise_var), int(lead), np.ascontiguousarray(track_var, dtype=float), out)
    return out


@njit(fastmath={"reassoc", "contract"}, cache=True, error_model="numpy")
def _avoid_per_sample(P, mean_t, var, p_obstacle, r2, coef, centre, chunk, out):
    """out[k] = sum over t of log prod over i of (1 - P_O r^2 / b exp(-z)), z = d^2 / (2 b),
    b = r^2 + var[k, t, i]: each step's product over the objects in one vectorised loop
    (exp(-z) by the degree-10 polynomial of :func:`escortopt.kernels.moving._exp_neg` on z
    clamped to PRUNE_Z, past which a factor rounds to 1), its log taken every ``chunk``
    objects (:func:`escortopt.kernels.avoid._chunk`: before the product can underflow).
    numpy's error model (b >= r^2 > 0), so that the object loop with its division vectorises."""
    K, T = P.shape[0], P.shape[1]
    N = mean_t.shape[1]
    shared = var.shape[0] == 1
    c0, c1, c2, c3, c4, c5 = coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]
    c6, c7, c8, c9, c10 = coef[6], coef[7], coef[8], coef[9], coef[10]
    mx, my = np.empty((T, N)), np.empty((T, N))
    for t in range(T):
        for i in range(N):
            mx[t, i], my[t, i] = mean_t[t, i, 0], mean_t[t, i, 1]
    for k in range(K):
        v = var[0] if shared else var[k]
        acc = 0.0
        for t in range(T):
            x, y = P[k, t, 0], P[k, t, 1]
            mxt, myt, vt = mx[t], my[t], v[t]
            for i0 in range(0, N, chunk):
                prod = 1.0
                for i in range(i0, min(N, i0 + chunk)):
                    dx, dy = x - mxt[i], y - myt[i]
                    b = r2 + vt[i]
                    z = min(0.5 * (dx * dx + dy * dy) / b, PRUNE_Z)
                    d = z * (1.0 / 64.0) - 0.3125
                    e = ((((((((((c10 * d + c9) * d + c8) * d + c7) * d + c6) * d + c5) * d + c4) * d + c3) * d
                            + c2) * d + c1) * d + c0) * centre
                    e *= e
                    e *= e
                    e *= e
                    e *= e
                    e *= e
                    e *= e
                    prod *= 1.0 - p_obstacle * (r2 / b) * e
                acc += math.log(prod)
        out[k] = acc


_EXP = None
"""The polynomial's coefficients, made once (:func:`escortopt.kernels.avoid._exp_coefficients`)."""


def avoid_per_sample(P, mean_t, var, p_obstacle, r_obj) -> np.ndarray:
    """sum_t sum_i log E[P_avoid] of positions P (K, T, 2) against the means mean_t (T, N, 2)
    with a variance per sample var (K or 1, T, N) -> (K,) (:func:`escortopt.motion.moving_avoid_terms`
    summed; to 1e-12 relative for the problem sizes of the tests)."""
    from .avoid import _chunk, _exp_coefficients  # (plain Python: passed as arguments, never compiled globals)

    global _EXP
    if _EXP is None:
        _EXP = np.array(_exp_coefficients())
    P = np.ascontiguousarray(P, dtype=float)
    out = np.empty(P.shape[0])
    _avoid_per_sample(P, np.ascontiguousarray(mean_t, dtype=float), np.ascontiguousarray(var, dtype=float),
                      float(p_obstacle), float(r_obj) ** 2, _EXP, math.exp(-0.3125), _chunk(p_obstacle), out)
    return out

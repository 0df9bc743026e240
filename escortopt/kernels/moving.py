"""Moving objects, compiled: the PA's reward on a moving belief, the planned looks against
the moving means, and the escorts' forward-backward predicted variance fused with the avoid
terms it changes.  The numpy reference is :mod:`escortopt.motion`; ``tests/test_motion.py``
checks agreement to 1e-9.

Self-contained (numba's cache checks a function against its own file only): the filter
step and the smoother step are repeated here from :mod:`escortopt.motion` as scalar code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _pa_moving(P, mean_t, var_t, goal, p_obstacle, r_obj, r_goal):
    K, T = P.shape[0], P.shape[1]
    N = mean_t.shape[1]
    r2 = r_obj * r_obj
    out = np.zeros(K)
    for k in range(K):
        acc = 0.0
        for t in range(T):
            x, y = P[k, t, 0], P[k, t, 1]
            for i in range(N):
                b = r2 + var_t[t, i]
                dx, dy = x - mean_t[t, i, 0], y - mean_t[t, i, 1]
                acc += math.log1p(-p_obstacle * (r2 / b) * math.exp(-0.5 * (dx * dx + dy * dy) / b))
            gx, gy = x - goal[0], y - goal[1]
            acc -= 0.5 * (gx * gx + gy * gy) / (r_goal * r_goal)
        out[k] = acc
    return out


def pa_reward_moving(P, tr, goal, p_obstacle, r_obj, r_goal):
    """:func:`escortopt.motion.pa_reward_moving`, compiled: P (K, T, 2) -> (K,)."""
    return _pa_moving(np.ascontiguousarray(P, dtype=np.float64), tr.mean, tr.var,
                      np.asarray(goal, dtype=np.float64), float(p_obstacle), float(r_obj), float(r_goal))


@njit(cache=True)
def _look_counts(P, mean_t, R2):
    K, T = P.shape[0], P.shape[1]
    N = mean_t.shape[1]
    out = np.zeros((K, T, N))
    for k in range(K):
        for t in range(T):
            x, y = P[k, t, 0], P[k, t, 1]
            for i in range(N):
                dx, dy = x - mean_t[t, i, 0], y - mean_t[t, i, 1]
                if dx * dx + dy * dy < R2:
                    out[k, t, i] = 1.0
    return out


def look_counts(P, mean_t, sensing_range):
    """:func:`escortopt.motion.look_counts`, compiled: P (K, T, 2) -> (K, T, N)."""
    return _look_counts(np.ascontiguousarray(P, dtype=np.float64), mean_t, float(sensing_range) ** 2)


@njit(cache=True)
def _smooth(c0pp, c0pv, c0vv, n, dt, q, noise_var, pred, filt, out):
    """Forward filter and backward RTS pass of one pair: n (T,) looks per step; pred, filt
    (T, 3) scratch; out (T,) the smoothed position variance."""
    T = n.shape[0]
    pp, pv, vv = c0pp, c0pv, c0vv
    qa, qb, qc = q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt
    for t in range(T):
        pp, pv, vv = pp + 2.0 * dt * pv + dt * dt * vv + qa, pv + dt * vv + qb, vv + qc
        pred[t, 0], pred[t, 1], pred[t, 2] = pp, pv, vv
        if n[t] > 0:
            S = pp + noise_var / n[t]
            kp, kv = pp / S, pv / S
            pp, pv, vv = pp - kp * pp, pv - kp * pv, vv - kv * pv
        filt[t, 0], filt[t, 1], filt[t, 2] = pp, pv, vv
    spp, spv, svv = pp, pv, vv
    out[T - 1] = spp
    for t in range(T - 2, -1, -1):
        fpp, fpv, fvv = filt[t, 0], filt[t, 1], filt[t, 2]
        ppp, ppv, pvv = pred[t + 1, 0], pred[t + 1, 1], pred[t + 1, 2]
        det = ppp * pvv - ppv * ppv
        a00, a01, a10, a11 = fpp + dt * fpv, fpv, fpv + dt * fvv, fvv
        g00 = (a00 * pvv - a01 * ppv) / det
        g01 = (a01 * ppp - a00 * ppv) / det
        g10 = (a10 * pvv - a11 * ppv) / det
        g11 = (a11 * ppp - a10 * ppv) / det
        d00, d01, d11 = spp - ppp, spv - ppv, svv - pvv
        h00, h01 = g00 * d00 + g01 * d01, g00 * d01 + g01 * d11
        h10, h11 = g10 * d00 + g11 * d01, g10 * d01 + g11 * d11
        spp, spv, svv = fpp + h00 * g00 + h01 * g01, fpv + h00 * g10 + h01 * g11, fvv + h10 * g10 + h11 * g11
        out[t] = spp


@njit(cache=True)
def _escort_moving(own, mates, paP, mean_t, var_t, C, dt, q, noise_var, R2, p_obstacle, r_obj, terms_cur,
                   want_avoid):
    """Per sample k: the own looks against the moving means plus the mates' counts; for each
    object seen, the smoothed variance, and (want_avoid) the PA samples' log avoid change
    (K, A) and the end-of-horizon information gain (K,)."""
    K, T = own.shape[0], own.shape[1]
    N = mean_t.shape[1]
    A = paP.shape[1]
    r2 = r_obj * r_obj
    d_lp = np.zeros((K, A))
    gain = np.zeros(K)
    n = np.zeros(T)
    pred, filt, s = np.zeros((T, 3)), np.zeros((T, 3)), np.zeros(T)
    for k in range(K):
        for i in range(N):
            seen = False
            for t in range(T):
                dx, dy = own[k, t, 0] - mean_t[t, i, 0], own[k, t, 1] - mean_t[t, i, 1]
                n[t] = mates[k, t, i] + (1.0 if dx * dx + dy * dy < R2 else 0.0)
                if n[t] > 0:
                    seen = True
            if not seen:
                continue
            _smooth(C[i, 0], C[i, 1], C[i, 2], n, dt, q, noise_var, pred, filt, s)
            gain[k] += math.log(var_t[T - 1, i] / s[T - 1])
            if want_avoid:
                for a in range(A):
                    acc = 0.0
                    for t in range(T):
                        b = r2 + s[t]
                        dx, dy = paP[k, a, t, 0] - mean_t[t, i, 0], paP[k, a, t, 1] - mean_t[t, i, 1]
                        acc += math.log1p(-p_obstacle * (r2 / b) * math.exp(-0.5 * (dx * dx + dy * dy) / b))
                    d_lp[k, a] += acc - terms_cur[k, a, i]
    return d_lp, gain


def escort_moving(own_P, mates_counts, pa_P, tr, noise_var, sensing_range, p_obstacle, r_obj, terms_cur,
                  want_avoid=True):
    """The escorts' prediction on a moving belief, compiled: (delta log avoid (K, A), gain (K,))
    of the own planned positions (K, T, 2) on top of the mates' look counts (K, T, N), for the PA
    samples pa_P (K, A, T, 2) whose current per-object terms are terms_cur (K, A, N)."""
    return _escort_moving(np.ascontiguousarray(own_P, dtype=np.float64), mates_counts,
                          np.ascontiguousarray(pa_P, dtype=np.float64), tr.mean, tr.var, tr.C, tr.dt, tr.q,
                          float(noise_var), float(sensing_range) ** 2, float(p_obstacle), float(r_obj), terms_cur,
                          bool(want_avoid))

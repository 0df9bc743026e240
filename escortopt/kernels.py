"""Compiled (numba) kernels for the sampler's hot path.

They compute exactly what the numpy functions of :mod:`escortopt.dynamics`,
:mod:`escortopt.belief` and :mod:`escortopt.satisfaction` compute -- those stay the
reference, and ``tests/test_kernels.py`` checks agreement to 1e-9 -- but in one fused
pass with no temporary arrays.  Two things make them cheaper than the reference:

**Products, not sums of logs.** The avoid factors are multiplied and the logarithm taken
once per product (each factor is at least ``1 - P_O``; the product is flushed into the
log sum before it can underflow), so a term costs one ``exp`` instead of ``exp`` and
``log1p``.

**Pruning bound.** A closed-form avoid term is ``log1p(-a exp(-z))`` with ``a < 1`` and
``z = d^2 / (2 (r_O^2 + s^2))``.  A term with ``z > PRUNE_Z = 40`` is skipped; its
magnitude is below ``exp(-40) / (1 - P_O exp(-40)) < 4.3e-18``, so a trajectory of T steps
among N objects changes by less than ``T * N * 4.3e-18`` (1.7e-15 for T = N = 20).

**Culling far objects.** Each sample trajectory's bounding box is computed once; an
object whose distance to the box already puts every term past the pruning threshold (or
every pose out of sensing range) is skipped without visiting the trajectory.  It would
have contributed exactly nothing, so the results are bit-for-bit those of the full loop;
it only saves the work, which matters with many objects.

Shapes follow the numpy functions: positions ``(K, T, 2)`` or ``(K, A, T, 2)``, means
``(N, 2)``.  Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

PRUNE_Z = 40.0
"""Avoid terms whose exponent is below -PRUNE_Z are skipped (each < 4.3e-18)."""


@njit(cache=True)
def rollout_positions(x0, U, v, dt, u_max):
    """Positions (K, T, 2) after each of the T controls of every row of U (K, T)."""
    K, T = U.shape
    out = np.empty((K, T, 2))
    for k in range(K):
        x, y, th = x0[0], x0[1], x0[2]
        for t in range(T):
            u = min(max(U[k, t], -u_max), u_max)
            a = 0.5 * u * dt
            s = v * dt * (math.sin(a) / a if abs(a) > 1e-8 else 1.0 - a * a / 6.0)
            x += s * math.cos(th + a)
            y += s * math.sin(th + a)
            th += u * dt
            out[k, t, 0] = x
            out[k, t, 1] = y
    return out


@njit(cache=True)
def _box(Q):
    """Bounding box (xmin, xmax, ymin, ymax) of the positions Q (T, 2)."""
    x0 = x1 = Q[0, 0]
    y0 = y1 = Q[0, 1]
    for t in range(1, Q.shape[0]):
        x, y = Q[t, 0], Q[t, 1]
        x0, x1, y0, y1 = min(x0, x), max(x1, x), min(y0, y), max(y1, y)
    return x0, x1, y0, y1


@njit(cache=True)
def _boxes_2d(P):
    """Bounding boxes (K, 4) of every row P[k] of P (K, T, 2)."""
    out = np.empty((P.shape[0], 4))
    for k in range(P.shape[0]):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = _box(P[k])
    return out


@njit(cache=True)
def _boxes(P):
    """Bounding boxes (K, A, 4) of every trajectory P[k, a] of P (K, A, T, 2)."""
    K, A = P.shape[0], P.shape[1]
    out = np.empty((K, A, 4))
    for k in range(K):
        for a in range(A):
            out[k, a, 0], out[k, a, 1], out[k, a, 2], out[k, a, 3] = _box(P[k, a])
    return out


@njit(cache=True)
def _box_d2(box, mx, my):
    """Squared distance from (mx, my) to the box: a lower bound on every position's."""
    dx = max(box[0] - mx, 0.0, mx - box[1])
    dy = max(box[2] - my, 0.0, my - box[3])
    return dx * dx + dy * dy


@njit(cache=True)
def visit_counts(P, mean, sensing_range):
    """In-range count per object of the P poses of each row: (K, P, 2), (N, 2) -> (K, N)."""
    K, n_pose = P.shape[0], P.shape[1]
    N = mean.shape[0]
    r2 = sensing_range * sensing_range
    boxes = _boxes_2d(P)
    out = np.zeros((K, N))
    for k in range(K):
        for i in range(N):
            if _box_d2(boxes[k], mean[i, 0], mean[i, 1]) >= r2:
                continue  # no pose can be in range
            for p in range(n_pose):
                dx = P[k, p, 0] - mean[i, 0]
                dy = P[k, p, 1] - mean[i, 1]
                if dx * dx + dy * dy < r2:
                    out[k, i] += 1.0
    return out


FLUSH = 1e-250
"""A running product of avoid factors below this is moved into the log sum."""


@njit(cache=True)
def _object_sum(P, k, a, mx, my, amp, inv, box):
    """sum_t log(1 - amp exp(-d_t^2 inv)) over the T positions P[k, a], pruned; box is
    their bounding box (the object is skipped when it is past the threshold everywhere)."""
    if _box_d2(box, mx, my) * inv >= PRUNE_Z:
        return 0.0  # every term pruned: exactly what the loop below returns
    acc, prod = 0.0, 1.0
    for t in range(P.shape[2]):
        dx = P[k, a, t, 0] - mx
        dy = P[k, a, t, 1] - my
        z = (dx * dx + dy * dy) * inv
        if z < PRUNE_Z:
            prod *= 1.0 - amp * math.exp(-z)
            if prod < FLUSH:
                acc += math.log(prod)
                prod = 1.0
    return acc + math.log(prod)


@njit(cache=True)
def log_avoid_terms(P, mean, var, p_obstacle, r_obj):
    """Per-object closed-form log avoid summed over time: (K, A, T, 2) -> (K, A, N)."""
    K, A = P.shape[0], P.shape[1]
    N = mean.shape[0]
    r2 = r_obj * r_obj
    out = np.empty((K, A, N))
    boxes = _boxes(P)
    for i in range(N):
        b = r2 + var[i]
        amp, inv = p_obstacle * r2 / b, 0.5 / b
        for k in range(K):
            for a in range(A):
                out[k, a, i] = _object_sum(P, k, a, mean[i, 0], mean[i, 1], amp, inv, boxes[k, a])
    return out


@njit(cache=True)
def pa_reward(P, mean, var, goal, p_obstacle, r_obj, r_goal):
    """log P_avoid (closed form) + log P_reach of each row of P (K, T, 2) -> (K,)."""
    K, T = P.shape[0], P.shape[1]
    N = mean.shape[0]
    r2 = r_obj * r_obj
    amp = np.empty(N)
    inv = np.empty(N)
    for i in range(N):
        b = r2 + var[i]
        amp[i], inv[i] = p_obstacle * r2 / b, 0.5 / b
    out = np.empty(K)
    reach = -0.5 / (r_goal * r_goal)
    mx, my = mean[:, 0].copy(), mean[:, 1].copy()
    boxes = _boxes_2d(P)
    near = np.empty(N, dtype=np.int64)
    for k in range(K):
        n_near = 0  # objects not past the threshold everywhere on this trajectory
        for i in range(N):
            if _box_d2(boxes[k], mx[i], my[i]) * inv[i] < PRUNE_Z:
                near[n_near] = i
                n_near += 1
        acc, prod = 0.0, 1.0
        for t in range(T):
            px, py = P[k, t, 0], P[k, t, 1]
            gx, gy = px - goal[0], py - goal[1]
            acc += reach * (gx * gx + gy * gy)
            for j in range(n_near):
                i = near[j]
                dx = px - mx[i]
                dy = py - my[i]
                z = (dx * dx + dy * dy) * inv[i]
                if z < PRUNE_Z:
                    prod *= 1.0 - amp[i] * math.exp(-z)
                    if prod < FLUSH:
                        acc += math.log(prod)
                        prod = 1.0
        out[k] = acc + math.log(prod)
    return out


@njit(cache=True)
def log_avoid_predicted(P, mean, info, info_pred, terms_cur, p_obstacle, r_obj):
    """Closed-form log P_avoid (K, A) of PA samples P (K, A, T, 2) under the predicted
    information info_pred (K, N); pairs whose information is unchanged reuse terms_cur."""
    K, A = P.shape[0], P.shape[1]
    N = mean.shape[0]
    r2 = r_obj * r_obj
    boxes = _boxes(P)
    out = np.zeros((K, A))
    for k in range(K):
        for i in range(N):
            if info_pred[k, i] == info[i]:
                for a in range(A):
                    out[k, a] += terms_cur[k, a, i]
            else:
                b = r2 + 1.0 / info_pred[k, i]
                amp, inv = p_obstacle * r2 / b, 0.5 / b
                for a in range(A):
                    out[k, a] += _object_sum(P, k, a, mean[i, 0], mean[i, 1], amp, inv, boxes[k, a])
    return out


@njit(cache=True)
def _exact_object(P, k, a, mx, my, s, Z, logw, p_obstacle, inv, box):
    """log E_o[prod_t P_avoid(x_t, o)], o ~ N((mx, my), s^2 I), by the quadrature (Z, logw)."""
    J = Z.shape[0]
    vals = np.empty(J)
    top = -np.inf
    for j in range(J):
        vals[j] = _object_sum(P, k, a, mx + s * Z[j, 0], my + s * Z[j, 1], p_obstacle, inv, box) + logw[j]
        top = max(top, vals[j])
    total = 0.0
    for j in range(J):
        total += math.exp(vals[j] - top)
    return top + math.log(total)


@njit(cache=True)
def log_avoid_exact_terms(P, mean, var, Z, logw, p_obstacle, r_obj):
    """Per-object exact (Gauss-Hermite) log avoid: (K, A, T, 2), var (N,) -> (K, A, N)."""
    K, A = P.shape[0], P.shape[1]
    N = mean.shape[0]
    inv = 0.5 / (r_obj * r_obj)
    boxes = _boxes(P)
    out = np.empty((K, A, N))
    for k in range(K):
        for a in range(A):
            for i in range(N):
                out[k, a, i] = _exact_object(P, k, a, mean[i, 0], mean[i, 1], math.sqrt(var[i]), Z, logw,
                                             p_obstacle, inv, boxes[k, a])
    return out


@njit(cache=True)
def log_avoid_exact_predicted(P, mean, info, info_pred, terms_cur, Z, logw, p_obstacle, r_obj):
    """Exact log P_avoid (K, A) under the predicted information (K, N); unchanged pairs
    reuse terms_cur (K, A, N)."""
    K, A = P.shape[0], P.shape[1]
    N = mean.shape[0]
    inv = 0.5 / (r_obj * r_obj)
    boxes = _boxes(P)
    out = np.zeros((K, A))
    for k in range(K):
        for i in range(N):
            for a in range(A):
                if info_pred[k, i] == info[i]:
                    out[k, a] += terms_cur[k, a, i]
                else:
                    out[k, a] += _exact_object(P, k, a, mean[i, 0], mean[i, 1], math.sqrt(1.0 / info_pred[k, i]),
                                               Z, logw, p_obstacle, inv, boxes[k, a])
    return out

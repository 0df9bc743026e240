"""The detection-aware prediction, compiled (:mod:`escortopt.prediction` is its numpy
reference; they agree to 1e-12): one escort's corridor terms per (object, sample) and the
information they predict.  The estimator's constants come in as a
:class:`escortopt.prediction.LookRule` argument.

Self-contained: its compiled functions call only compiled functions of this file
(numba's cache checks a function against its own file only)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import prediction
from .layout import _planes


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
def _pairs_info(info, log_miss, detections, pi, pk, w, max_looks):
    """The information (M,) 1 / E[v'] of the pairs (object pi[m], sample pk[m]) from the
    summed terms log_miss, detections (N, K)."""
    M = pi.shape[0]
    out = np.empty(M)
    for m in range(M):
        out[m] = predicted_info_k(info[pi[m]], log_miss[pi[m], pk[m]], detections[pi[m], pk[m]], w, max_looks)
    return out

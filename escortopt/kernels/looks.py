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


@njit(cache=True, inline="always")
def _phi_t(x, table, lo, scale):
    """The normal cdf by linear interpolation in table (a prediction.LookRule's fields passed
    apart: a loop over lanes reads them once)."""
    t = (min(max(x, lo), -lo) - lo) * scale
    i = min(int(t), table.shape[0] - 2)
    f = t - i
    return table[i] + f * (table[i + 1] - table[i])


@njit(cache=True, inline="always")
def _mass_t(a, b, table, lo, scale):
    return _phi_t(b, table, lo, scale) - _phi_t(a, table, lo, scale)


@njit(cache=True)
def _phi_k(x, rule):
    """The normal cdf by linear interpolation in rule.phi_table (rule: a prediction.LookRule)."""
    return _phi_t(x, rule.phi_table, rule.phi_lo, rule.phi_scale)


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
def _escort_looks_scalar(X, Y, mean, std, R, p_D, rule, log_miss, detections, seen):
    """:func:`_escort_looks_k` one (object, sample) pair at a time through :func:`_corridor_k`:
    the form the lanes reproduce bit for bit (``tests/test_prediction.py`` holds them to it)."""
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


LANES = 64
"""Samples processed together for one object in :func:`_escort_looks_k`."""
CHUNK = 5
"""Segments per bounding box in the closest-segment search (:func:`_search_lanes`)."""


@njit(cache=True, inline="always")
def _within(dx, dy, cut):
    """math.hypot(dx, dy) <= cut, calling hypot only within 1e-9 of the cut (the squares
    decide the rest the same way)."""
    d2, c2 = dx * dx + dy * dy, cut * cut
    if d2 <= c2 * (1.0 - 1e-9):
        return True
    if d2 >= c2 * (1.0 + 1e-9):
        return False
    return math.hypot(dx, dy) <= cut


@njit(cache=True)
def _chunk_boxes(X, Y):
    """The bounding box (x0, x1, y0, y1) of the poses of every CHUNK segments of every
    sample's path: (C, 4, K) for the planes X, Y (T, K)."""
    T, K = X.shape
    C = max((T - 2) // CHUNK + 1, 1)
    out = np.empty((C, 4, K))
    for c in range(C):
        j0, j1 = c * CHUNK, min(T - 1, (c + 1) * CHUNK)
        for k in range(K):
            x0 = x1 = X[j0, k]
            y0 = y1 = Y[j0, k]
            for j in range(j0 + 1, j1 + 1):
                x0, x1 = min(x0, X[j, k]), max(x1, X[j, k])
                y0, y1 = min(y0, Y[j, k]), max(y1, Y[j, k])
            out[c, 0, k], out[c, 1, k], out[c, 2, k], out[c, 3, k] = x0, x1, y0, y1
    return out


@njit(cache=True)
def _search_lanes(X, Y, ux, uy, ln, cbox, k0, k1, mx, my, best, bj, best2, bj2):
    """The closest segment to (mx, my) of the paths of samples k0..k1 (lanes): its squared
    distance best and index bj (the first on ties), with _corridor_k's arithmetic.  A chunk
    of segments whose box is farther than every lane's best so far (by a margin of 1e-9,
    far above the rounding) is skipped: none of its segments could be chosen.  The lanes
    are double-buffered (read best, bj, write best2, bj2) so that the loop vectorises with
    plain stores (a select written back to its own array becomes a masked store, which is
    slow on AMD's cores)."""
    n = k1 - k0
    T = X.shape[0]
    for q in range(n):
        best[q] = np.inf
        bj[q] = 0
    for c in range(cbox.shape[0]):
        if c > 0:
            b0, b1, c0, c1 = cbox[c, 0, k0:k1], cbox[c, 1, k0:k1], cbox[c, 2, k0:k1], cbox[c, 3, k0:k1]
            need = 0
            for q in range(n):
                dx = max(b0[q] - mx, 0.0, mx - b1[q])
                dy = max(c0[q] - my, 0.0, my - c1[q])
                need += (dx * dx + dy * dy) * (1.0 - 1e-9) - 1e-9 <= best[q]
            if need == 0:
                continue
        for j in range(c * CHUNK, min(T - 1, (c + 1) * CHUNK)):
            uxj, uyj, xj, yj, lnj = ux[j, k0:k1], uy[j, k0:k1], X[j, k0:k1], Y[j, k0:k1], ln[j, k0:k1]
            for q in range(n):
                vx, vy = uxj[q], uyj[q]
                ex, ey = mx - xj[q], my - yj[q]
                al = ex * vx + ey * vy
                t = min(max(al, 0.0), lnj[q])
                d2 = (ex - t * vx) ** 2 + (ey - t * vy) ** 2
                b = best[q]
                closer = d2 < b
                best2[q] = d2 if closer else b
                bj2[q] = j if closer else bj[q]
            for q in range(n):
                best[q] = best2[q]
                bj[q] = bj2[q]


@njit(cache=True)
def _escort_looks_k(X, Y, mean, std, R, p_D, rule, log_miss, detections, seen):
    """Add one escort's terms (planes X, Y (T, K)) to log_miss and detections (N, K), in
    place; seen (N, K) is set where the escort's term is not zero.  rule: the estimator's
    constants (a prediction.LookRule).

    Bit for bit :func:`_escort_looks_scalar` (the same operations on every pair), arranged
    over LANES samples of one object at a time: the closest-segment search, the masses'
    arguments and the quadratures' divisions run as loops over the lanes that vectorise;
    the exponentials and the normal-cdf table lookups stay one lane at a time."""
    T, K = X.shape
    lq = math.log1p(-p_D) if p_D < 1.0 else 0.0
    ux, uy, ln, arc, box = _segments_k(X, Y)
    cbox = _chunk_boxes(X, Y)
    bx0, bx1, by0, by1 = box[:, 0].copy(), box[:, 1].copy(), box[:, 2].copy(), box[:, 3].copy()
    al_, half, wa, xc, wc = _geometry_k(R, rule)
    G = al_.shape[0]
    tab, plo, psc, cap_std = rule.phi_table, rule.phi_lo, rule.phi_scale, rule.cap_std
    best, best2, av, pv, btv = np.zeros(LANES), np.zeros(LANES), np.zeros(LANES), np.zeros(LANES), np.zeros(LANES)
    bjv, bjv2 = np.zeros(LANES, np.int64), np.zeros(LANES, np.int64)
    dist, Lv, spv, across, along = np.empty(LANES), np.empty(LANES), np.empty(LANES), np.empty(LANES), np.empty(LANES)
    pg, pgc, cm, h = np.empty(LANES), np.empty(LANES), np.zeros(LANES), np.empty(LANES)
    z, lo, hi, e = np.empty(LANES), np.empty(LANES), np.empty(LANES), np.empty(LANES)
    near, cap0 = np.empty(LANES, np.bool_), np.empty(LANES, np.bool_)
    for i in range(mean.shape[0]):
        mx, my, s = mean[i, 0], mean[i, 1], std[i]
        cut = R + rule.cut_std * s
        for k0 in range(0, K, LANES):
            k1 = min(K, k0 + LANES)
            n = k1 - k0
            b0, b1, c0, c1 = bx0[k0:k1], bx1[k0:k1], by0[k0:k1], by1[k0:k1]
            count = 0
            for q in range(n):  # the samples whose path's box is within the cut
                dx = max(b0[q] - mx, 0.0, mx - b1[q])
                dy = max(c0[q] - my, 0.0, my - c1[q])
                near[q] = dx * dx + dy * dy <= cut * cut
                count += near[q]
            if count == 0:
                continue
            x0, y0, xl, yl = X[0, k0:k1], Y[0, k0:k1], X[T - 1, k0:k1], Y[T - 1, k0:k1]
            if T == 1:
                for q in range(n):
                    av[q] = mx - x0[q]
                    pv[q] = -(my - y0[q])
                    Lv[q] = 0.0
                    spv[q] = 0.0
                for q in range(n):
                    dist[q] = math.hypot(av[q], pv[q])
            else:
                _search_lanes(X, Y, ux, uy, ln, cbox, k0, k1, mx, my, best, bjv, best2, bjv2)
                for q in range(n):  # the closest segment's coordinates, as the search computed them
                    j, k = bjv[q], k0 + q
                    vx, vy = ux[j, k], uy[j, k]
                    ex, ey = mx - X[j, k], my - Y[j, k]
                    al = ex * vx + ey * vy
                    btv[q] = min(max(al, 0.0), ln[j, k])
                    av[q] = arc[j, k] + al
                    pv[q] = ex * vy - ey * vx
                arcL = arc[T - 1, k0:k1]
                for q in range(n):
                    Lv[q] = arcL[q]
                    dist[q] = math.sqrt(best[q])
                    spv[q] = Lv[q] / (T - 1)
                for q in range(n):  # nearest an interior vertex (see _corridor_k)
                    j, bt, k = bjv[q], btv[q], k0 + q
                    if (bt >= ln[j, k] and j < T - 2) or (bt <= 0.0 and j > 0):
                        av[q], pv[q] = arc[j, k] + bt, dist[q]
            for q in range(n):
                near[q] = near[q] and not dist[q] > cut
            for q in range(n):  # the rectangle: across and along masses
                lo[q], hi[q], z[q], e[q] = (-R - pv[q]) / s, (R - pv[q]) / s, -av[q] / s, (Lv[q] - av[q]) / s
            for q in range(n):
                across[q] = _mass_t(lo[q], hi[q], tab, plo, psc)
                along[q] = _mass_t(z[q], e[q], tab, plo, psc)
                pg[q] = along[q] * across[q]
            # the half disc at the start (most pairs) over the lanes
            ncap = 0
            for q in range(n):
                cap0[q] = near[q] and av[q] < cap_std * s and _within(mx - x0[q], my - y0[q], cut)
                ncap += cap0[q]
            if ncap > 0:
                for q in range(n):
                    h[q] = 0.0
                for g in range(G):
                    ag, hg, wg = al_[g], half[g], wa[g]
                    for q in range(n):
                        z[q] = (-ag - av[q]) / s
                        lo[q] = (-hg - pv[q]) / s
                        hi[q] = (hg - pv[q]) / s
                    for q in range(n):
                        e[q] = math.exp(-0.5 * z[q] * z[q]) if cap0[q] else 0.0
                    for q in range(n):
                        h[q] += wg * e[q] * _mass_t(lo[q], hi[q], tab, plo, psc)
                for q in range(n):
                    pgc[q] = pg[q] + h[q] / s if cap0[q] else pg[q]
            else:
                for q in range(n):
                    pgc[q] = pg[q]
            # the half disc at the far end (few pairs), one lane at a time
            for q in range(n):
                if near[q] and av[q] - Lv[q] > -cap_std * s and _within(mx - xl[q], my - yl[q], cut):
                    b, p, hh = av[q] - Lv[q], pv[q], 0.0
                    for g in range(G):
                        zz = (al_[g] - b) / s
                        hh += wa[g] * math.exp(-0.5 * zz * zz) * _mass_t((-half[g] - p) / s, (half[g] - p) / s,
                                                                         tab, plo, psc)
                    pgc[q] += hh / s
            if T > 1:  # the chord's mean
                for q in range(n):
                    cm[q] = 0.0
                for g in range(G):
                    xg, wg = xc[g], wc[g]
                    for q in range(n):
                        z[q] = (xg - pv[q]) / s
                    for q in range(n):
                        e[q] = math.exp(-0.5 * z[q] * z[q]) if near[q] else 0.0
                    for q in range(n):
                        cm[q] += wg * e[q]
            for q in range(n):
                if not near[q]:
                    continue
                pgq = min(pgc[q], 1.0)
                looks = along[q] * (cm[q] / s) / spv[q] if spv[q] > 0.0 else 0.0
                looks = min(max(looks, pgq), T * pgq)
                if pgq <= 0.0:
                    continue
                pe = pgq
                if p_D < 1.0:
                    pe = pgq * -math.expm1(looks / pgq * lq)
                k = k0 + q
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

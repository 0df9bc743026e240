"""The detection-aware prediction as CasADi expressions.

``detection_information`` is the detection-aware prediction (``planner.prediction =
'detection'``, :mod:`escortopt.prediction`) of B escorts' plans, each its own corridor;
its expression builders :func:`detection_info_expr` (a list of per-escort (2, T) plans)
and :func:`escort_looks_expr` (one escort's additive terms) agree with the numpy
reference to 1e-14 (tests/test_symbolic_detection.py), cuts, closest segment and all.
Its normal cdf is the same table interpolated linearly (an ``interpolant`` call node):
the first derivative is the table's slope, the second zero.  ``form='smooth'`` is the
variant the gradient solvers plan on (:data:`FORMS`).

The twin of escortopt.prediction.escort_looks + predicted_info: the same formulas in
the same order of operations, so that the choice of the closest segment is numpy's even
where it is decided by rounding (a mean on the outer side of a turn is closest to the
shared vertex, at the same distance from both segments), and the normal cdf the same
linear interpolation in the same table.  The 'smooth' form is for gradient solvers.
"""

from __future__ import annotations

import math
from functools import cache

import casadi as ca
import numpy as np

from .. import prediction as _pred
from ._common import SX

_PHI = ca.interpolant("phi", "linear", [np.arange(len(_pred.PHI_TABLE)) / _pred.PHI_SCALE + _pred.PHI_LO],
                      _pred.PHI_TABLE)
"""Linear interpolation in :data:`escortopt.prediction.PHI_TABLE` on its grid (a call node in
an SX graph; its Hessian is zero, as the numpy function's)."""
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def _phi_table(x):
    """:func:`escortopt.prediction._phi`: clamped to the table's range (the interpolant
    would extrapolate), then interpolated."""
    return _PHI(ca.fmin(ca.fmax(x, _pred.PHI_LO), -_pred.PHI_LO))


def _phi_erf(x):
    """The normal cdf itself, smooth (within 5e-7 of the table)."""
    return 0.5 * (1.0 + ca.erf(x * _pred._SQRT1_2))


TIE_RTOL = 1e-9
"""The 'smooth' form's closest segment: a later segment replaces an earlier one only if
closer by this fraction of the squared distance."""

FORMS = {"twin": (_phi_table, 0.0), "smooth": (_phi_erf, TIE_RTOL)}
"""How the detection-aware prediction is written: (normal cdf, tie tolerance of the closest
segment).

* ``'twin'``: numpy's operations (:mod:`escortopt.prediction`), agreeing with it to 1e-14
  on the same positions.  Two of them do not suit a gradient solver: the table's
  piecewise-linear cdf, whose slope jumps by ~1e-3 at every node (IPOPT's dual
  infeasibility stalls near 1e-4 and every solve runs to its iteration limit), and the
  exact comparison of the segments' distances, which on the outer side of a turn (both
  distances the distance to the shared vertex) is decided by rounding -- and a symbolic
  rollout rounds the segment vectors differently from numpy (SX simplifies
  ``(x + d) - x`` to ``d``), so there the choice flips from one evaluation to the next
  and the reward jumps.
* ``'smooth'``: the cdf ``(1 + erf(x / sqrt 2)) / 2`` (within 5e-7 of the table) and the
  earlier segment kept unless a later one is closer by :data:`TIE_RTOL` (what numpy's
  exact ties give).  What the gradient solvers use."""


def _mass_expr(lo, hi, phi):
    return phi(hi) - phi(lo)


def _half_disc_expr(a, p, s, R, sign, phi):
    """:func:`escortopt.prediction._half_disc` (6-node Gauss-Legendre, summed in order)."""
    total = 0
    for x, w in zip(_pred._GL_X, _pred._GL_W, strict=True):
        al = (float(x) + 1.0) * (0.5 * R)
        half = ca.sqrt(R * R - al * al)
        z = (sign * al - a) / s
        dens = ca.exp(-0.5 * z * z) / (_SQRT_2PI * s)
        total += float(w) * (0.5 * R) * dens * _mass_expr((-half - p) / s, (half - p) / s, phi)
    return total


def _chord_mean_expr(p, s, R):
    """:func:`escortopt.prediction._chord_mean`."""
    total = 0
    for x, w in zip(_pred._GL_X, _pred._GL_W, strict=True):
        xc = float(x) * R
        z = (xc - p) / s
        dens = ca.exp(-0.5 * z * z) / (_SQRT_2PI * s)
        total += float(w) * R * dens * 2.0 * ca.sqrt(R * R - xc * xc)
    return total


def _segments_expr(P):
    """Per segment of one escort's planned poses P (2, T): unit vector (ux, uy), length,
    and the arclength of its start pose (lists of T-1).  A zero-length segment has length
    exactly 0 and u = (1, 0), as in numpy; its length's derivative is taken as 0 (hypot's
    is NaN at the origin)."""
    ux, uy, ln, start = [], [], [], []
    arc = 0
    for j in range(P.shape[1] - 1):
        sx, sy = P[0, j + 1] - P[0, j], P[1, j + 1] - P[1, j]
        moved = ca.logic_or(sx != 0, sy != 0)
        length = ca.if_else(moved, ca.hypot(ca.if_else(moved, sx, 1), sy), 0)
        big = length > 1e-12
        ux.append(ca.if_else(big, sx / ca.fmax(length, 1e-12), 1.0))
        uy.append(ca.if_else(big, sy / ca.fmax(length, 1e-12), 0.0))
        ln.append(length)
        start.append(arc)
        arc = arc + length
    return ux, uy, ln, start, arc


def _corridor_expr(P, seg, mx, my, s, R, form):
    """(P_geom, looks) of one object (mean (mx, my), std s) along one escort's poses P (2, T):
    :func:`escortopt.prediction.corridor` for one (sample, object), in ``form`` (:data:`FORMS`)."""
    phi, tie_rtol = FORMS[form]
    T = P.shape[1]
    ex0, ey0 = mx - P[0, 0], my - P[1, 0]
    if T > 1:
        ux, uy, ln, start, L = seg
        best = a = p = vertex = a_vertex = None
        for j in range(T - 1):
            ex, ey = mx - P[0, j], my - P[1, j]
            along = ex * ux[j] + ey * uy[j]
            t = ca.fmin(ca.fmax(along, 0.0), ln[j])
            dx, dy = ex - t * ux[j], ey - t * uy[j]
            d2 = dx * dx + dy * dy
            aj = start[j] + (ex * ux[j] + ey * uy[j])
            pj = ex * uy[j] - ey * ux[j]
            # nearest an interior vertex: the path straightened there (prediction.corridor)
            conds = ([t >= ln[j]] if j < T - 2 else []) + ([t <= 0.0] if j > 0 else [])
            vj = conds[0] if len(conds) == 1 else ca.logic_or(*conds) if conds else 0.0
            avj = start[j] + t
            if best is None:
                best, a, p, vertex, a_vertex = d2, aj, pj, vj, avj
            else:  # the first minimum, as numpy's argmin
                closer = d2 < best * (1.0 - tie_rtol) if tie_rtol else d2 < best
                best, a, p = ca.if_else(closer, d2, best), ca.if_else(closer, aj, a), ca.if_else(closer, pj, p)
                vertex, a_vertex = ca.if_else(closer, vj, vertex), ca.if_else(closer, avj, a_vertex)
        dist = ca.sqrt(best)
        # the same value; a finite gradient where the mean sits on a pose (sqrt'(0) = inf)
        safe = ca.if_else(best > 0, ca.sqrt(ca.if_else(best > 0, best, 1.0)), 0.0)
        a, p = ca.if_else(vertex, a_vertex, a), ca.if_else(vertex, safe, p)
        spacing = L / (T - 1)
    else:
        a, p = ex0, -ey0
        dist = ca.hypot(a, p)
        L = spacing = 0
    across = _mass_expr((-R - p) / s, (R - p) / s, phi)
    along_mass = _mass_expr(-a / s, (L - a) / s, phi)
    cut = R + _pred.CUT_STD * s
    exT, eyT = mx - P[0, T - 1], my - P[1, T - 1]
    near0 = ca.logic_and(ca.hypot(ex0, ey0) <= cut, a < _pred.CAP_STD * s)
    near1 = ca.logic_and(ca.hypot(exT, eyT) <= cut, a - L > -_pred.CAP_STD * s)
    pg = (along_mass * across + ca.if_else(near0, _half_disc_expr(a, p, s, R, -1.0, phi), 0.0)
          + ca.if_else(near1, _half_disc_expr(a - L, p, s, R, 1.0, phi), 0.0))
    pg = ca.fmin(pg, 1.0)
    if T > 1:
        looks_rect = ca.if_else(spacing > 0, along_mass * _chord_mean_expr(p, s, R) / ca.if_else(spacing > 0, spacing,
                                                                                                  1.0), 0.0)
    else:
        looks_rect = 0.0
    looks = ca.fmin(ca.fmax(looks_rect, pg), T * pg)
    far = dist > cut
    return ca.if_else(far, 0.0, pg), ca.if_else(far, 0.0, looks)


def escort_looks_expr(P, mean, info, R_S, p_D, form="twin"):
    """One escort's additive terms per object, :func:`escortopt.prediction.escort_looks`:
    ``log(1 - P_e)`` and ``p_D n_e``, two (N,) columns.  P: (2, T) its planned positions;
    mean (2, N); info (N) (the isotropic std is ``sqrt(1 / info)``); ``p_D`` may be a
    symbol (``p_D < 1`` is then an ``if_else``); ``form`` one of :data:`FORMS`."""
    if form not in FORMS:
        raise ValueError(f"form must be one of {tuple(FORMS)}, got {form!r}")
    seg = _segments_expr(P) if P.shape[1] > 1 else None
    pd_lt1 = p_D < 1
    lq = ca.log1p(-ca.if_else(pd_lt1, p_D, 0.0))  # finite (and its branch unused) at p_D = 1
    log_miss, det = [], []
    for i in range(mean.shape[1]):
        s = ca.sqrt(1 / info[i])
        pg, looks = _corridor_expr(P, seg, mean[0, i], mean[1, i], s, R_S, form)
        seen = pg > 0
        c = ca.if_else(seen, looks / ca.if_else(seen, pg, 1.0), 1.0)
        pe = ca.if_else(pd_lt1, pg * -ca.expm1(c * lq), pg)
        log_miss.append(ca.log1p(-ca.fmin(pe, 1.0 - 1e-15)))
        det.append(p_D * looks)
    return ca.vertcat(*log_miss), ca.vertcat(*det)


def _detection_info_from_sums(info, log_miss, detections, sigma, max_looks):
    """:func:`escortopt.prediction.predicted_info` for (N,) columns."""
    P = -ca.expm1(log_miss)
    seen = P > 0
    c = ca.fmin(ca.fmax(ca.if_else(seen, detections / ca.if_else(seen, P, 1.0), 1.0), 1.0), max_looks)
    v = 1.0 / info
    ev = (1.0 - P) * v + P / (info + c * sigma**-2)
    return ca.if_else(log_miss == 0.0, info, 1.0 / ev)


def detection_info_expr(P_list, mean, info, R_S, sigma, p_D, max_looks=None, form="twin"):
    """The detection-aware predicted information (N,) after every escort's planned poses:
    P_list one (2, T) position matrix per escort (each its own corridor; their
    ``log(1 - P_e)`` and detections add in list order), mean (2, N), info (N), range R_S,
    noise std sigma, detection probability p_D, and max_looks (the cap on the looks given
    a detection: every escort pose planned; default the number of poses in P_list).  The
    twin of :func:`escortopt.prediction.escort_looks` summed over the escorts, then
    :func:`escortopt.prediction.predicted_info` (``form='twin'``; ``'smooth'`` is its variant
    for gradient solvers, :data:`FORMS`)."""
    if not isinstance(P_list, (list, tuple)) or not P_list:
        raise TypeError("P_list must be a non-empty list of per-escort (2, T) position matrices")
    if max_looks is None:
        max_looks = float(sum(P.shape[1] for P in P_list))
    lm = det = 0
    for P in P_list:
        a, b = escort_looks_expr(P, mean, info, R_S, p_D, form)
        lm, det = lm + a, det + b
    return _detection_info_from_sums(info, lm, det, sigma, max_looks)


@cache
def detection_information(T: int, N: int, B: int, form: str = "twin") -> ca.Function:
    """The detection-aware info' (N) of B escorts' plans: ``P_E`` (2, B*T) (escort b's T
    poses are columns b*T .. b*T+T-1), mean, info (N), R_S, sigma, p_D, max_looks."""
    PE, mu, info = SX.sym("P_E", 2, B * T), SX.sym("mean", 2, N), SX.sym("info", N)
    r_s, sigma, p_d, ml = SX.sym("R_S"), SX.sym("sigma"), SX.sym("p_D"), SX.sym("max_looks")
    P_list = [PE[:, b * T:(b + 1) * T] for b in range(B)]
    return ca.Function("detection_information", [PE, mu, info, r_s, sigma, p_d, ml],
                       [detection_info_expr(P_list, mu, info, r_s, sigma, p_d, ml, form)],
                       ["P_E", "mean", "info", "R_S", "sigma", "p_D", "max_looks"], ["info_pred"])

"""Detection-aware prediction of what the escorts' planned looks will tell (docs/model.md, Escorts that search).

The paper predicts that an object is measured when a planned escort pose is within range
of its belief MEAN (:func:`escortopt.belief.predicted_information`).  An object whose
mean is a few metres off is then never worth looking for.  Here the prediction is over
where the object may be:

* **The probability of at least one detection along one escort's plan.** The union of
  the discs of radius R around the planned poses is, for poses a few metres apart, a
  corridor around the path.  The estimator straightens the path at the point closest to
  the belief mean: a rectangle ``[0, L] x [-R, R]`` (L the path's length; the isotropic
  Gaussian's mass in it is a product of two normal-cdf differences) plus the two half
  discs at its ends (6-node Gauss-Legendre in the along coordinate).  Where the mean is
  nearest an interior vertex (the outside of a turn) the path is straightened at that
  vertex, the mean beside it at its true distance (extending the first segment past the
  vertex instead overestimated there, by up to 0.6: an optimiser seeks such a spot out).
  Against Monte Carlo on 240 realistic cases (:func:`tests.oracles.detection.bench_cases`, one
  escort's 20 poses 4 m apart, straight or turning gently) its error is at most 0.05
  (0.013 on straight paths, the scalloped edge), mean 0.004; on plans like the sampler's
  (turn rates up to the unicycle's 0.6 rad/s, zig-zag or curling) at most 0.15, mean
  0.012, the largest underestimates where a plan curls round the object:
  ``tests/test_prediction.py`` checks both.  Looks at one object along a path are strongly
  correlated, which is what this form captures; ``1 - prod(1 - P_t)`` over the looks
  (independent looks) is off by up to 0.41 on the same cases.
* **The expected number of looks** at the object: ``E[chord(x_perp)] / spacing`` times
  the along mass (the count of poses within range of a point at perpendicular offset
  ``x_perp`` on a long pass), at least one given a detection and at most the number of
  poses.  With a detection probability ``p_D`` an escort detects an object it sees ``c``
  times with probability ``1 - (1 - p_D)^c``.
* **Several escorts** miss independently given their corridors:
  ``P = 1 - prod_e (1 - P_e)``; their looks add.
* **The expected variance** after the plan, over detect and miss (not the
  optimistic ``lambda + P sigma^-2``): ``E[v'] = (1 - P) v + P / (1/v + sigma^-2 c)``,
  ``c`` the looks given a detection.  The predicted information is ``1 / E[v']``, and it
  enters SI, SE and MI-UCB where the paper's count did.

Everything is per (sample, object) and split so that the kernels can keep the other
escorts' part fixed: :func:`escort_looks` gives one escort's ``log(1 - P_e)`` and its
expected detections ``p_D n_e``; these add over escorts, and :func:`predicted_info`
turns the sums into information.  A full-covariance belief enters through its
isotropic equivalent (per-axis variance trace / 2).  An object farther than
``R + CUT_STD s`` from every pose gets exactly 0 (its information is unchanged), so the
kernels' pair pruning still applies.

:func:`escort_looks` is the numpy reference; :func:`escortopt.kernels.looks_kernel` the
compiled twin (the same formulas, this module's constants passed to it as a
:class:`LookRule`; they agree to 1e-12), and :mod:`escortopt.symbolic` has the CasADi one.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy import special

CUT_STD = 8.0
"""An object whose mean is farther than R + CUT_STD s from the whole path is not seen
(its detection probability is below 1e-15)."""
CAP_STD = 6.0
"""A half disc at an end of the path is skipped when the mean lies more than CAP_STD std
on the other side of that end (its mass is below 1e-9)."""

_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)
_SQRT1_2 = 1.0 / math.sqrt(2.0)
PHI_LO, PHI_SCALE = -9.0, 256.0
"""The normal cdf is tabulated on [-9, 9] at steps of 1/256 and interpolated linearly
(error below 5e-7; beyond the range it is 0 or 1): a table lookup instead of an erfc in
the hot path, the same in numpy, numba and CasADi."""
PHI_TABLE = special.ndtr(np.arange(int(2 * -PHI_LO * PHI_SCALE) + 1) / PHI_SCALE + PHI_LO)


class LookRule(NamedTuple):
    """The estimator's constants as the compiled twin (:func:`escortopt.kernels.looks_kernel`)
    takes them: an argument at every call, never a global of the kernels (numba's on-disk
    cache checks a compiled function against its own file only, so a constant it read from
    this file would stay the old one in the cache after a change here)."""

    phi_table: np.ndarray
    phi_lo: float
    phi_scale: float
    cut_std: float
    cap_std: float
    gl_x: np.ndarray
    gl_w: np.ndarray


def look_rule() -> LookRule:
    """This module's constants, as they are now (:class:`LookRule`)."""
    return LookRule(PHI_TABLE, float(PHI_LO), float(PHI_SCALE), float(CUT_STD), float(CAP_STD), _GL_X, _GL_W)


# ---------------------------------------------------------------------------- numpy


def _phi(x):
    """The standard normal cdf by linear interpolation in :data:`PHI_TABLE` (arrays)."""
    t = (np.clip(np.asarray(x, float), PHI_LO, -PHI_LO) - PHI_LO) * PHI_SCALE
    i = np.minimum(t.astype(np.int64), len(PHI_TABLE) - 2)
    f = t - i
    return PHI_TABLE[i] + f * (PHI_TABLE[i + 1] - PHI_TABLE[i])


def _mass(lo, hi):
    """Phi(hi) - Phi(lo) for the standard normal (arrays)."""
    return _phi(hi) - _phi(lo)


def _half_disc(a, p, s, R, sign):
    """Mass of the half disc {|x| < R, sign x_1 > 0} under N((a, p), s^2 I) (arrays)."""
    al = (_GL_X + 1.0) * (0.5 * R)  # (6,) along-coordinate nodes in (0, R)
    half = np.sqrt(R * R - al * al)
    a, p, s = (np.asarray(v, float)[..., None] for v in (a, p, s))
    z = (sign * al - a) / s
    dens = np.exp(-0.5 * z * z) / (math.sqrt(2.0 * math.pi) * s)
    return (_GL_W * (0.5 * R) * dens * _mass((-half - p) / s, (half - p) / s)).sum(-1)


def _chord_mean(p, s, R):
    """E[2 sqrt(R^2 - x^2) 1(|x| < R)] for x ~ N(p, s^2) (arrays), 6-node Gauss-Legendre."""
    x = _GL_X * R
    p, s = (np.asarray(v, float)[..., None] for v in (p, s))
    z = (x - p) / s
    dens = np.exp(-0.5 * z * z) / (math.sqrt(2.0 * math.pi) * s)
    return (_GL_W * R * dens * 2.0 * np.sqrt(R * R - x * x)).sum(-1)


def corridor(P: np.ndarray, mean: np.ndarray, std: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray]:
    """One escort's P_geom (probability that the object is within R of some planned pose)
    and its expected looks n (poses with the object in range), per (sample, object).

    P: (K, T, 2) planned poses; mean: (N, 2); std: (N,) isotropic std -> two (K, N)."""
    P = np.asarray(P, float)
    mean = np.asarray(mean, float)
    std = np.asarray(std, float)
    K, T, _ = P.shape
    e0 = mean[None, None] - P[:, :, None]  # (K, T, N, 2) mean relative to each pose
    if T > 1:
        seg = P[:, 1:] - P[:, :-1]  # (K, T-1, 2)
        length = np.hypot(seg[..., 0], seg[..., 1])
        u = seg / np.maximum(length, 1e-12)[..., None]
        u = np.where(length[..., None] > 1e-12, u, np.array([1.0, 0.0]))
        start = np.concatenate([np.zeros((K, 1)), np.cumsum(length, 1)], 1)  # arclength of each pose
        e = e0[:, :-1]
        along = e[..., 0] * u[..., None, 0] + e[..., 1] * u[..., None, 1]  # (K, T-1, N)
        t = np.clip(along, 0.0, length[..., None])
        d2 = (e[..., 0] - t * u[..., None, 0]) ** 2 + (e[..., 1] - t * u[..., None, 1]) ** 2
        j = d2.argmin(1)  # (K, N) closest segment (the first on ties)
        kk = np.arange(K)[:, None]
        uj = u[kk, j]  # (K, N, 2)
        ej = e[kk, j, np.arange(len(mean))[None, :]]  # (K, N, 2)
        a = start[kk, j] + (ej[..., 0] * uj[..., 0] + ej[..., 1] * uj[..., 1])
        p = ej[..., 0] * uj[..., 1] - ej[..., 1] * uj[..., 0]
        dist = np.sqrt(d2[kk, j, np.arange(len(mean))[None, :]])
        # nearest to an interior vertex (the outside of a turn): the path is straightened
        # there, with the mean beside the vertex at its true distance (not on the first
        # segment's line extended past the vertex, which would put it nearer the path)
        tj, lj = t[kk, j, np.arange(len(mean))[None, :]], length[kk, j]
        vertex = ((tj >= lj) & (j < T - 2)) | ((tj <= 0.0) & (j > 0))
        a = np.where(vertex, start[kk, j] + tj, a)
        p = np.where(vertex, dist, p)
        L = start[:, -1:]  # (K, 1)
        spacing = L / (T - 1)
    else:
        a = e0[:, 0, :, 0]
        p = -e0[:, 0, :, 1]
        dist = np.hypot(a, p)
        L = np.zeros((K, 1))
        spacing = np.zeros((K, 1))
    s = np.broadcast_to(std, a.shape)
    across = _mass((-R - p) / s, (R - p) / s)
    along = _mass(-a / s, (L - a) / s)
    cut = R + CUT_STD * s
    # a half disc farther than the cut from the mean holds nothing (its end pose is its centre)
    near0 = np.hypot(e0[:, 0, :, 0], e0[:, 0, :, 1]) <= cut
    near1 = np.hypot(e0[:, -1, :, 0], e0[:, -1, :, 1]) <= cut
    # and one the mean is CAP_STD std ahead of (behind, at the far end) holds below 1e-9
    near0 &= a < CAP_STD * s
    near1 &= a - L > -CAP_STD * s
    pg = (along * across + np.where(near0, _half_disc(a, p, s, R, -1.0), 0.0)
          + np.where(near1, _half_disc(a - L, p, s, R, 1.0), 0.0))
    pg = np.minimum(pg, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        looks_rect = np.where(spacing > 0, along * _chord_mean(p, s, R) / np.where(spacing > 0, spacing, 1.0), 0.0)
    looks = np.clip(looks_rect, pg, T * pg)
    far = dist > cut
    return np.where(far, 0.0, pg), np.where(far, 0.0, looks)


def escort_looks(P: np.ndarray, mean: np.ndarray, std: np.ndarray, R: float,
                 p_D: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """One escort's additive terms per (sample, object): ``log(1 - P_e)`` (P_e the
    probability it detects the object at least once) and ``p_D n_e`` (its expected
    detections).  P: (K, T, 2) -> two (K, N)."""
    pg, looks = corridor(P, mean, std, R)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(pg > 0, looks / np.where(pg > 0, pg, 1.0), 1.0)
    pe = pg * -np.expm1(c * math.log1p(-p_D)) if p_D < 1.0 else pg
    return np.log1p(-np.minimum(pe, 1.0 - 1e-15)), p_D * looks


def predicted_info(info: np.ndarray, log_miss: np.ndarray, detections: np.ndarray, noise_std: float,
                   max_looks: float) -> np.ndarray:
    """Information 1 / E[v'] after the plan from the summed per-escort terms.

    info: (N,) current (isotropic-equivalent) information; log_miss, detections: (..., N)
    sums over the escorts of :func:`escort_looks`; max_looks: every escort pose planned
    (caps the looks given a detection).  Where log_miss is 0 the information is returned
    unchanged, exactly."""
    P = -np.expm1(log_miss)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.clip(np.where(P > 0, detections / np.where(P > 0, P, 1.0), 1.0), 1.0, max_looks)
    v = 1.0 / info
    ev = (1.0 - P) * v + P / (info + c * noise_std**-2)
    return np.where(log_miss == 0.0, info, 1.0 / ev)

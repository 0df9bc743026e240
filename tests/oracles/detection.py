"""Test oracles and benchmarks of :mod:`escortopt.detection`: the mathematics of
detection-aware escorts (docs/model.md) that no planner reaches, kept for the tests (``tests/test_detection.py``,
``tests/test_prediction.py``).  Nothing in the product (:mod:`escortopt`, :mod:`escortopt.solvers`,
:mod:`escortopt.studies`) imports it.

Notation as in :mod:`escortopt.detection`.

**In range.** The distance ``r = |o - c|`` of ``o ~ N(mu, s^2 I)`` is Rice distributed, so::

    P_in = P(|o - c| <= R) = 1 - Q_1(a, b) = int_0^R (r/s^2) exp(-(r - d)^2/(2 s^2)) i0e(r d/s^2) dr

(``Q_1`` the Marcum Q function, ``i0e(z) = exp(-z) I_0(z)``).  :func:`p_in_reference` uses
scipy's non-central chi-square; :func:`p_in` (numpy) and :func:`p_in_kernel` (numba) a
16-node Gauss-Legendre rule on a window of the integral (see :func:`p_in`), good to
``P_IN_MAX_ERROR``.  The probability that a look detects the object is ``P = p_D P_in``.

**Value of a look.** :func:`expected_posterior_variance` and :func:`look_information`.

**References of the product's formulas.** :func:`measurement_update` (the Kalman update
for a full covariance, which :class:`escortopt.belief.Belief` does in information form),
:func:`leftover_mass` (how much of the moment-matched Gaussian after a miss sits back
inside the disc just searched) and :func:`expected_avoid_full` (one term of
:func:`escortopt.detection.log_avoid_closed_full`).

**Detected along a plan.**  Looks at one object are strongly
correlated, so ``1 - prod_t (1 - P_t)`` is far too high (0.998 against a Monte Carlo 0.654).
:func:`count_distribution` gives the distribution of the number of planned poses within R
of the object by rays from the mean (exact in the radius, a midpoint rule in the angle);
:func:`p_detected_any` and :func:`expected_variance_after` (the expected posterior variance
over the plan) are sums over it, to ``P_ANY_MAX_ERROR`` and ``VAR_AFTER_MAX_REL_ERROR``;
:func:`p_detected_any_kernel` and :func:`count_distribution_kernel` are the numba versions,
and :func:`bench_estimators` compares them with the alternatives (best look, independent
looks, Gauss-Hermite, common random numbers).  The planners' estimator is the corridor of
:mod:`escortopt.prediction`, checked against these.

All numpy functions broadcast over leading axes.  The compiled functions here call only
compiled functions of this file (numba's cache tracks a function's own file only).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import fft, special, stats

from escortopt.detection import _det2, _inv2, _sym, binary_entropy, disc_mass, miss_update

# --- constants ------------------------------------------------------------------------

P_IN_NODES = 16
"""Gauss-Legendre nodes of :func:`p_in` and :func:`p_in_kernel`."""

P_IN_WINDOW = 7.5
"""Half-width, in units of s, of the window about d that :func:`p_in` integrates over;
the mass of the Rice density outside the window is below exp(-7.5^2/2) = 6.1e-13."""

P_IN_MAX_ERROR = 1e-11
"""Bound on |p_in - p_in_reference| (and on |p_in_kernel - p_in_reference|) over all
(a, b): measured 5.1e-12 on 250,000 random (a, b) in [0, 20] x [0, 25] plus exponentially
distributed ones (mean 30) and a grid up to a, b = 1000 (worst near a = b = 8.3, where the
window is longest).  The plain 16-node rule on [0, R], with no window, is off by up to 2.7
(it misses a narrow Rice density altogether when s << R)."""

I0E_REL_ERROR = 5e-15
"""Bound on the relative error of :func:`i0e_kernel` against scipy.special.i0e, measured
on x in [0, 1e8] (see the tests): 2.4e-15 (scipy's own error is about 1e-15)."""

_GL_X, _GL_W = np.polynomial.legendre.leggauss(P_IN_NODES)


# --- probability in range -------------------------------------------------------------

def p_in_reference(d, s, R):
    """P(|o - c| <= R) for o ~ N(mu, s^2 I), d = |mu - c| (m), s (m, > 0), R (m):
    ``scipy.stats.ncx2.cdf((R/s)^2, 2, (d/s)^2)``.

    At d = 0 the distance is Rayleigh and the value is the central chi-square's
    ``1 - exp(-b^2/2)``, taken directly (as ``-expm1``, exact to rounding).
    """
    d, s, R = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (d, s, R)))
    b2 = (R / s) ** 2
    with np.errstate(invalid="ignore"):
        out = stats.ncx2.cdf(b2, 2, (d / s) ** 2)
    return np.where(d == 0, -np.expm1(-0.5 * b2), out)[()]


def _window(a, b):
    """Integration interval (lo, hi) and which side: the Rice integral over [lo, b] if
    ``inside``, else 1 minus the integral over [b, hi].  The window is
    [max(0, a - W), a + W], W = P_IN_WINDOW, and the shorter side of b is integrated."""
    lo = np.maximum(0.0, a - P_IN_WINDOW)
    hi = a + P_IN_WINDOW
    inside = b - lo <= hi - b
    left = np.where(inside, lo, np.clip(b, lo, hi))
    right = np.where(inside, np.clip(b, lo, hi), hi)
    return left, right, inside


def p_in(d, s, R):
    """P_in of :func:`p_in_reference`, to ``P_IN_MAX_ERROR``, by 16-node Gauss-Legendre.

    In the scaled variable rho = r/s the integral is ::

        P_in = int_0^b rho exp(-(rho - a)^2/2) i0e(a rho) drho

    whose integrand is the Rice density (total mass 1).  Its mass outside
    [a - W, a + W] (W = ``P_IN_WINDOW``) is at most P(|o - mu| > W s) = exp(-W^2/2), so the
    rule integrates over the part of the window on the shorter side of b: [max(0, a - W), b]
    for P_in itself, or [b, a + W] for the complement 1 - P_in.  Both keep 16 nodes
    within a few s of the density's bulk whatever a and b are.
    """
    d, s, R = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (d, s, R)))
    a, b = d / s, R / s
    left, right, inside = _window(a, b)
    half = 0.5 * (right - left)
    rho = (0.5 * (right + left))[..., None] + half[..., None] * _GL_X
    f = rho * np.exp(-0.5 * (rho - a[..., None]) ** 2) * special.i0e(a[..., None] * rho)
    part = half * (f @ _GL_W)
    return np.where(inside, part, 1.0 - part)[()]


def dp_in_dd(d, s, R):
    """dP_in/dd = -(R/s^2) exp(-(d - R)^2/(2 s^2)) i1e(d R/s^2), in m^-1.

    (dQ_1(a, b)/da = b exp(-(a^2 + b^2)/2) I_1(ab), and d = a s.)  The gradient of P_in
    with respect to the escort position c is ``-dp_in_dd * u``.
    """
    d, s, R = (np.asarray(x, dtype=float) for x in (d, s, R))
    return -(R / s**2) * np.exp(-0.5 * ((d - R) / s) ** 2) * special.i1e(d * R / s**2)


# --- compiled P_in ----------------------------------------------------------------------

_I0E_SPLIT = 8.0


def _chebyshev_coefficients(f, degree: int) -> np.ndarray:
    """Coefficients of the degree-``degree`` Chebyshev interpolant of f on [-1, 1], by a
    DCT-II of f at the Chebyshev points of the first kind (numpy's chebinterpolate is
    about ten times less accurate here)."""
    n = degree + 1
    c = fft.dct(f(np.cos(np.pi * (np.arange(n) + 0.5) / n)), type=2) / n
    c[0] *= 0.5
    return c


def _i0e_series(x):
    """exp(-x) I_0(x) on [0, 8] from I_0(x) = sum_k (x^2/4)^k / (k!)^2: positive terms (no
    cancellation), 60 of them (the last below 1e-40 of the sum at x = 8)."""
    t = 0.25 * x * x
    term = np.ones_like(x)
    total = np.ones_like(x)
    for k in range(1, 60):
        term = term * t / (k * k)
        total = total + term
    return total * np.exp(-x)


def _i0e_coefficients(lo_degree: int = 28, hi_degree: int = 22) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev coefficients of i0e(x) in t = x/4 - 1 on [0, 8] (from the power series),
    and of sqrt(x) i0e(x), which tends to 1/sqrt(2 pi), in t = 16/x - 1 on [8, inf) (from
    scipy.special.i0e).  The last coefficients are below 1e-16."""
    lo = _chebyshev_coefficients(lambda t: _i0e_series(0.5 * _I0E_SPLIT * (t + 1.0)), lo_degree)
    def scaled(t):
        x = 2 * _I0E_SPLIT / (t + 1.0)
        return np.sqrt(x) * special.i0e(x)

    hi = _chebyshev_coefficients(scaled, hi_degree)
    return lo, hi


_I0E_LO, _I0E_HI = _i0e_coefficients()  # frozen into the compiled (and disk-cached) kernels


@njit(cache=True)
def _clenshaw(coef, t):
    """sum_k coef[k] T_k(t) by Clenshaw's recurrence."""
    b1 = 0.0
    b2 = 0.0
    for k in range(len(coef) - 1, 0, -1):
        b1, b2 = coef[k] + 2.0 * t * b1 - b2, b1
    return coef[0] + t * b1 - b2


@njit(cache=True)
def i0e_kernel(x):
    """exp(-|x|) I_0(x) to ``I0E_REL_ERROR``: a degree-28 Chebyshev series on [0, 8] and
    a degree-22 series of sqrt(x) i0e(x) in 16/x - 1 beyond (numba-compatible)."""
    x = abs(x)
    if x <= _I0E_SPLIT:
        return _clenshaw(_I0E_LO, 0.25 * x - 1.0)
    return _clenshaw(_I0E_HI, 2.0 * _I0E_SPLIT / x - 1.0) / math.sqrt(x)


@njit(cache=True)
def p_in_kernel(d, s, R):
    """Scalar P_in(d, s, R) with the rule of :func:`p_in` (same window, same 16 nodes),
    callable from other njit code; within ``P_IN_MAX_ERROR`` of :func:`p_in_reference`."""
    a = d / s
    b = R / s
    lo = max(0.0, a - P_IN_WINDOW)
    hi = a + P_IN_WINDOW
    if b <= lo:
        return 0.0
    if b >= hi:
        return 1.0
    inside = b - lo <= hi - b
    left, right = (lo, b) if inside else (b, hi)
    half = 0.5 * (right - left)
    mid = 0.5 * (right + left)
    acc = 0.0
    for k in range(P_IN_NODES):
        rho = mid + half * _GL_X[k]
        acc += _GL_W[k] * rho * math.exp(-0.5 * (rho - a) ** 2) * i0e_kernel(a * rho)
    acc *= half
    return acc if inside else 1.0 - acc


# --- value of a look ------------------------------------------------------------------

def expected_posterior_variance(P, lam, sigma):
    """Expected per-axis posterior variance (m^2) after one look that detects the object
    with probability P (= p_D P_in): ``(1 - P)/lam + P/(lam + sigma^-2)``.

    lam: prior information (m^-2); sigma: measurement noise std (m).  A miss is counted as
    no information and a detection as one Kalman update, with the detection independent
    of where the object is.  By Jensen's inequality (1/x is convex) this is at least the
    ``1/(lam + P sigma^-2)`` of adding the expected information, which is optimistic.
    """
    P, lam = np.asarray(P, dtype=float), np.asarray(lam, dtype=float)
    return (1.0 - P) / lam + P / (lam + np.asarray(sigma, dtype=float) ** -2)


def look_information(P_in, p_D, lam, sigma):
    """Information (nats) of one look about an object in 2D::

        I(X; D, Z) = I(X; D) + P I(X; Z | D = 1)
                   = [h(P) - P_in h(p_D)] + P log((lam + sigma^-2)/lam),   P = p_D P_in.

    The first term is exact: D is Bernoulli(P), and given X it is Bernoulli(p_D) inside the
    disc and 0 outside, so H(D | X) = P_in h(p_D).  It is the value of searching, largest
    at P_in = 1/2 only when p_D = 1 (in general at P_in = 1/(p_D (1 + exp(h(p_D)/p_D))),
    the Z-channel's capacity-achieving input: 0.4 for p_D = 0.5).
    The second term is the MI-UCB gain of one measurement (noise sigma) on an isotropic
    Gaussian of information lam: it treats X | D = 1 as the prior Gaussian.  X | D = 1 is
    the prior truncated to the disc, whose covariance is smaller (a Gaussian conditioned on
    a convex set), so the exact term is smaller: the formula is an upper bound (2.71
    against 3.26 nats for s = 5, R = 10, d = 5, sigma = 1, by Monte Carlo in the tests).
    P_in, p_D: probabilities; lam: prior information (m^-2); sigma: noise std (m), inf
    for the search term alone.
    """
    P_in = np.asarray(P_in, dtype=float)
    p_D = np.asarray(p_D, dtype=float)
    lam = np.asarray(lam, dtype=float)
    P = p_D * P_in
    search = binary_entropy(P) - P_in * binary_entropy(p_D)
    return search + P * np.log1p(np.asarray(sigma, dtype=float) ** -2 / lam)


# --- references of the product formulas ----------------------------------------------

def measurement_update(mu, S, y, sigma):
    """Kalman update of N(mu, S) with one position measurement y = o + N(0, sigma^2 I).

    With H = I the gain is K = S (S + sigma^2 I)^-1 and the posterior ::

        mu' = mu + K (y - mu),   S' = (I - K) S = sigma^2 (S + sigma^2 I)^-1 S,

    which is symmetric (S and (S + sigma^2 I)^-1 commute) with eigenvalues
    lambda sigma^2/(lambda + sigma^2) > 0.  For S = s^2 I it is the information-form update
    of :class:`escortopt.belief.Belief`.  mu, y: (..., 2); S: (..., 2, 2); sigma: (...) m.
    """
    mu, y, S = (np.asarray(x, dtype=float) for x in (mu, y, S))
    s2 = np.asarray(sigma, dtype=float) ** 2
    G = _inv2(S + s2[..., None, None] * np.eye(2))
    K = S @ G
    mean = mu + np.einsum("...ij,...j->...i", K, y - mu)
    return mean, _sym(s2[..., None, None] * (G @ S))


def leftover_mass(mu, S, c, R, p_D=1.0):
    """Mass that the moment-matched Gaussian after a miss puts back inside the disc just
    searched: disc_mass(miss_update(mu, S, c, R, p_D), c, R).

    The exact posterior's mass there is (1 - p_D) P_D / Z (0 for p_D = 1); the excess over
    that is what a small mixture per object would remove.  mu, S: the belief BEFORE the
    miss.  -> (...).
    """
    mean, cov = miss_update(mu, S, c, R, p_D)
    return disc_mass(mean, cov, c, R)


def expected_avoid_full(x, mu, S, p_obstacle: float, r_obj: float):
    """E over o ~ N(mu, S) of P_avoid(x, o) = 1 - P_O exp(-|x - o|^2/(2 r_O^2))::

        1 - P_O r_O^2 / sqrt(det(r_O^2 I + S)) exp(-e' (r_O^2 I + S)^-1 e / 2),  e = x - mu

    (the Gaussian kernel convolved with the belief).  x: (..., 2) positions; mu: (N, 2);
    S: (N, 2, 2) -> (..., N).
    """
    x, mu, S = (np.asarray(t, dtype=float) for t in (x, mu, S))
    B = S + r_obj**2 * np.eye(2)
    Bi = _inv2(B)
    e = x[..., None, :] - mu
    quad = np.einsum("...ni,nij,...nj->...n", e, Bi, e)
    return 1.0 - p_obstacle * r_obj**2 / np.sqrt(_det2(B)) * np.exp(-0.5 * quad)


# --- detected along a plan: several looks at one object ----------------------------------
#
# Looks at one object are strongly correlated: whether the object lies within R of pose
# x_t and of pose x_t' are nearly the same event when the poses are close.  With the
# poses x_1..x_M of all escorts over the horizon (their order irrelevant) and
# n(o) = #{t : |o - x_t| < R} the number of poses that have the object in range, every
# prediction below is an expectation over o ~ N(mu, s^2 I) of a function of n(o) alone:
#
#     P_any = E[1 - (1 - p_D)^n(o)]                (detected at least once)
#     V     = E[h(n(o))],  h(n) = E_{k ~ Bin(n, p_D)}[1/(lam + k sigma^-2)]
#
# (V: the expected per-axis posterior variance after the plan, a detection counted as one
# measurement of noise sigma, a miss as no information).  So the distribution of n(o) is
# the thing to estimate: :func:`count_distribution`.

PLAN_RAYS = 64
"""Rays of :func:`count_distribution` (and of everything built on it) by default.  The
error falls like 1/N where the union's boundary passes through the mean and like N^-1.5
elsewhere; on 3000 :func:`bench_cases` (seed 7) against 16384 rays the max |error| of
P_any is 0.042 / 0.018 / 0.0041 / 0.0021 for 16 / 32 / 64 / 128 rays (mean 1.4e-3, 4.6e-4,
1.5e-4, 5e-5), at a cost proportional to N (64 rays: about twice M evaluations of
:func:`p_in_kernel`; see :func:`bench_estimators`)."""

P_ANY_MAX_ERROR = 0.012
"""Bound on |p_detected_any - truth| with ``PLAN_RAYS`` rays for any geometry.  The worst
case is a mean on the boundary of the union (the integrand in the angle then has a
step): measured 0.011 on 200,000 single poses with s in [0.3, 10] m, R = 10 m and the
mean within 3 s of the circle (0.024 with 32 rays), and 0.0080 on 3000 escort plans of
:func:`bench_cases` with the mean moved onto a random pose's circle."""

P_ANY_TYPICAL_ERROR = 0.005
"""Bound on |p_detected_any - truth| with ``PLAN_RAYS`` rays on realistic plans
(:func:`bench_cases`: s 1-7 m, 1-3 escorts of 20 poses 4 m apart, 0-20 m from the mean,
p_D 1 or 0.7): max 0.0041 on 3000 cases against 16384 rays (which are within 4.2e-6 of
8192 rays and within 2.6 Monte Carlo standard errors of 400,000 draws on 240 cases)."""

VAR_AFTER_MAX_REL_ERROR = 0.012
"""Bound on |expected_variance_after - truth| / s^2 with ``PLAN_RAYS`` rays, any geometry:
V - s^2 is a sum of the count probabilities times h(n) - h(0), all in (-s^2, 0], so it
inherits the error of the count distribution; measured 0.0038 on 3000 realistic cases
and 0.0076 with the mean on a pose's circle (relative to s^2)."""


PLAN_CUTOFF = 8.6
"""A pose farther than R + PLAN_CUTOFF s from the mean is dropped: every ray's interval
then starts beyond 8.6 s, where the Rayleigh survival exp(-8.6^2/2) = 9e-17 is rounding."""


@njit(cache=True)
def _count_rays(mx, my, s, poses, R, n_rays, hist, lo, hi, vx, vy, union):
    """Add to ``hist`` (length >= M + 1) the probability of each count n(o), o ~ N((mx, my),
    s^2 I), by ``n_rays`` rays from the mean (the rule of :func:`count_distribution`);
    lo, hi, vx, vy: scratch of length >= M.  With ``union`` only whether n = 0 is
    resolved: hist[0] is P(n = 0) and hist[1] gets all of P(n >= 1) (fewer exponentials).

    Along the ray o = mu + r e(th) the disc about x_t is the interval of r where
    r^2 - 2 r e.v + |v|^2 < R^2 (v = x_t - mu): r in (e.v - q, e.v + q), q = sqrt(R^2 - (e x v)^2),
    cut at r = 0.  The ends are kept sorted by insertion as they come (poses along a path
    arrive nearly in order), then merged in one sweep; the Rayleigh survival
    G(r) = exp(-r^2/(2 s^2)) gives each piece between two ends its exact mass.  Poses beyond
    R + ``PLAN_CUTOFF`` s are dropped first; with none left the count is 0.
    """
    M0 = poses.shape[0]
    far = R + PLAN_CUTOFF * s
    M = 0
    for t in range(M0):
        ux = poses[t, 0] - mx
        uy = poses[t, 1] - my
        if ux * ux + uy * uy < far * far:
            vx[M] = ux
            vy[M] = uy
            M += 1
    if M == 0:
        hist[0] += 1.0
        return
    R2 = R * R
    inv = 0.5 / (s * s)
    w = 1.0 / n_rays
    step = 2.0 * math.pi / n_rays
    ch, sh = math.cos(step), math.sin(step)
    ex, ey = math.cos(0.5 * step), math.sin(0.5 * step)
    for _ in range(n_rays):
        k = 0
        for t in range(M):
            c = ex * vy[t] - ey * vx[t]
            D = R2 - c * c
            if D <= 0.0:
                continue
            q = math.sqrt(D)
            b = ex * vx[t] + ey * vy[t]
            h = b + q
            if h <= 0.0:
                continue
            lval = b - q
            if lval < 0.0:
                lval = 0.0
            i = k
            while i > 0 and lo[i - 1] > lval:
                lo[i] = lo[i - 1]
                i -= 1
            lo[i] = lval
            i = k
            while i > 0 and hi[i - 1] > h:
                hi[i] = hi[i - 1]
                i -= 1
            hi[i] = h
            k += 1
        i = 0
        j = 0
        n = 0
        G = 1.0
        while j < k:
            if i < k and lo[i] <= hi[j]:
                r = lo[i]
                i += 1
                dn = 1
            else:
                r = hi[j]
                j += 1
                dn = -1
            if union and n + dn > 0 and n > 0:  # within the union: not an end of it
                n += dn
                continue
            Gn = math.exp(-r * r * inv)
            hist[min(n, 1) if union else n] += w * (G - Gn)
            G = Gn
            n += dn
        hist[0] += w * G
        ex, ey = ex * ch - ey * sh, ex * sh + ey * ch


@njit(cache=True)
def count_distribution_kernel(mx, my, var, poses, R, n_rays=PLAN_RAYS):
    """P(n(o) = n), n = 0..M, for o ~ N((mx, my), var I) and poses (M, 2): the rule of
    :func:`count_distribution` (numba; callable from other njit code)."""
    M = poses.shape[0]
    hist = np.zeros(M + 1)
    lo, hi, vx, vy = np.empty(M), np.empty(M), np.empty(M), np.empty(M)
    _count_rays(mx, my, math.sqrt(var), poses, R, n_rays, hist, lo, hi, vx, vy, False)
    return hist


@njit(cache=True)
def p_detected_any_kernel(mx, my, var, poses, R, p_D=1.0, n_rays=PLAN_RAYS):
    """Scalar :func:`p_detected_any` (numba; callable from other njit code): belief
    N((mx, my), var I), poses (M, 2) m, range R m, detection probability p_D."""
    M = poses.shape[0]
    hist = np.zeros(M + 1)
    lo, hi, vx, vy = np.empty(M), np.empty(M), np.empty(M), np.empty(M)
    _count_rays(mx, my, math.sqrt(var), poses, R, n_rays, hist, lo, hi, vx, vy, p_D >= 1.0)
    if p_D >= 1.0:
        return 1.0 - hist[0]
    keep = 1.0 - p_D
    miss = 0.0
    f = 1.0
    for n in range(len(hist)):
        miss += hist[n] * f
        f *= keep
    return 1.0 - miss


def _ray_directions(n_rays: int) -> np.ndarray:
    th = 2.0 * np.pi * (np.arange(n_rays) + 0.5) / n_rays
    return np.stack([np.cos(th), np.sin(th)], -1)


_RAY_BUDGET = 1 << 21
"""Items times rays times ends per chunk of :func:`count_distribution` (a few tens of MB)."""


def count_distribution(mean, var, poses, R, n_rays: int = PLAN_RAYS):
    """Distribution of the number n(o) of planned poses within R of the object, o ~ N(mu, s^2 I):
    P(n = 0), ..., P(n = M) over (M + 1).

    The poses x_1..x_M are all the escorts' planned poses (order irrelevant).  In polar
    coordinates about the mean, o = mu + r e(th) with th uniform and r Rayleigh(s)
    independent, the disc about x_t is the interval of r with |r e - v_t| < R (v_t = x_t - mu)::

        r in (e.v_t - q_t, e.v_t + q_t),   q_t = sqrt(R^2 - (e x v_t)^2)   (none if negative),

    cut at r = 0.  Given th the count is piecewise constant in r between the sorted ends
    r_(1) <= ... <= r_(2M), and the Rayleigh survival G(r) = exp(-r^2/(2 s^2)) gives each
    piece its exact mass, so ::

        P(n = j) = (1/N) sum_{rays} sum_{pieces with count j} [G(r_(k)) - G(r_(k+1))]

    is exact in r and a midpoint (periodic trapezoidal) rule of N = n_rays nodes in th.  The
    integrand in th is continuous, with square-root kinks where a ray grazes the union's
    boundary, so the error falls like N^-1.5, and a step where the boundary passes through
    the mean, where it falls like 1/N (see ``PLAN_RAYS``, ``P_ANY_MAX_ERROR``).  Every
    P(n = j) is >= 0 and they sum to 1 exactly.  The estimate is continuous and piecewise
    smooth in the poses (an end r = e.v +- q moves with d r/d x_t = e -+ ((e x v)/q) e_perp,
    e_perp = (-e_y, e_x)), so finite differences work; no analytic gradient is given, and
    one would have integrable 1/q spikes where a ray grazes a disc.  The mean count
    sum_j j P(n = j) is the same rule applied to sum_t P_in(d_t).

    mean: (..., 2) m; var: (...) m^2; poses: (..., M, 2) m (broadcast together: objects
    (N, 2) against pose sets (K, 1, M, 2) give (K, N)); R: m.  -> (..., M + 1).
    Vectorised numpy (a sort per ray); :func:`count_distribution_kernel` is the same rule
    in numba, one item at a time.
    """
    mean, var, poses = (np.asarray(x, dtype=float) for x in (mean, var, poses))
    M = poses.shape[-2]
    shape = np.broadcast_shapes(mean.shape[:-1], var.shape, poses.shape[:-2])
    mu = np.broadcast_to(mean, (*shape, 2)).reshape(-1, 2)
    s2 = np.broadcast_to(var, shape).reshape(-1)
    X = np.broadcast_to(poses, (*shape, M, 2)).reshape(-1, M, 2)
    e = _ray_directions(n_rays)
    events = np.concatenate([np.ones(M, np.int64), -np.ones(M, np.int64)])
    hist = np.zeros(len(s2) * (M + 1))
    step = max(1, _RAY_BUDGET // (n_rays * 2 * max(M, 1)))
    for a in range(0, len(s2), step):
        z = slice(a, a + step)
        v = X[z, None, :, :] - mu[z, None, None, :]  # (I, 1, M, 2)
        b = v[..., 0] * e[:, None, 0] + v[..., 1] * e[:, None, 1]  # (I, N, M)
        c = v[..., 1] * e[:, None, 0] - v[..., 0] * e[:, None, 1]
        D = R * R - c * c
        q = np.sqrt(np.maximum(D, 0.0))
        hit = (D > 0) & (b + q > 0)
        ends = np.concatenate([np.where(hit, np.maximum(b - q, 0.0), np.inf), np.where(hit, b + q, np.inf)], -1)
        order = np.argsort(ends, axis=-1, kind="stable")  # ties: every entry before every exit
        ends = np.take_along_axis(ends, order, -1)
        count = np.cumsum(events[order], -1)  # the count on the piece after each end
        G = np.exp(-ends * ends / (2.0 * s2[z, None, None]))
        mass = G - np.concatenate([G[..., 1:], np.zeros((*G.shape[:-1], 1))], -1)
        item = np.arange(a, a + len(G))[:, None, None] * (M + 1)
        hist += np.bincount((item + count).ravel(), mass.ravel(), minlength=len(hist)) / n_rays
        first = np.arange(a, a + len(G)) * (M + 1)  # the piece (0, r_(1)), count 0
        hist[first] += (1.0 - G[..., 0]).sum(-1) / n_rays
    return hist.reshape((*shape, M + 1))


def p_detected_any(mean, var, poses, R, p_D=1.0, n_rays: int = PLAN_RAYS):
    """Probability that the plan detects the object at least once::

        P_any = E_o[1 - prod_t (1 - p_D 1[|o - x_t| < R])] = 1 - sum_n P(n) (1 - p_D)^n

    with P(n) from :func:`count_distribution` (the looks independent given o, each
    detecting an in-range object with probability p_D).  Within ``P_ANY_MAX_ERROR`` of the
    truth.  Neither the best single look p_D max_t P_in(d_t) (a lower bound, too low) nor
    1 - prod_t (1 - p_D P_in(d_t)) (looks taken as independent; an upper bound, far too
    high) is a usable stand-in: see :func:`bench_estimators`.

    mean: (..., 2) m; var: (...) m^2; poses: (..., M, 2) m; R: m; p_D: scalar or (...).
    -> (...).
    """
    hist = count_distribution(mean, var, poses, R, n_rays)
    # sum_{n >= 1} P(n) (1 - (1 - p_D)^n), not 1 - sum_n P(n) (1 - p_D)^n: the same sum when
    # P sums to 1, but exactly 0 with p_D = 0 or no pose in reach (the other form gave
    # 1.1e-16 on an AVX2 machine: P's rounding depends on numpy's SIMD target)
    gain = 1.0 - (1.0 - np.asarray(p_D, dtype=float))[..., None] ** np.arange(1, hist.shape[-1])
    return np.sum(hist[..., 1:] * gain, -1)[()]


def variance_weights(var, p_D, noise_std, M: int):
    """h(n) = E_{k ~ Bin(n, p_D)}[1/(lam + k sigma^-2)], n = 0..M, lam = 1/var: the expected
    per-axis posterior variance (m^2) of an object seen from n in-range poses, each look
    detecting it with probability p_D and a detection a measurement of noise sigma.
    var, p_D: scalars or (...) -> (..., M + 1)."""
    lam = 1.0 / np.asarray(var, dtype=float)[..., None, None]
    n = np.arange(M + 1)
    pmf = stats.binom.pmf(n[None, :], n[:, None], np.asarray(p_D, dtype=float)[..., None, None])  # (..., n, k)
    return np.sum(pmf / (lam + n * float(noise_std) ** -2), -1)


def expected_variance_after(mean, var, poses, R, p_D=1.0, noise_std=1.0, n_rays: int = PLAN_RAYS):
    """Expected per-axis posterior variance (m^2) of the object after the plan::

        V = E[1/(lam + k sigma^-2)] = sum_n P(n) h(n),   k | n ~ Bin(n, p_D),  lam = 1/s^2

    (P(n) from :func:`count_distribution`, h from :func:`variance_weights`): each detection
    a measurement of noise sigma, a miss no information (as in
    :func:`expected_posterior_variance`, of which this is the many-look version; for one
    pose they agree).  Within ``VAR_AFTER_MAX_REL_ERROR`` s^2 of the truth.  The paper's
    prediction 1/(lam + n(mu) sigma^-2), n(mu) the count at the mean
    (:func:`escortopt.belief.predicted_information`), and 1/(lam + E[k] sigma^-2) are both
    optimistic by Jensen's inequality.

    mean: (..., 2) m; var: (...) m^2; poses: (..., M, 2) m; R, noise_std: m; p_D: scalar
    or (...).  -> (...).
    """
    hist = count_distribution(mean, var, poses, R, n_rays)
    M = hist.shape[-1] - 1
    var = np.asarray(var, dtype=float)
    h = variance_weights(var, p_D, noise_std, M)
    return np.sum(hist * h, -1)[()]


# --- benchmark of the estimators of detection along a plan -----------------------------

@njit(cache=True)
def _variance_table(lam, w, p_D, M):
    """h(n) of :func:`variance_weights` for n = 0..M (numba): the binomial pmf in logs."""
    h = np.empty(M + 1)
    for n in range(M + 1):
        if p_D >= 1.0:
            h[n] = 1.0 / (lam + n * w)
            continue
        if p_D <= 0.0:
            h[n] = 1.0 / lam
            continue
        lp, lq = math.log(p_D), math.log1p(-p_D)
        acc = 0.0
        for k in range(n + 1):
            lg = math.lgamma(n + 1.0) - math.lgamma(k + 1.0) - math.lgamma(n - k + 1.0)
            acc += math.exp(lg + k * lp + (n - k) * lq) / (lam + k * w)
        h[n] = acc
    return h


@njit(cache=True)
def _counts_at(mx, my, s, poses, R, z):
    """n(o) at o = mu + s z_k for the nodes z (K, 2)."""
    K, M = z.shape[0], poses.shape[0]
    out = np.zeros(K, np.int64)
    R2 = R * R
    for k in range(K):
        ox, oy = mx + s * z[k, 0], my + s * z[k, 1]
        n = 0
        for t in range(M):
            dx, dy = poses[t, 0] - ox, poses[t, 1] - oy
            if dx * dx + dy * dy < R2:
                n += 1
        out[k] = n
    return out


@njit(cache=True)
def _candidate(kind, mx, my, var, poses, R, p_D, w_meas, z, zw, n_rays, with_var):
    """One candidate estimator of (P_any, V) for one item (see :func:`bench_estimators`).
    kind: 0 the paper's count at the mean, 1 the best single look, 2 independent looks,
    3 a fixed node set (z, zw), 4 rays.  V is NaN where the candidate has none, and only
    computed when with_var."""
    M = poses.shape[0]
    s = math.sqrt(var)
    lam = 1.0 / var
    keep = 1.0 - p_D
    V = np.nan
    if kind == 0:
        n = 0
        for t in range(M):
            if (poses[t, 0] - mx) ** 2 + (poses[t, 1] - my) ** 2 < R * R:
                n += 1
        return 1.0 - keep**n, 1.0 / (lam + n * w_meas)
    if kind == 1 or kind == 2:
        best = 0.0
        miss = 1.0
        pb = np.zeros(M + 1)  # Poisson-binomial distribution of the detections
        pb[0] = 1.0
        for t in range(M):
            P = p_D * p_in_kernel(math.hypot(poses[t, 0] - mx, poses[t, 1] - my), s, R)
            best = max(best, P)
            miss *= 1.0 - P
            if with_var and kind == 2:
                for j in range(t + 1, 0, -1):
                    pb[j] = pb[j] * (1.0 - P) + pb[j - 1] * P
                pb[0] *= 1.0 - P
        if kind == 1:
            return best, V
        if with_var:
            V = 0.0
            for j in range(M + 1):
                V += pb[j] / (lam + j * w_meas)
        return 1.0 - miss, V
    if kind == 4 and not with_var:
        return p_detected_any_kernel(mx, my, var, poses, R, p_D, n_rays), V
    if kind == 3:
        cnt = _counts_at(mx, my, s, poses, R, z)
        hist = np.zeros(M + 1)
        for k in range(len(cnt)):
            hist[cnt[k]] += zw[k]
    else:
        hist = count_distribution_kernel(mx, my, var, poses, R, n_rays)
    miss = 0.0
    f = 1.0
    for n in range(M + 1):
        miss += hist[n] * f
        f *= keep
    if with_var:
        h = _variance_table(lam, w_meas, p_D, M)
        V = 0.0
        for n in range(M + 1):
            V += hist[n] * h[n]
    return 1.0 - miss, V


@njit(cache=True)
def _run_candidate(kind, means, var, poses, m, R, p_D, w_meas, z, zw, n_rays, with_var):
    C = len(var)
    out = np.empty((C, 2))
    for i in range(C):
        a, b = _candidate(kind, means[i, 0], means[i, 1], var[i], poses[i, :m[i]], R, p_D[i], w_meas,
                          z, zw, n_rays, with_var)
        out[i, 0] = a
        out[i, 1] = b
    return out


@njit(cache=True)
def _mc_truth(means, var, poses, m, R, p_D, w_meas, z):
    """Monte Carlo of (P_any, V) per item over the standard normal draws z (K, 2), with
    their standard errors: E over o of 1 - (1 - p_D)^n(o) and of h(n(o))."""
    C = len(var)
    out = np.empty((C, 4))
    K = z.shape[0]
    for i in range(C):
        s = math.sqrt(var[i])
        cnt = _counts_at(means[i, 0], means[i, 1], s, poses[i, :m[i]], R, z)
        h = _variance_table(1.0 / var[i], w_meas, p_D[i], m[i])
        a1 = a2 = v1 = v2 = 0.0
        for k in range(K):
            f = 1.0 - (1.0 - p_D[i]) ** cnt[k]
            g = h[cnt[k]]
            a1 += f
            a2 += f * f
            v1 += g
            v2 += g * g
        out[i, 0] = a1 / K
        out[i, 1] = math.sqrt(max(a2 / K - (a1 / K) ** 2, 0.0) / K)
        out[i, 2] = v1 / K
        out[i, 3] = math.sqrt(max(v2 / K - (v1 / K) ** 2, 0.0) / K)
    return out


def bench_cases(n_cases: int = 240, seed: int = 2024, R: float = 10.0):
    """Realistic seeded cases for :func:`bench_estimators`: belief std s ~ U[1, 7] m; 1-3
    escorts (equally often), each with 20 poses 4 m apart (a 4 m/s escort over the 20 s
    horizon), straight or curved (constant turn of up to 0.15 rad per step, radius down to
    27 m), heading uniform; each escort's path passes a random pose of it at a distance
    U[0, 20] m from the belief mean in a uniform direction; p_D = 1 or 0.7.
    Returns means (C, 2), var (C,), poses (C, 60, 2) (padded), m (C,) poses used, p_D (C,)."""
    rng = np.random.default_rng(seed)
    means = np.zeros((n_cases, 2))
    var = rng.uniform(1.0, 7.0, n_cases) ** 2
    poses = np.zeros((n_cases, 60, 2))
    m = np.zeros(n_cases, np.int64)
    p_D = np.where(np.arange(n_cases) % 2 == 0, 1.0, 0.7)
    for i in range(n_cases):
        n_esc = 1 + (i // 2) % 3
        for j in range(n_esc):
            turn = 0.0 if rng.random() < 0.5 else rng.uniform(-0.15, 0.15)
            head = rng.uniform(0, 2 * np.pi) + turn * np.arange(20)
            path = np.cumsum(4.0 * np.stack([np.cos(head), np.sin(head)], -1), 0)
            th = rng.uniform(0, 2 * np.pi)
            anchor = path[rng.integers(20)]
            path += rng.uniform(0, 20) * np.array([np.cos(th), np.sin(th)]) - anchor
            poses[i, 20 * j:20 * j + 20] = path
        m[i] = 20 * n_esc
    return means, var, poses, m, p_D


def _gauss_hermite_2d(n: int):
    x, w = np.polynomial.hermite.hermgauss(n)
    z = np.sqrt(2.0) * np.stack(np.meshgrid(x, x, indexing="ij"), -1).reshape(-1, 2)
    return z, (w[:, None] * w[None, :]).ravel() / np.pi


def bench_estimators(n_cases: int = 240, mc_draws: int = 400_000, seed: int = 2024, noise_std: float = 1.0,
                     repeats: int = 3, verbose: bool = True) -> dict[str, dict[str, float]]:
    """Compare the estimators of P_any and V (the expected posterior variance after the plan)
    on :func:`bench_cases`, against Monte Carlo (``mc_draws`` standard normal draws per
    case, seeded, independent of every estimator's own draws) and against rays with 8192
    angles (converged: its difference to Monte Carlo is printed in MC standard errors).
    Prints, per candidate, the max and mean absolute error of P_any and of V/s^2, and the
    time per (object, pose set) of the compiled P_any alone (the hot path; mean over
    ``repeats`` runs on one core).  Not a test; returns the table as a dict.

    Candidates: the paper's count at the mean; the best single look p_D max_t P_in (a
    lower bound); independent looks (1 - prod(1 - P_t), and for V the Poisson-binomial
    count); a 12 x 12 Gauss-Hermite product rule and common random numbers with 64 and 256
    fixed draws (hard indicator, all counts at the nodes); rays with 16-128 angles
    (:func:`count_distribution`).
    """
    import time

    R = 10.0
    w_meas = noise_std**-2
    means, var, poses, m, p_D = bench_cases(n_cases, seed, R)
    rng = np.random.default_rng(seed + 1)
    z_mc = rng.standard_normal((mc_draws, 2))
    mc = _mc_truth(means, var, poses, m, R, p_D, w_meas, z_mc)
    none = np.zeros((1, 2))
    one = np.ones(1)
    crn = np.random.default_rng(seed + 2)
    z64, z256 = crn.standard_normal((64, 2)), crn.standard_normal((256, 2))
    gh = _gauss_hermite_2d(12)
    cands = {
        "paper (count at the mean)": (0, none, one, 0),
        "best look max P_t": (1, none, one, 0),
        "independent 1-prod(1-P_t)": (2, none, one, 0),
        "Gauss-Hermite 12x12": (3, *gh, 0),
        "CRN Monte Carlo 64": (3, z64, np.full(64, 1 / 64), 0),
        "CRN Monte Carlo 256": (3, z256, np.full(256, 1 / 256), 0),
        "rays 16": (4, none, one, 16),
        "rays 32": (4, none, one, 32),
        "rays 64": (4, none, one, 64),
        "rays 128": (4, none, one, 128),
    }
    ref = _run_candidate(4, means, var, poses, m, R, p_D, w_meas, none, one, 8192, True)
    table: dict[str, dict[str, float]] = {}
    if verbose:
        # an all-or-nothing Monte Carlo (SE 0) cannot tell p from 1 - 3/K (rule of three)
        zs = np.abs(ref - mc[:, [0, 2]]) / np.maximum(mc[:, [1, 3]], [3.0 / mc_draws, 1e-12])
        print(f"{n_cases} cases, Monte Carlo {mc_draws} draws (SE up to {mc[:, 1].max():.1e} in P_any); "
              f"rays 8192 - MC: max {zs[:, 0].max():.1f} SE (P_any), {zs[:, 1].max():.1f} SE (V)")
        print(f"{'candidate':28s} {'P_any vs MC':>17s} {'vs rays 8192':>17s} {'V/s^2 vs MC':>17s} "
              f"{'us/item':>8s}")
        print(f"{'':28s} {'max':>8s} {'mean':>8s} {'max':>8s} {'mean':>8s} {'max':>8s} {'mean':>8s}")
    for name, (kind, z, zw, rays) in cands.items():
        est = _run_candidate(kind, means, var, poses, m, R, p_D, w_meas, z, zw, rays, True)
        _run_candidate(kind, means[:2], var[:2], poses[:2], m[:2], R, p_D[:2], w_meas, z, zw, rays, False)
        t0 = time.perf_counter()
        for _ in range(repeats):
            _run_candidate(kind, means, var, poses, m, R, p_D, w_meas, z, zw, rays, False)
        us = (time.perf_counter() - t0) / repeats / n_cases * 1e6
        e_mc = np.abs(est[:, 0] - mc[:, 0])
        e_ref = np.abs(est[:, 0] - ref[:, 0])
        e_v = np.abs(est[:, 1] - mc[:, 2]) / var
        row = {"p_max": e_mc.max(), "p_mean": e_mc.mean(), "p_ref_max": e_ref.max(), "p_ref_mean": e_ref.mean(),
               "v_max": e_v.max(), "v_mean": e_v.mean(), "us": us}
        table[name] = row
        if verbose:
            print(f"{name:28s} {row['p_max']:8.4f} {row['p_mean']:8.4f} {row['p_ref_max']:8.4f} "
                  f"{row['p_ref_mean']:8.4f} {row['v_max']:8.4f} {row['v_mean']:8.4f} {us:8.2f}")
    return table


@njit(cache=True)
def p_detected_any_batch(means, var, poses, R, p_D, n_rays, out):
    """out[k, i] = :func:`p_detected_any_kernel` of object i (means (N, 2), var (N,))
    against pose set k (poses (K, M, 2)), in place (out (K, N))."""
    for k in range(poses.shape[0]):
        for i in range(means.shape[0]):
            out[k, i] = p_detected_any_kernel(means[i, 0], means[i, 1], var[i], poses[k], R, p_D, n_rays)

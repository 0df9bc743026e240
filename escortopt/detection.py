"""Detection-aware escorts (docs/model.md, Escorts that search): the mathematics, on its own.

The paper predicts a look with the mean-based indicator ``1[|x_e - mu| <= R_S]`` and lets a
look that finds nothing change nothing.  This module holds what a detection-aware
prediction and a negative-information update need: :class:`escortopt.belief.Belief` takes
its miss update (``belief.negative_information``), the PA's reward on such a belief its
full-covariance avoid term, and the planners' detection-aware prediction
(``planner.prediction = "detection"``) is :mod:`escortopt.prediction`, checked beside the
references here.

Notation: an object believed at ``N(mu, s^2 I)`` (or ``N(mu, S)``, S a full 2x2
covariance), an escort at ``c`` with sensing range ``R`` (= R_S), ``d = |mu - c|``,
``u = (mu - c)/d``, ``a = d/s``, ``b = R/s``, and ``p_D`` the probability of detecting an
object that is in range (the paper: 1).  Lengths in m, variances in m^2, information
(1/variance) in m^-2, entropies and information in nats.

The probability that an object is in range, the value of a look, the estimator of
"detected at least once" by rays from the mean and the benchmarks of the estimators are
test oracles, in :mod:`tests.oracles.detection` (no planner reaches them).

**A miss** (a look from ``c`` found nothing) multiplies the belief by ``1 - p_D 1_disc(x)``;
:func:`miss_update` moment-matches the result with a full covariance (closed form for an
isotropic belief, boundary integrals otherwise), :func:`miss_probability` is the miss's
probability Z and :func:`disc_mass` the mass of a full-covariance Gaussian in a disc.
A miss that the belief makes all but impossible (p_D = 1 and Z below 1e-300, say) still
gives a finite, positive definite moment match -- its limit, the mass piled against the
disc's edge -- but it says more about the belief being wrong than about the object.

**Avoid term with a full covariance.** :func:`log_avoid_closed_full` generalises
:func:`escortopt.satisfaction.log_avoid_closed` from ``s^2 I`` to ``S`` (each term the
Gaussian kernel convolved with the belief: the test oracle
:func:`tests.oracles.detection.expected_avoid_full`).

All numpy functions broadcast over leading axes.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import special, stats

# --- constants ------------------------------------------------------------------------

MISS_NUMERIC_REL_ERROR = 5e-9
"""Bound on the difference between the numerical (boundary-integral) and the closed-form
miss update for isotropic beliefs, relative to the covariance's largest entry C (or s^2
if larger; sqrt of that for the mean): 5.5e-10 measured on 3000 random cases with s in
[0.02, 20], d in [0, 60], R in [1, 30], p_D in [0.05, 1] (30% exactly 1).  The largest
differences are rounding, not quadrature: misses the belief makes all but impossible
(p_D = 1, the disc's edge hundreds of s beyond the mean), where the covariance is a small
difference of terms of order (R - d)^2."""

POLAR_MAX_NODES = 1 << 16
"""Cap on the angular nodes of the numerical disc integrals (:func:`_node_counts` asks for
8 pi max(R, d)/sigma_min, rounded up to a power of two), which binds only for beliefs
thinner than sigma_min = max(R, d)/2600 (4 mm for R = 10 m; a belief that thin comes
from chains of misses the belief made all but impossible).  A RuntimeWarning says so:
the result may then be inaccurate, even not positive definite."""

_LAG_X, _LAG_W = np.polynomial.laguerre.laggauss(24)


# --- value of a look ------------------------------------------------------------------

def binary_entropy(p):
    """h(p) = -p log p - (1 - p) log(1 - p), nats, with h(0) = h(1) = 0."""
    p = np.asarray(p, dtype=float)
    return -special.xlogy(p, p) - special.xlog1py(1.0 - p, -p)



# --- 2x2 helpers ------------------------------------------------------------------------

def _det2(M):
    return M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] * M[..., 1, 0]


def _inv2(M):
    """Inverse of (..., 2, 2) matrices by the adjugate."""
    out = np.empty(np.shape(M))
    out[..., 0, 0] = M[..., 1, 1]
    out[..., 1, 1] = M[..., 0, 0]
    out[..., 0, 1] = -M[..., 0, 1]
    out[..., 1, 0] = -M[..., 1, 0]
    return out / _det2(M)[..., None, None]


def _sym(M):
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def _eig2(S):
    """Smallest and largest eigenvalue of symmetric (..., 2, 2) matrices."""
    mid = 0.5 * (S[..., 0, 0] + S[..., 1, 1])
    rad = np.hypot(0.5 * (S[..., 0, 0] - S[..., 1, 1]), S[..., 0, 1])
    return mid - rad, mid + rad


# --- negative information: a miss -----------------------------------------------------

def _i1e_over_z(z):
    """i1e(z)/z, with its limit 1/2 at z = 0 (series 1/2 + z^2/16 below 1e-6)."""
    small = z < 1e-6
    safe = np.where(small, 1.0, z)
    return np.where(small, 0.5 * np.exp(-z) * (1.0 + z * z / 8.0), special.i1e(safe) / safe)


def _marcum_q_scaled(a, b):
    """Q_1(a, b) exp((b - a)^2/2) for a < b, without underflow.

    With rho = b + t and w = t (t + 2 delta)/2, delta = b - a > 0::

        Q_1 exp(delta^2/2) = int_0^inf exp(-w) (b + t) i0e(a (b + t)) / sqrt(delta^2 + 2 w) dw,

    a Gauss-Laguerre integral (24 nodes; relative error ~1e-16 for delta >= 5, checked
    against adaptive quadrature) used for delta >= 6.  Below, scipy's ncx2.sf times
    exp(delta^2/2) (at most e^18, no underflow).
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    delta = b - a
    out = np.empty(a.shape)
    near = delta < 6.0
    an, bn = a[near], b[near]
    out[near] = stats.ncx2.sf(bn * bn, 2, an * an) * np.exp(0.5 * (bn - an) ** 2)
    af, bf, df = a[~near][..., None], b[~near][..., None], delta[~near][..., None]
    root = np.sqrt(df * df + 2.0 * _LAG_X)
    t = 2.0 * _LAG_X / (root + df)
    out[~near] = np.sum(_LAG_W * (bf + t) * special.i0e(af * (bf + t)) / root, axis=-1)
    return out


def miss_update_isotropic(mu, var, c, R, p_D=1.0):
    """Moment-matched belief after a miss, closed form for N(mu, var I).

    The posterior is proportional to (1 - p_D 1_disc(x)) N(x; mu, s^2 I).  With its
    normaliser Z(mu) = 1 - p_D P_in, mean = mu + s^2 grad log Z and covariance
    s^2 I + s^4 hess log Z; Z depends on mu through d only, and with ::

        f   = -s dP_in/dd = b exp(-(a - b)^2/2) i1e(ab)
        f_a = df/da      = b exp(-(a - b)^2/2) [b i0e(ab) - i1e(ab)/a - a i1e(ab)]

    the mean moves away from the escort by s p_D f/Z along u, the radial variance is
    s^2 [1 + p_D f_a/Z - (p_D f/Z)^2] and the tangential one s^2 [1 + p_D f/(a Z)].

    Numerics: i1e(ab)/a = b i1e(z)/z with z = ab, finite at a = 0; there f = 0 and
    f_a = f/a = b^2 exp(-b^2/2)/2, so the covariance is isotropic,
    s^2 [1 + p_D b^2 exp(-b^2/2)/(2 Z)] with Z = 1 - p_D (1 - exp(-b^2/2)) (u is then
    irrelevant; (1, 0) is used).  With p_D = 1 that is the ring's s^2 (1 + b^2/2).
    Z = (1 - p_D) + p_D Q_1(a, b) is formed from the Marcum Q itself (no cancellation),
    and when the mean is inside the disc (a < b) every ratio is taken with numerator and
    Z scaled by exp((a - b)^2/2), so a miss that the belief makes all but impossible
    (p_D = 1, Q_1 below 1e-308) still gives its finite limit (mass piled against the
    disc's edge) instead of 0/0.

    mu, c: (..., 2) m; var: (...) m^2; R: (...) m; p_D: (...) in [0, 1].
    Returns mean (..., 2) and covariance (..., 2, 2).
    """
    mu, c = np.asarray(mu, dtype=float), np.asarray(c, dtype=float)
    var, R, p_D = (np.asarray(x, dtype=float) for x in (var, R, p_D))
    shape = np.broadcast_shapes(mu.shape[:-1], c.shape[:-1], var.shape, R.shape, p_D.shape)
    mu, c = np.broadcast_to(mu, (*shape, 2)), np.broadcast_to(c, (*shape, 2))
    var, R, p_D = (np.broadcast_to(x, shape) for x in (var, R, p_D))
    s = np.sqrt(var)
    v = mu - c
    d = np.hypot(v[..., 0], v[..., 1])
    a, b = d / s, R / s
    z = a * b
    gap = 0.5 * (a - b) ** 2
    below = a < b
    with np.errstate(divide="ignore", over="ignore"):
        keep = np.exp(np.log1p(-p_D) + np.where(below, gap, 0.0))  # (1 - p_D), scaled
    q = np.where(below, 0.0, stats.ncx2.sf(b * b, 2, a * a))
    if below.any():
        q[below] = _marcum_q_scaled(a[below], b[below])
    Zs = keep + p_D * q
    E = np.where(below, 1.0, np.exp(-gap))
    r1 = _i1e_over_z(z)
    i1 = special.i1e(z)
    F = p_D * b * E * i1 / Zs
    Fa = p_D * b * E * (b * special.i0e(z) - b * r1 - a * i1) / Zs
    Ft = p_D * b * b * E * r1 / Zs
    u = np.where((d > 0)[..., None], v / np.where(d > 0, d, 1.0)[..., None], np.array([1.0, 0.0]))
    mean = mu + (s * F)[..., None] * u
    radial, tangential = var * (1.0 + Fa - F * F), var * (1.0 + Ft)
    uu = u[..., :, None] * u[..., None, :]
    cov = radial[..., None, None] * uu + tangential[..., None, None] * (np.eye(2) - uu)
    return mean, cov


def _node_counts(v, lam1, lam2, R):
    """Angular nodes for the disc integrals of each item (flat (M,) inputs: v = mu - c,
    the covariance's eigenvalues lam1 >= lam2, R).

    The narrowest feature of the integrands in the angle about c has a width of at least
    about sigma_min/(2 max(R, d)) (the Gaussian seen from c, and the density along the
    circle), and the trapezoidal rule on a periodic analytic integrand is accurate to
    ~1e-19 at 1.5 nodes per such width: N >= 6 pi max(R, d)/sigma_min.  The rule asks for
    8 pi max(R, d)/sigma_min rounded up to a power of two, at least 64 and at most
    POLAR_MAX_NODES (measured on 600 random cases: half as many nodes give the same
    moments to 1e-4 in every case, a quarter in 596).  An item whose disc lies beyond
    40 sigma_max of its mean (mass below e^-800) gets 64.  Returns the counts and where
    the cap bound.
    """
    d = np.hypot(v[..., 0], v[..., 1])
    smin, smax = np.sqrt(lam2), np.sqrt(lam1)
    with np.errstate(divide="ignore", over="ignore"):
        need = 8 * np.pi * np.maximum(np.maximum(R, d), smin) / smin
    need = np.where(d - R < 40.0 * smax, need, 64.0)
    capped = need > POLAR_MAX_NODES
    counts = 2 ** np.ceil(np.log2(np.clip(need, 64, POLAR_MAX_NODES)))
    return counts.astype(np.int64), capped


def _principal_frame(S):
    """Rotation Q (..., 2, 2) and eigenvalues lam1 >= lam2 (...) with S = Q diag(lam) Q'.
    lam2 is taken as det(S)/lam1, which keeps the input's relative precision when S is
    thin (mid - radius would cancel)."""
    phi = 0.5 * np.arctan2(2.0 * S[..., 0, 1], S[..., 0, 0] - S[..., 1, 1])
    cos, sin = np.cos(phi), np.sin(phi)
    Q = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)
    _, lam1 = _eig2(S)
    return Q, lam1, _det2(S) / lam1


def _polar_kernel(v, lam1, lam2, R, N: int):
    """Angular sums about c for flat inputs in the belief's principal frame (S diagonal,
    diag(lam1, lam2)): v = mu - c (M, 2), lam1, lam2, R (M,), on N nodes.

    Along the ray x = c + r e (e = (cos th, sin th)) the exponent of N(x; mu, S) is
    -(alpha r^2 - 2 beta r + gamma)/2 with alpha = e' S^-1 e, beta = e' S^-1 v and
    gamma = v' S^-1 v.  With m = beta/alpha and
    q = gamma - beta^2/alpha = (v x e)^2/(lam1 lam2 alpha) (Lagrange's identity; the
    Mahalanobis distance of the ray's line from mu, without cancellation), the ray's mass
    inside the disc, int_0^R r N dr, and beyond it, int_R^inf r N dr, are closed forms in
    erf and erfc (erfcx, scaled, on the far side).  The angle is integrated by the
    trapezoidal rule (periodic analytic integrands), the first node on the direction of
    mu.  In the principal frame every quadratic form is a sum of two positive terms; in
    the original one a thin belief's would cancel terms of order (R/sigma_min)^2.

    Returns per item: the inside mass P_D; the log scale L of the outside (the largest log
    density along the outside parts of the rays); the outside mass over e^L; and, with
    the scale k = L where P_D > 1/2 and k = 0 elsewhere, the boundary integrals
    g = oint N n dl and H = oint (x - mu) n' N dl over e^k (in the principal frame), and k.
    """
    h = 2 * np.pi / N
    th = np.arctan2(v[:, 1], v[:, 0])[:, None] + h * np.arange(N)
    e1, e2 = np.cos(th), np.sin(th)  # (M, N)
    v1, v2 = v[:, :1], v[:, 1:]
    l1, l2, Rn = lam1[:, None], lam2[:, None], R[:, None]
    alpha = e1 * e1 / l1 + e2 * e2 / l2
    beta = e1 * v1 / l1 + e2 * v2 / l2
    cross = v1 * e2 - v2 * e1
    q = cross * cross / (l1 * l2 * alpha)
    lognorm = -np.log(2 * np.pi * np.sqrt(l1 * l2))
    rel1, rel2 = Rn * e1 - v1, Rn * e2 - v2  # x - mu on the circle
    ell = lognorm - 0.5 * (rel1 * rel1 / l1 + rel2 * rel2 / l2)
    m = beta / alpha
    A = np.sqrt(0.5 * alpha)
    k1 = m * np.sqrt(0.5 * np.pi / alpha)
    edge = A * (Rn - m)  # how far, in the ray's std, the edge lies past the ray's peak
    with np.errstate(under="ignore"):
        inside = np.exp(lognorm - 0.5 * q) * (k1 * (special.erf(edge) + special.erf(A * m))
                                              + (np.exp(-(A * m) ** 2) - np.exp(-edge * edge)) / alpha)
        far = edge >= 0
        out_log = np.where(far, ell, lognorm - 0.5 * q)
        out_mant = np.where(far, k1 * special.erfcx(np.maximum(edge, 0.0)) + 1.0 / alpha,
                            k1 * special.erfc(edge) + np.exp(-edge * edge) / alpha)
        out_mant = np.maximum(out_mant, 0.0)
        mass = h * inside.sum(-1)
        L = out_log.max(-1)
        outside = h * (out_mant * np.exp(out_log - L[:, None])).sum(-1)
        k = np.where(mass > 0.5, L, 0.0)
        w = (R * h)[:, None] * np.exp(ell - k[:, None])  # density on the circle times dl, over e^k
    g = np.stack([(w * e1).sum(-1), (w * e2).sum(-1)], -1)
    H = np.stack([np.stack([(w * rel1 * e1).sum(-1), (w * rel1 * e2).sum(-1)], -1),
                  np.stack([(w * rel2 * e1).sum(-1), (w * rel2 * e2).sum(-1)], -1)], -2)
    return mass, L, outside, g, H, k


_POLAR_BUDGET = 1 << 18
"""Nodes times items per call of :func:`_polar_kernel` (memory: a few MB per array)."""


def _polar(mu, S, c, R, nodes=None):
    """:func:`_polar_kernel` over any batch: broadcast, rotate into each belief's principal
    frame, flatten, group the items by node count (from :func:`_node_counts`, or ``nodes``
    for all), run in chunks of ``_POLAR_BUDGET``, reshape.  Returns the kernel's outputs
    and the frames (Q, lam1, lam2)."""
    mu, c, S, R = (np.asarray(x, dtype=float) for x in (mu, c, S, R))
    shape = np.broadcast_shapes(mu.shape[:-1], c.shape[:-1], S.shape[:-2], R.shape)
    Sf = np.broadcast_to(S, (*shape, 2, 2)).reshape(-1, 2, 2)
    Q, lam1, lam2 = _principal_frame(Sf)
    v = (np.broadcast_to(mu, (*shape, 2)) - np.broadcast_to(c, (*shape, 2))).reshape(-1, 2)
    v = np.einsum("mji,mj->mi", Q, v)  # Q' v
    Rf = np.broadcast_to(R, shape).reshape(-1)
    if nodes is None:
        counts, capped = _node_counts(v, lam1, lam2, Rf)
    else:
        counts, capped = np.full(len(Rf), int(nodes)), np.zeros(len(Rf), bool)
    if np.any(capped):
        warnings.warn("a belief is too thin for the angular quadrature (sigma_min below max(R, d)/2600, "
                      "e.g. after several all but impossible misses); its disc integrals may be inaccurate",
                      RuntimeWarning, stacklevel=3)
    M = len(Rf)
    out = (np.empty(M), np.empty(M), np.empty(M), np.empty((M, 2)), np.empty((M, 2, 2)), np.empty(M))
    for N in np.unique(counts):
        idx = np.flatnonzero(counts == N)
        step = max(1, _POLAR_BUDGET // int(N))
        for i in range(0, len(idx), step):
            j = idx[i:i + step]
            for dst, src in zip(out, _polar_kernel(v[j], lam1[j], lam2[j], Rf[j], int(N)), strict=True):
                dst[j] = src
    return tuple(x.reshape((*shape, *x.shape[1:])) for x in (*out, Q, lam1, lam2))


def disc_mass(mu, S, c, R, nodes=None):
    """Mass of N(mu, S) within distance R of c, by the polar sums of :func:`_polar_kernel`:
    the inside sum when it is at most 1/2, else 1 minus the outside sum (so both the
    value and its complement keep full absolute accuracy).  For S = s^2 I it is P_in.

    mu, c: (..., 2) m; S: (..., 2, 2) m^2; R: (...) m -> (...).
    """
    mass, L, outside, *_ = _polar(mu, S, c, R, nodes)
    with np.errstate(under="ignore"):
        return np.where(mass <= 0.5, mass, 1.0 - outside * np.exp(L))[()]


def miss_probability(mu, S, c, R, p_D=1.0, nodes=None):
    """Probability that a look from c with range R misses an object believed at
    N(mu, S): Z = 1 - p_D P_D = (1 - p_D) + p_D (1 - P_D), formed from the outside mass
    where the disc holds most of it (so a small Z keeps its relative accuracy down to
    underflow).  mu, c: (..., 2); S: (..., 2, 2); R, p_D: (...) -> (...).
    """
    mass, L, outside, *_ = _polar(mu, S, c, R, nodes)
    p_D = np.asarray(p_D, dtype=float)
    with np.errstate(under="ignore"):
        return np.where(mass > 0.5, (1.0 - p_D) + p_D * outside * np.exp(L), 1.0 - p_D * mass)[()]


def miss_update_numeric(mu, S, c, R, p_D=1.0, nodes=None):
    """Moment-matched belief after a miss for a full covariance S, by boundary integrals.

    The posterior is proportional to N(x; mu, S) (1 - p_D 1_D(x)), D the disc |x - c| <= R.
    Since grad N = -S^-1 (x - mu) N, the divergence theorem turns the disc's first and
    second moments into integrals over its boundary (outward normal n, length element dl)::

        int_D (x - mu) N dx            = -S g,             g = oint N n dl
        int_D (x - mu)(x - mu)' N dx   = (P_D I - H) S,    H = oint (x - mu) n' N dl

    (P_D the disc mass), so with Z = 1 - p_D P_D ::

        mean = mu + p_D S g / Z
        cov  = S + p_D H S / Z - (p_D S g / Z)(p_D S g / Z)'

    On the circle x = c + R e(th), n = e and dl = R dth; for S = s^2 I these are the
    closed forms (:func:`miss_update_isotropic`), to ``MISS_NUMERIC_REL_ERROR``.  When the
    disc holds more than half the mass, Z = (1 - p_D) + p_D (1 - P_D) is formed from the
    outside mass, and Z, g and H are scaled by the largest outside density so that an
    all-but-impossible miss keeps its finite limit.  Everything is computed in the belief's
    principal frame (see :func:`_polar_kernel`).  Accurate while the node cap
    ``POLAR_MAX_NODES`` does not bind (a RuntimeWarning when it does).

    mu, c: (..., 2) m; S: (..., 2, 2) m^2 (SPD); R: (...) m; p_D: (...) in [0, 1].
    Returns mean (..., 2) and covariance (..., 2, 2).
    """
    mu, p_D = np.asarray(mu, dtype=float), np.asarray(p_D, dtype=float)
    mass, _L, outside, g, H, k, Q, lam1, lam2 = _polar(mu, S, c, R, nodes)
    with np.errstate(under="ignore", over="ignore", divide="ignore"):
        Zs = np.where(mass > 0.5, np.exp(np.log1p(-p_D) - k) + p_D * outside, 1.0 - p_D * mass)
    # in the principal frame, S = diag(lam)
    lam = np.stack([lam1, lam2], -1)
    ratio = p_D / Zs
    shift = ratio[..., None] * lam * g
    cov = ratio[..., None, None] * _sym(H * lam[..., None, :]) - shift[..., :, None] * shift[..., None, :]
    cov[..., 0, 0] += lam1
    cov[..., 1, 1] += lam2
    mean = mu + np.einsum("...ij,...j->...i", Q, shift)
    return mean, _sym(Q @ cov @ np.swapaxes(Q, -1, -2))


def _is_isotropic(S, rtol=1e-12):
    tr = S[..., 0, 0] + S[..., 1, 1]
    return (np.abs(S[..., 0, 1]) <= rtol * tr) & (np.abs(S[..., 1, 0]) <= rtol * tr) \
        & (np.abs(S[..., 0, 0] - S[..., 1, 1]) <= rtol * tr)


def miss_update(mu, S, c, R, p_D=1.0):
    """Moment-matched N(mean, cov) of the belief N(mu, S) after a look from c with range R
    found nothing: the closed form (:func:`miss_update_isotropic`) where S = s^2 I, the
    boundary integrals (:func:`miss_update_numeric`) elsewhere.

    The exact posterior, proportional to (1 - p_D 1_disc) N(mu, S), is not Gaussian: it
    has a hole (p_D = 1) or a dent where the disc was.  The matched Gaussian is
    anisotropic and its variance can exceed the prior's (at d = 0 the posterior is a ring),
    which an information filter that only adds information cannot represent.

    mu, c: (..., 2) m; S: (..., 2, 2) m^2; R: (...) m; p_D: (...) in [0, 1].
    Returns mean (..., 2) and covariance (..., 2, 2).
    """
    S = np.asarray(S, dtype=float)
    iso = _is_isotropic(S)
    mean, cov = miss_update_isotropic(mu, 0.5 * (S[..., 0, 0] + S[..., 1, 1]), c, R, p_D)
    if np.all(iso):
        return mean, cov
    m2, c2 = miss_update_numeric(mu, S, c, R, p_D)
    iso = np.broadcast_to(iso, mean.shape[:-1])
    return np.where(iso[..., None], mean, m2), np.where(iso[..., None, None], cov, c2)


# --- avoid term with a full covariance ------------------------------------------------

def log_avoid_closed_full(P, mean, cov, p_obstacle: float, r_obj: float):
    """Closed-form log P_avoid(X | belief) = sum_tau sum_i log E[P_avoid(x_tau, o_i)] with
    o_i ~ N(mean_i, cov_i) (:func:`tests.oracles.detection.expected_avoid_full` per
    term), the full-covariance twin of :func:`escortopt.satisfaction.log_avoid_closed` (and
    equal to it for cov = var I).

    P: (..., T, 2); mean: (N, 2); cov: (N, 2, 2) or broadcastable to (..., N, 2, 2).
    -> (...).
    """
    P = np.asarray(P, dtype=float)
    mean = np.asarray(mean, dtype=float).reshape(-1, 2)
    if len(mean) == 0:
        return np.zeros(P.shape[:-2])
    B = np.broadcast_to(np.asarray(cov, dtype=float), (*P.shape[:-2], len(mean), 2, 2)) + r_obj**2 * np.eye(2)
    Bi = _inv2(B)[..., None, :, :, :]  # (..., 1, N, 2, 2): the same for every tau
    e = P[..., :, None, :] - mean  # (..., T, N, 2)
    quad = np.einsum("...i,...ij,...j->...", e, Bi, e)
    amp = p_obstacle * r_obj**2 / np.sqrt(_det2(B))[..., None, :]
    return np.log1p(-amp * np.exp(-0.5 * quad)).sum((-1, -2))

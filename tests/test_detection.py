"""escortopt.detection: the error bounds it states, against independent references
(scipy, adaptive quadrature, Monte Carlo with seeded generators), and the SPD property
of repeated miss and measurement updates (hypothesis)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit
from scipy import integrate, special, stats

from escortopt import detection as det
from escortopt import satisfaction as sat
from escortopt.belief import Belief, predicted_information
from escortopt.sensor import Measurements
from tests.oracles import detection as rd


def rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def covariance(s1, s2, angle):
    Q = rotation(angle)
    return Q @ np.diag([s1 * s1, s2 * s2]) @ Q.T


def rice_quad(a, b):
    """P_in by adaptive quadrature of the Rice density (s = 1), split at its peak."""
    f = lambda r: r * math.exp(-0.5 * (r - a) ** 2) * special.i0e(r * a)  # noqa: E731
    pts = [p for p in (a,) if 0 < p < b]
    return integrate.quad(f, 0, b, points=pts or None, epsabs=1e-15, epsrel=1e-13, limit=200)[0]


def ab_sample(seed=0, n=20000):
    """(a, b) pairs: uniform on [0, 20] x [0, 25], a long tail (mean 30), a = 0, and a
    grid line a = b where the window is longest."""
    rng = np.random.default_rng(seed)
    a = np.concatenate([rng.uniform(0, 20, n), rng.exponential(30, n // 4), np.zeros(500),
                        np.linspace(0, 40, 2000), [100.0, 300.0, 1000.0]])
    b = np.concatenate([rng.uniform(0, 25, n), rng.exponential(30, n // 4), rng.uniform(0, 10, 500),
                        np.linspace(0, 40, 2000) + 0.01, [101.0, 310.0, 1000.0]])
    return a, b


# --- P_in ---------------------------------------------------------------------------

def test_p_in_reference_at_d_zero_is_the_central_chi_square():
    b = np.array([1e-4, 0.1, 1.0, 3.0, 10.0, 40.0])
    np.testing.assert_array_equal(rd.p_in_reference(0.0, 1.0, b), -np.expm1(-0.5 * b * b))
    # continuous into d > 0 (the non-central branch)
    np.testing.assert_allclose(rd.p_in_reference(1e-7, 1.0, b), -np.expm1(-0.5 * b * b), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("a", "b"), [(0.0, 1.0), (0.5, 2.0), (3.0, 2.0), (8.3, 8.3), (20.0, 25.0), (40.0, 35.0)])
def test_p_in_reference_matches_adaptive_quadrature(a, b):
    assert rd.p_in_reference(a * 2.0, 2.0, b * 2.0) == pytest.approx(rice_quad(a, b), abs=1e-13)


def test_p_in_within_its_stated_bound():
    a, b = ab_sample()
    ref = rd.p_in_reference(a, 1.0, b)
    err = np.abs(rd.p_in(a, 1.0, b) - ref)
    assert err.max() <= rd.P_IN_MAX_ERROR
    assert err.max() > rd.P_IN_MAX_ERROR / 100  # the bound is a measurement, not a guess
    # the same in metres: only the ratios d/s and R/s matter
    s = np.exp(np.random.default_rng(1).uniform(-3, 3, a.shape))
    assert np.abs(rd.p_in(a * s, s, b * s) - ref).max() <= rd.P_IN_MAX_ERROR


def test_plain_rule_on_zero_to_r_is_poor_so_the_window_is_needed():
    x, w = rd._GL_X, rd._GL_W
    a, b = 45.0, 100.0  # s << R: a narrow Rice density the 16 plain nodes miss
    r = 0.5 * b * (x + 1)
    plain = 0.5 * b * np.sum(w * r * np.exp(-0.5 * (r - a) ** 2) * special.i0e(r * a))
    assert abs(plain - 1.0) > 0.1
    assert rd.p_in(a, 1.0, b) == pytest.approx(1.0, abs=rd.P_IN_MAX_ERROR)


def test_p_in_broadcasts_and_has_its_limits():
    d = np.linspace(0, 30, 7)[:, None]
    s = np.array([0.5, 2.0, 5.0])
    assert rd.p_in(d, s, 10.0).shape == (7, 3)
    assert rd.p_in_reference(d, s, 10.0).shape == (7, 3)
    assert float(rd.p_in(5.0, 1.0, 0.0)) == 0.0
    assert float(rd.p_in(1000.0, 1.0, 10.0)) == 0.0
    assert float(rd.p_in(0.0, 0.1, 10.0)) == 1.0


def test_dp_in_dd_matches_a_finite_difference_of_the_reference():
    rng = np.random.default_rng(2)
    s = np.exp(rng.uniform(np.log(0.2), np.log(10), 300))
    d = rng.uniform(0, 30, 300)
    R = rng.uniform(1, 20, 300)
    h = 1e-4 * s
    fd = (rd.p_in_reference(d + h, s, R) - rd.p_in_reference(d - h, s, R)) / (2 * h)
    np.testing.assert_allclose(s * rd.dp_in_dd(d, s, R), s * fd, rtol=0, atol=1e-7)


def test_log_p_in_is_concave_in_the_escort_position():
    rng = np.random.default_rng(3)
    t = np.linspace(-25, 25, 201)
    for _ in range(20):
        s, R = rng.uniform(0.5, 6), rng.uniform(2, 15)
        start, direction = rng.uniform(-5, 5, 2), rotation(rng.uniform(0, 2 * np.pi))[:, 0]
        c = start + t[:, None] * direction  # escort positions on a line; the mean at 0
        with np.errstate(divide="ignore"):  # far positions underflow to 0; they are dropped
            logp = np.log(rd.p_in_reference(np.hypot(*c.T), s, R))
        ok = np.isfinite(logp)
        second = np.diff(logp[ok], 2)
        assert second.max() <= 1e-9


# --- compiled versions --------------------------------------------------------------

@njit
def _i0e_many(x):
    out = np.empty_like(x)
    for i in range(len(x)):
        out[i] = rd.i0e_kernel(x[i])
    return out


@njit
def _p_in_many(d, s, R):
    """p_in_kernel called from another compiled function."""
    out = np.empty_like(d)
    for i in range(len(d)):
        out[i] = rd.p_in_kernel(d[i], s[i], R[i])
    return out


def test_i0e_kernel_within_its_stated_bound():
    x = np.concatenate([np.linspace(0, 8, 100001), np.geomspace(8, 1e8, 100001), np.geomspace(1e-300, 1, 500)])
    rel = np.abs(_i0e_many(x) / special.i0e(x) - 1)
    assert rel.max() <= rd.I0E_REL_ERROR
    np.testing.assert_array_equal(_i0e_many(-x), _i0e_many(x))  # even
    assert rd.i0e_kernel(0.0) == pytest.approx(1.0, abs=rd.I0E_REL_ERROR)
    assert rd.i0e_kernel(np.inf) == 0.0


def test_p_in_kernel_within_its_stated_bound():
    a, b = ab_sample(seed=4)
    s = np.exp(np.random.default_rng(5).uniform(-2, 2, a.shape))
    got = _p_in_many(a * s, s, b * s)
    assert np.abs(got - rd.p_in_reference(a, 1.0, b)).max() <= rd.P_IN_MAX_ERROR
    # the same rule as the numpy version: only the i0e's rounding differs
    assert np.abs(got - rd.p_in(a * s, s, b * s)).max() <= 1e-14


# --- value of a look ----------------------------------------------------------------

def test_expected_posterior_variance_by_monte_carlo_of_the_detect_miss_mixture():
    # detection independent of X, with probability P; a detection is one measurement.
    # E[Var(X | obs)] = Var(X) - Var(E[X | obs]), the posterior means from Kalman updates
    rng = np.random.default_rng(6)
    lam, sigma, n = 0.04, 1.5, 400_000
    for P in (0.0, 0.3, 0.8, 1.0):
        x = rng.normal(0, lam**-0.5, n)
        detected = rng.random(n) < P
        z = x + rng.normal(0, sigma, n)
        post_mean = np.where(detected, sigma**-2 * z / (lam + sigma**-2), 0.0)
        mc = x.var() - post_mean.var()
        se = 4 * (x.var() / math.sqrt(n / 2))  # generous: the variance of a variance estimate
        assert float(rd.expected_posterior_variance(P, lam, sigma)) == pytest.approx(mc, abs=se)
    # and it is not the optimistic 1/(lam + P sigma^-2), except at P = 0 or 1
    P = np.linspace(0, 1, 11)
    gap = rd.expected_posterior_variance(P, lam, sigma) - 1 / (lam + P * sigma**-2)
    assert np.all(gap[1:-1] > 1.0) and abs(gap[0]) < 1e-12 and abs(gap[-1]) < 1e-12


def test_binary_entropy():
    p = np.array([0.0, 1e-300, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(det.binary_entropy(p), [0, 0, 0.5623351446188083, math.log(2), 0], atol=1e-15)


@pytest.mark.parametrize(("d", "s", "R", "p_D"), [(5.0, 5.0, 10.0, 1.0), (12.0, 3.0, 10.0, 0.7), (0.0, 8.0, 10.0, 0.4)])
def test_search_information_by_monte_carlo_of_its_definition(d, s, R, p_D):
    # I(X; D) = E_X[sum_k p(k | X) log(p(k | X)/p(k))], D ~ Bernoulli(p_D 1_disc(X))
    rng = np.random.default_rng(7)
    x = rng.normal(0, s, (400_000, 2)) + np.array([d, 0.0])
    inside = np.hypot(*x.T) <= R
    P_in = float(rd.p_in_reference(d, s, R))
    P = p_D * P_in
    kl_in = special.xlogy(p_D, p_D / P) + special.xlogy(1 - p_D, (1 - p_D) / (1 - P))
    terms = np.where(inside, kl_in, -np.log1p(-P))
    got = rd.look_information(P_in, p_D, lam=1.0, sigma=np.inf)  # sigma = inf: no measurement term
    assert float(got) == pytest.approx(terms.mean(), abs=5 * terms.std() / math.sqrt(len(terms)))


def test_search_term_peaks_at_one_half_only_for_perfect_detection():
    P_in = np.linspace(0, 1, 100001)
    for p_D in (1.0, 0.5, 0.8):
        search = rd.look_information(P_in, p_D, 1.0, np.inf)
        h = float(det.binary_entropy(p_D))
        expected = 1.0 / (p_D * (1.0 + math.exp(h / p_D)))  # the Z-channel's optimal input
        assert P_in[search.argmax()] == pytest.approx(expected, abs=1e-4)
    assert rd.look_information(0.5, 1.0, 1.0, np.inf) == pytest.approx(math.log(2))
    assert rd.look_information(1.0, 1.0, 0.04, 1.0) == pytest.approx(math.log((0.04 + 1.0) / 0.04))
    assert rd.look_information(0.0, 0.9, 0.04, 1.0) == 0.0


def test_measurement_term_is_an_upper_bound_on_the_exact_one():
    # I(X; Z | D = 1) with X the prior truncated to the disc, by Monte Carlo:
    # p(z | D = 1) = N(z; mu, (s^2 + sigma^2) I) P_disc(posterior given z) / P_in
    rng = np.random.default_rng(8)
    s, R, sigma, d = 5.0, 10.0, 1.0, 5.0
    x = rng.normal(0, s, (400_000, 2)) + np.array([d, 0.0])
    x = x[np.hypot(*x.T) <= R][:100_000]
    z = x + rng.normal(0, sigma, x.shape)
    w = 1 / s**2 + 1 / sigma**2
    m = (np.array([d, 0.0]) / s**2 + z / sigma**2) / w
    log_p = (stats.multivariate_normal([d, 0.0], (s**2 + sigma**2) * np.eye(2)).logpdf(z)
             + np.log(rd.p_in_reference(np.hypot(*m.T), w**-0.5, R)) - np.log(rd.p_in_reference(d, s, R)))
    exact = -log_p.mean() - math.log(2 * math.pi * math.e * sigma**2)  # h(Z | D = 1) - h(Z | X)
    bound = math.log((1 / s**2 + 1 / sigma**2) * s**2)
    assert exact < bound - 0.3  # 2.71 against 3.26 nats here
    assert exact == pytest.approx(2.708, abs=0.015)  # the Monte Carlo's standard error is 0.0025


# --- Kalman update with a full covariance -------------------------------------------

def test_measurement_update_is_the_information_update_for_isotropic_beliefs():
    rng = np.random.default_rng(9)
    b = Belief(mean=rng.uniform(0, 100, (6, 2)), info=rng.uniform(0.01, 5, 6))
    y = rng.uniform(0, 100, (6, 2))
    after = b.update(Measurements(np.arange(6), y, np.zeros(6, int)), 0.7)
    mean, cov = rd.measurement_update(b.mean, b.variance[:, None, None] * np.eye(2), y, 0.7)
    np.testing.assert_allclose(mean, after.mean, rtol=0, atol=1e-11)
    np.testing.assert_allclose(cov, after.variance[:, None, None] * np.eye(2), rtol=1e-13, atol=0)


def test_measurement_update_matches_the_textbook_kalman_form():
    rng = np.random.default_rng(10)
    for _ in range(10):
        S = covariance(*np.exp(rng.uniform(-2, 2, 2)), rng.uniform(0, np.pi))
        mu, y, sigma = rng.normal(0, 5, 2), rng.normal(0, 5, 2), rng.uniform(0.2, 3)
        K = S @ np.linalg.inv(S + sigma**2 * np.eye(2))
        mean, cov = rd.measurement_update(mu, S, y, sigma)
        np.testing.assert_allclose(mean, mu + K @ (y - mu), atol=1e-12)
        np.testing.assert_allclose(cov, (np.eye(2) - K) @ S, atol=1e-12 * np.abs(S).max())


# --- a miss -------------------------------------------------------------------------

def mc_miss(mu, S, c, R, p_D, n=1_000_000, seed=11, batches=20):
    """Weighted Monte Carlo of the miss posterior, with the standard errors of 20 batches."""
    x = np.random.default_rng(seed).multivariate_normal(mu, S, n)
    w = 1.0 - p_D * (np.hypot(*(x - c).T) <= R)

    def moments(xb, wb):
        m = (wb[:, None] * xb).sum(0) / wb.sum()
        e = xb - m
        return m, (wb[:, None, None] * e[:, :, None] * e[:, None, :]).sum(0) / wb.sum()

    parts = [moments(xb, wb) for xb, wb in zip(np.array_split(x, batches), np.array_split(w, batches), strict=True)]
    se_m = np.std([p[0] for p in parts], axis=0) / math.sqrt(batches)
    se_c = np.std([p[1] for p in parts], axis=0) / math.sqrt(batches)
    return (*moments(x, w), se_m, se_c)


def test_spec_monte_carlo_numbers():
    # s = 5, R = 10, d = 5, p_D = 1: shift 4.85, radial 22.5, tangential 49.3
    mu, c = np.array([5.0, 0.0]), np.zeros(2)
    for mean, cov in (det.miss_update_isotropic(mu, 25.0, c, 10.0, 1.0),
                      det.miss_update_numeric(mu, 25.0 * np.eye(2), c, 10.0, 1.0)):
        assert mean[0] - mu[0] == pytest.approx(4.85, abs=0.005)
        assert cov[0, 0] == pytest.approx(22.5, abs=0.05)
        assert cov[1, 1] == pytest.approx(49.3, abs=0.05)
        assert abs(mean[1]) < 1e-12 and abs(cov[0, 1]) < 1e-12


MISS_CASES = [  # mu, S, c, R, p_D
    ((5.0, 0.0), 25.0 * np.eye(2), (0.0, 0.0), 10.0, 1.0),
    ((30.0, 47.0), 4.0 * np.eye(2), (22.0, 50.0), 10.0, 0.7),  # isotropic, mean inside, p_D < 1
    ((4.0, 3.0), np.array([[25.0, 10.0], [10.0, 9.0]]), (0.0, 0.0), 10.0, 1.0),
    ((12.0, 0.0), covariance(1.0, 4.0, 0.6), (0.0, 0.0), 10.0, 0.9),  # mean outside the disc
    ((0.0, 0.0), covariance(2.0, 6.0, 1.1), (0.0, 0.0), 8.0, 1.0),  # escort on the mean
    ((3.0, -2.0), covariance(0.8, 3.0, 2.0), (1.0, 1.0), 4.0, 0.5),
]


@pytest.mark.parametrize(("mu", "S", "c", "R", "p_D"), MISS_CASES)
def test_miss_update_against_monte_carlo(mu, S, c, R, p_D):
    mu, c = np.array(mu), np.array(c)
    mc_mean, mc_cov, se_m, se_c = mc_miss(mu, S, c, R, p_D)
    mean, cov = det.miss_update(mu, S, c, R, p_D)
    np.testing.assert_array_less(np.abs(mean - mc_mean), 5 * se_m + 1e-9)
    np.testing.assert_array_less(np.abs(cov - mc_cov), 5 * se_c + 1e-9)
    # and the Monte Carlo can tell the update from no update at all
    assert max((np.abs(mean - mu) / se_m).max(), (np.abs(cov - S) / se_c).max()) > 50


def test_numeric_and_closed_form_agree_for_isotropic_beliefs():
    rng = np.random.default_rng(12)
    n = 400
    s = np.exp(rng.uniform(np.log(0.02), np.log(20), n))
    d = np.concatenate([rng.uniform(0, 60, n - 40), np.zeros(20), rng.uniform(0, 1e-3, 20)])
    R = rng.uniform(1, 30, n)
    p_D = np.where(rng.random(n) < 0.3, 1.0, rng.uniform(0.05, 1, n))
    th = rng.uniform(0, 2 * np.pi, n)
    mu = np.stack([d * np.cos(th), d * np.sin(th)], -1) + np.array([40.0, -7.0])
    c = np.broadcast_to([40.0, -7.0], (n, 2))
    m1, C1 = det.miss_update_isotropic(mu, s * s, c, R, p_D)
    m2, C2 = det.miss_update_numeric(mu, (s * s)[:, None, None] * np.eye(2), c, R, p_D)
    scale = np.maximum(s * s, np.abs(C1).max((-1, -2)))
    assert (np.abs(m2 - m1).max(-1) / np.sqrt(scale)).max() <= det.MISS_NUMERIC_REL_ERROR
    assert (np.abs(C2 - C1).max((-1, -2)) / scale).max() <= det.MISS_NUMERIC_REL_ERROR


def test_closed_form_limit_at_d_zero():
    s, R, c = 4.0, 10.0, np.array([1.0, 2.0])
    b = R / s
    for p_D in (1.0, 0.6, 0.1):
        Z = 1 - p_D * (1 - math.exp(-b * b / 2))
        expected = s * s * (1 + p_D * b * b * math.exp(-b * b / 2) / (2 * Z))
        mean, cov = det.miss_update_isotropic(c, s * s, c, R, p_D)
        np.testing.assert_array_equal(mean, c)
        np.testing.assert_allclose(cov, expected * np.eye(2), rtol=1e-14)
        # continuous: d -> 0 from any direction
        for direction in ((1.0, 0.0), (-0.6, 0.8)):
            near = det.miss_update_isotropic(c + 1e-9 * np.array(direction), s * s, c, R, p_D)
            np.testing.assert_allclose(near[1], cov, rtol=1e-8, atol=1e-12 * s * s)
        numeric = det.miss_update_numeric(c, s * s * np.eye(2), c, R, p_D)
        np.testing.assert_allclose(numeric[1], cov, rtol=1e-12, atol=1e-12 * s * s)
    # p_D = 1: the ring |x - c| > R, whose radius^2/s^2 is b^2 plus an Exp(mean 2) draw
    assert det.miss_update_isotropic(c, s * s, c, R, 1.0)[1][0, 0] == pytest.approx(s * s * (1 + b * b / 2))


def test_a_miss_pushes_away_and_widens_tangentially():
    rng = np.random.default_rng(13)
    mu = rng.uniform(-20, 20, (200, 2))
    var = np.exp(rng.uniform(-2, 3, 200))
    mean, cov = det.miss_update_isotropic(mu, var, np.zeros(2), 10.0, rng.uniform(0.1, 1, 200))
    u = mu / np.hypot(*mu.T)[:, None]
    assert np.all(np.einsum("ni,ni->n", mean - mu, u) >= 0)
    tangential = np.einsum("ni,nij,nj->n", u @ rotation(np.pi / 2).T, cov, u @ rotation(np.pi / 2).T)
    assert np.all(tangential >= var * (1 - 1e-12))
    # p_D = 0 changes nothing
    m0, c0 = det.miss_update(mu, var[:, None, None] * np.eye(2), np.zeros(2), 10.0, 0.0)
    np.testing.assert_allclose(m0, mu, atol=1e-12)
    np.testing.assert_allclose(c0, var[:, None, None] * np.eye(2), rtol=1e-12)


def test_an_all_but_impossible_miss_has_a_finite_limit():
    # p_D = 1 and the disc's edge 350 s beyond the mean (Q_1 ~ e^-61000 underflows): the
    # posterior piles against the edge; along it the density is von Mises with
    # concentration ab, so the tangential variance tends to s^2 R/d
    s, R, d = 0.02, 10.0, 3.0
    mu, c = np.array([d, 0.0]), np.zeros(2)
    assert det.miss_probability(mu, s * s * np.eye(2), c, R, 1.0) == 0.0  # underflows
    for mean, cov in (det.miss_update_isotropic(mu, s * s, c, R, 1.0),
                      det.miss_update_numeric(mu, s * s * np.eye(2), c, R, 1.0)):
        assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
        assert mean[0] == pytest.approx(R, abs=s / 10)
        assert cov[1, 1] == pytest.approx(s * s * R / d, rel=1e-3)
        assert 0 < cov[0, 0] < s * s / 1000
    # a plausible miss agrees with it on the probability
    Z = det.miss_probability(np.array([8.0, 0.0]), 4.0 * np.eye(2), c, R, 0.8)
    assert Z == pytest.approx(1 - 0.8 * rd.p_in_reference(8.0, 2.0, R), rel=1e-12)


def test_a_belief_too_thin_for_the_quadrature_is_reported():
    S = covariance(1.0, 1e-4, 0.3)  # sigma_min = 0.1 mm against R = 10 m
    with pytest.warns(RuntimeWarning, match="too thin"):
        det.miss_update(np.array([3.0, 0.0]), S, np.zeros(2), 10.0, 0.5)


def test_miss_update_dispatches_per_item():
    mus = np.array([[5.0, 0.0], [4.0, 3.0]])
    Ss = np.stack([25.0 * np.eye(2), np.array([[25.0, 10.0], [10.0, 9.0]])])
    mean, cov = det.miss_update(mus, Ss, np.zeros(2), 10.0, 1.0)
    closed = det.miss_update_isotropic(mus[0], 25.0, np.zeros(2), 10.0, 1.0)
    numeric = det.miss_update_numeric(mus[1], Ss[1], np.zeros(2), 10.0, 1.0)
    np.testing.assert_array_equal(mean[0], closed[0])
    np.testing.assert_array_equal(cov[1], numeric[1])


def test_disc_mass_against_p_in_and_monte_carlo():
    rng = np.random.default_rng(14)
    s = np.exp(rng.uniform(np.log(0.05), np.log(20), 300))
    d, R = rng.uniform(0, 40, 300), rng.uniform(1, 30, 300)
    mu = np.stack([d, np.zeros(300)], -1)
    got = det.disc_mass(mu, (s * s)[:, None, None] * np.eye(2), np.zeros(2), R)
    np.testing.assert_allclose(got, rd.p_in_reference(d, s, R), rtol=0, atol=1e-12)
    for mu, S, c, R, _ in MISS_CASES[2:]:
        x = rng.multivariate_normal(mu, S, 400_000)
        frac = np.mean(np.hypot(*(x - c).T) <= R)
        assert float(det.disc_mass(mu, S, c, R)) == pytest.approx(frac, abs=5 * math.sqrt(frac * (1 - frac) / 4e5))


def test_leftover_mass():
    c, s, R = np.zeros(2), 5.0, 10.0
    # the 11-49 % of docs/model.md is the s = 5, R = 10 row for d from 0 to about 10.9 m
    left = [float(rd.leftover_mass(np.array([d, 0.0]), s * s * np.eye(2), c, R)) for d in (0, 5, 10, 11)]
    np.testing.assert_allclose(left, [0.4866, 0.3338, 0.1311, 0.1091], atol=5e-4)
    # at d = 0 the matched N(c, s^2 (1 + b^2/2) I) holds 1 - exp(-b^2/(2 + b^2)): 63 % as s -> 0
    for s in (5.0, 1.0, 0.2):
        b = R / s
        got = float(rd.leftover_mass(c, s * s * np.eye(2), c, R))
        assert got == pytest.approx(1 - math.exp(-b * b / (2 + b * b)), abs=1e-10)
    # against sampling the matched Gaussian, anisotropic, p_D < 1
    rng = np.random.default_rng(15)
    mu, S = np.array([4.0, 3.0]), np.array([[25.0, 10.0], [10.0, 9.0]])
    mean, cov = det.miss_update(mu, S, c, R, 0.8)
    x = rng.multivariate_normal(mean, cov, 1_000_000)
    frac = np.mean(np.hypot(*x.T) <= R)
    assert float(rd.leftover_mass(mu, S, c, R, 0.8)) == pytest.approx(frac, abs=0.002)


# --- SPD under repeated updates (hypothesis) ----------------------------------------

SPD_SETTINGS = settings(deadline=None, max_examples=150, database=None, derandomize=True)
stds = st.floats(0.05, 10.0)
p_detect = st.one_of(st.just(1.0), st.floats(0.01, 1.0))
look = st.tuples(st.floats(0, 2 * np.pi), st.floats(0, 40), st.floats(1, 30), p_detect)  # direction, distance, R, p_D
measurement = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.3, 3.0))  # error / sigma, sigma


def assert_spd(mu, S):
    assert np.all(np.isfinite(mu)) and np.all(np.isfinite(S))
    assert S[0, 1] == S[1, 0]
    assert np.linalg.eigvalsh(S).min() > 0


@SPD_SETTINGS
@given(seed=st.integers(0, 2**32 - 1), s1=stds, s2=stds, angle=st.floats(0, np.pi),
       looks=st.lists(look, min_size=1, max_size=12), sigma=st.floats(0.3, 3.0))
def test_looks_in_a_consistent_world_keep_the_covariance_spd(seed, s1, s2, angle, looks, sigma):
    # the object is drawn from the prior; a look from c detects it (and measures it) with
    # probability p_D when it is within R, and is a miss otherwise
    rng = np.random.default_rng(seed)
    mu, S = np.zeros(2), covariance(s1, s2, angle)
    truth = rng.multivariate_normal(mu, S)
    for th, dist, R, p_D in looks:
        c = mu + dist * np.array([math.cos(th), math.sin(th)])
        if np.hypot(*(truth - c)) <= R and rng.random() < p_D:
            mu, S = rd.measurement_update(mu, S, truth + rng.normal(0, sigma, 2), sigma)
        else:
            mu, S = det.miss_update(mu, S, c, R, p_D)
        assert_spd(mu, S)


@SPD_SETTINGS
@given(s1=stds, s2=stds, angle=st.floats(0, np.pi), mx=st.floats(-50, 50), my=st.floats(-50, 50),
       ops=st.lists(st.one_of(look, measurement), min_size=1, max_size=10))
def test_any_interleaving_of_misses_and_measurements_keeps_the_covariance_spd(s1, s2, angle, mx, my, ops):
    # arbitrary looks, every one a miss, and arbitrary measurements.  A miss the belief
    # makes all but impossible (probability below 1e-12) is checked too, but the sequence
    # goes on from the belief before it: chains of such misses make beliefs thinner than
    # the quadrature resolves (a RuntimeWarning says so), which a consistent world does not
    mu, S = np.array([mx, my]), covariance(s1, s2, angle)
    for op in ops:
        if len(op) == 4:
            th, dist, R, p_D = op
            c = mu + dist * np.array([math.cos(th), math.sin(th)])
            new = det.miss_update(mu, S, c, R, p_D)
            assert_spd(*new)
            if det.miss_probability(mu, S, c, R, p_D) >= 1e-12:
                mu, S = new
        else:
            ex, ey, sigma = op
            mu, S = rd.measurement_update(mu, S, mu + sigma * np.array([ex, ey]), sigma)
            assert_spd(mu, S)


# --- avoid term with a full covariance ----------------------------------------------

def test_full_avoid_is_the_isotropic_one_for_isotropic_covariances():
    rng = np.random.default_rng(16)
    P = rng.uniform(0, 100, (7, 12, 2))
    mean, var = rng.uniform(0, 100, (9, 2)), np.exp(rng.uniform(-3, 3, 9))
    cov = var[:, None, None] * np.eye(2)
    np.testing.assert_allclose(det.log_avoid_closed_full(P, mean, cov, 0.95, 3.0),
                               sat.log_avoid_closed(P, mean, var, 0.95, 3.0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rd.expected_avoid_full(P, mean, cov, 0.95, 3.0),
                               sat.expected_avoid(P[..., None, :], mean, var, 0.95, 3.0), rtol=1e-13, atol=1e-14)
    assert det.log_avoid_closed_full(P, np.zeros((0, 2)), np.zeros((0, 2, 2)), 0.95, 3.0).shape == (7,)


def test_full_avoid_against_quadrature_for_anisotropic_covariances():
    rng = np.random.default_rng(17)
    z, w = np.polynomial.hermite_e.hermegauss(80)
    w = w / w.sum()
    Zn = np.stack(np.meshgrid(z, z, indexing="ij"), -1).reshape(-1, 2)
    Wn = np.outer(w, w).reshape(-1)
    for _ in range(5):
        S = covariance(*np.exp(rng.uniform(-1, 1.7, 2)), rng.uniform(0, np.pi))
        mu, x = rng.uniform(0, 10, 2), rng.uniform(0, 10, (6, 2))
        o = mu + Zn @ np.linalg.cholesky(S).T
        gh = 1 - 0.95 * (Wn * np.exp(-0.5 * ((x[:, None] - o) ** 2).sum(-1) / 9.0)).sum(-1)
        np.testing.assert_allclose(rd.expected_avoid_full(x, mu[None], S[None], 0.95, 3.0)[:, 0], gh, atol=1e-10)
    # one against adaptive 2-D quadrature of the definition
    S = np.array([[16.0, -6.0], [-6.0, 4.0]])
    mu, x = np.array([1.0, 2.0]), np.array([3.0, 1.0])
    dens = stats.multivariate_normal(mu, S).pdf
    val = integrate.dblquad(lambda oy, ox: dens([ox, oy]) * (1 - 0.95 * math.exp(-((x[0] - ox) ** 2 + (x[1] - oy) ** 2)
                                                                                  / 18.0)),
                            -30, 30, -20, 20, epsabs=1e-11)[0]
    assert float(rd.expected_avoid_full(x, mu[None], S[None], 0.95, 3.0)[0]) == pytest.approx(val, abs=1e-9)


def test_log_avoid_closed_full_sums_the_log_terms_and_broadcasts_covariances():
    rng = np.random.default_rng(18)
    P = rng.uniform(0, 30, (4, 10, 2))
    mean = rng.uniform(0, 30, (5, 2))
    cov = np.stack([[covariance(*np.exp(rng.uniform(-1, 1.5, 2)), rng.uniform(0, 3)) for _ in range(5)]
                    for _ in range(4)])  # per-sample covariances (4, 5, 2, 2)
    got = det.log_avoid_closed_full(P, mean, cov, 0.9, 3.0)
    for k in range(4):
        ref = np.log(rd.expected_avoid_full(P[k], mean, cov[k], 0.9, 3.0)).sum()
        assert got[k] == pytest.approx(ref, rel=1e-13)


# --- detected along a plan ----------------------------------------------------------

def mc_plan(mean, var, poses, R, p_D, noise_std=1.0, n=200_000, seed=21):
    """Monte Carlo of (P_any, V) with their standard errors, for one item: o ~ N(mean, var I),
    n(o) the in-range count, P_any = E[1 - (1 - p_D)^n], V = E[h(n)] (h exact given n)."""
    o = np.asarray(mean) + math.sqrt(var) * np.random.default_rng(seed).standard_normal((n, 2))
    count = (np.hypot(o[:, None, 0] - poses[:, 0], o[:, None, 1] - poses[:, 1]) < R).sum(1)
    f = 1.0 - (1.0 - p_D) ** count
    g = rd.variance_weights(var, p_D, noise_std, len(poses))[count]
    return f.mean(), f.std() / math.sqrt(n), g.mean(), g.std() / math.sqrt(n)


def line(n, spacing, offset):
    """n poses ``spacing`` apart on the line y = offset, centred on x = 0."""
    return np.stack([(np.arange(n) - (n - 1) / 2) * spacing, np.full(n, offset)], -1)


def test_spec_example_of_correlated_looks():
    # 0.998 against 0.654: s = 5, R = 10, 21 looks 2 m apart on a line 8 m from the
    # mean (a 40 m segment centred on the foot of the perpendicular); p_D = 1
    P = line(21, 2.0, 8.0)
    indep = 1 - np.prod(1 - rd.p_in(np.hypot(*P.T), 5.0, 10.0))
    assert indep == pytest.approx(0.998, abs=5e-4)
    mc, se, *_ = mc_plan(np.zeros(2), 25.0, P, 10.0, 1.0, n=400_000)
    assert mc == pytest.approx(0.654, abs=4 * se + 5e-4)
    assert abs(float(rd.p_detected_any(np.zeros(2), 25.0, P, 10.0)) - mc) <= rd.P_ANY_MAX_ERROR + 4 * se
    # 1 m apart (a 20 m segment) the independent product is 0.99999, not 0.998
    assert 1 - np.prod(1 - rd.p_in(np.hypot(*line(21, 1.0, 8.0).T), 5.0, 10.0)) > 0.9999


@pytest.mark.parametrize("i", range(8))
def test_plan_estimators_against_monte_carlo(i):
    means, var, poses, m, p_D = rd.bench_cases(8, seed=31)
    P = poses[i, :m[i]]
    mc_p, se_p, mc_v, se_v = mc_plan(means[i], var[i], P, 10.0, p_D[i], seed=40 + i)
    got_p = float(rd.p_detected_any(means[i], var[i], P, 10.0, p_D[i]))
    got_v = float(rd.expected_variance_after(means[i], var[i], P, 10.0, p_D[i], 1.0))
    assert abs(got_p - mc_p) <= rd.P_ANY_TYPICAL_ERROR + 4 * se_p
    assert abs(got_v - mc_v) <= rd.VAR_AFTER_MAX_REL_ERROR * var[i] + 4 * se_v


def test_plan_estimators_are_far_better_than_independent_looks():
    means, var, poses, m, p_D = rd.bench_cases(8, seed=31)
    worst_ind = 0.0
    for i in range(8):
        P = poses[i, :m[i]]
        mc_p, *_ = mc_plan(means[i], var[i], P, 10.0, p_D[i], n=50_000, seed=40 + i)
        Pt = p_D[i] * rd.p_in(np.hypot(*(P - means[i]).T), math.sqrt(var[i]), 10.0)
        worst_ind = max(worst_ind, abs(1 - np.prod(1 - Pt) - mc_p))
        got = float(rd.p_detected_any(means[i], var[i], P, 10.0, p_D[i]))
        assert Pt.max() - rd.P_ANY_TYPICAL_ERROR <= got <= 1 - np.prod(1 - Pt) + rd.P_ANY_TYPICAL_ERROR
    assert worst_ind > 0.1


@njit
def _p_any_many(means, var, poses, R, p_D):
    """p_detected_any_kernel called from another compiled function."""
    out = np.empty(len(var))
    for i in range(len(var)):
        out[i] = rd.p_detected_any_kernel(means[i, 0], means[i, 1], var[i], poses[i], R, p_D[i])
    return out


def test_kernels_match_the_numpy_version():
    means, var, poses, _, p_D = rd.bench_cases(30, seed=5)
    poses = poses[:, :20]  # the first escort of each
    hist = rd.count_distribution(means, var, poses, 10.0)
    for i in range(30):
        np.testing.assert_allclose(rd.count_distribution_kernel(means[i, 0], means[i, 1], var[i], poses[i], 10.0),
                                   hist[i], rtol=0, atol=1e-13)
    np.testing.assert_allclose(hist.sum(-1), 1.0, rtol=0, atol=1e-13)
    assert hist.min() >= -1e-15
    ref = rd.p_detected_any(means, var, poses, 10.0, p_D)
    # p_D = 1 takes the kernel's union-only sweep (other arithmetic)
    np.testing.assert_allclose(_p_any_many(means, var, poses, 10.0, p_D), ref, rtol=0, atol=1e-13)
    assert np.ptp(ref) > 0.5
    # broadcasting: objects (N, 2) against pose sets (K, 1, M, 2)
    out = rd.p_detected_any(means[:5], var[:5], poses[:3, None], 10.0)
    assert out.shape == (3, 5)
    assert out[2, 4] == pytest.approx(float(rd.p_detected_any(means[4], var[4], poses[2], 10.0)), abs=1e-14)


def test_one_pose_is_p_in_and_the_bound_is_a_measurement():
    # the worst geometry for rays from the mean: the mean on the disc's circle
    rng = np.random.default_rng(8)
    s = rng.uniform(0.3, 10.0, 3000)
    d = np.abs(10.0 + rng.uniform(-0.3, 0.3, s.shape) * s)
    th = rng.uniform(0, 2 * np.pi, s.shape)
    poses = (d * np.stack([np.cos(th), np.sin(th)]))[:, :, None].transpose(1, 2, 0)  # (n, 1, 2)
    err = np.abs(rd.p_detected_any(np.zeros(2), s * s, poses, 10.0, 0.6) - 0.6 * rd.p_in(d, s, 10.0))
    assert err.max() <= 0.6 * rd.P_ANY_MAX_ERROR
    assert err.max() > 0.6 * rd.P_ANY_MAX_ERROR / 3
    # and the typical geometry is far better
    far = rd.p_detected_any(np.zeros(2), 4.0, np.array([[[13.0, 0.0]], [[6.0, 0.0]]]), 10.0)
    np.testing.assert_allclose(far, rd.p_in(np.array([13.0, 6.0]), 2.0, 10.0), atol=1e-4)


def test_mean_count_is_the_sum_of_the_in_range_probabilities():
    means, var, poses, m, _ = rd.bench_cases(10, seed=6)
    for i in range(10):
        P = poses[i, :m[i]]
        hist = rd.count_distribution(means[i], var[i], P, 10.0)
        exact = rd.p_in(np.hypot(*(P - means[i]).T), math.sqrt(var[i]), 10.0).sum()
        assert hist @ np.arange(m[i] + 1) == pytest.approx(exact, abs=0.2 * rd.P_ANY_MAX_ERROR * m[i])


def test_order_duplicates_and_limits():
    means, var, poses, m, _ = rd.bench_cases(3, seed=2)
    P, mu, v = poses[2, :m[2]], means[2], var[2]
    base = rd.count_distribution(mu, v, P, 10.0)
    perm = np.random.default_rng(0).permutation(len(P))
    np.testing.assert_allclose(rd.count_distribution(mu, v, P[perm], 10.0), base, atol=1e-14)
    # a pose twice: the same union; with p_D < 1, one look of p_D' = 1 - (1 - p_D)^2
    one = np.array([[7.0, 2.0]])
    twice = np.array([[7.0, 2.0], [7.0, 2.0]])
    assert float(rd.p_detected_any(mu, 9.0, twice, 10.0)) == pytest.approx(
        float(rd.p_detected_any(mu, 9.0, one, 10.0)), abs=1e-14)
    assert float(rd.p_detected_any(mu, 9.0, twice, 10.0, 0.7)) == pytest.approx(
        float(rd.p_detected_any(mu, 9.0, one, 10.0, 0.91)), abs=1e-14)
    # nothing within reach: exactly 0 and the prior variance; the mean deep inside: 1
    far = P + 1000.0
    assert float(rd.p_detected_any(mu, v, far, 10.0)) == 0.0
    assert rd.p_detected_any_kernel(mu[0], mu[1], v, far, 10.0, 1.0) == 0.0
    assert float(rd.expected_variance_after(mu, v, far, 10.0, 0.7)) == pytest.approx(v, rel=1e-14)
    assert float(rd.p_detected_any(P[5], 0.01, P, 10.0)) == pytest.approx(1.0, abs=1e-14)
    assert float(rd.p_detected_any(mu, v, P, 10.0, 0.0)) == 0.0


def test_continuous_in_the_poses():
    # the ends move continuously with the poses: no jumps, even as rays start or stop
    # hitting discs (a finite-difference gradient is usable; no analytic one is given)
    P = line(20, 4.0, 9.0)
    shift = np.linspace(0, 4.0, 4001)[:, None, None] * np.array([0.3, 1.0])
    p = rd.p_detected_any(np.zeros(2), 16.0, P + shift, 10.0)
    step = np.abs(np.diff(p))
    assert step.max() < 1e-3  # 1 mm steps: |dP/dx| below 1 per m (measured 0.64)
    assert p[0] - p[-1] > 0.3


def test_expected_variance_after_one_pose_and_the_paper():
    # one pose: the detect/miss mixture of expected_posterior_variance
    d = np.array([0.0, 5.0, 9.0, 14.0])
    poses = np.stack([d, np.zeros(4)], -1)[:, None, :]
    got = rd.expected_variance_after(np.zeros(2), 25.0, poses, 10.0, 0.7, 1.5)
    want = rd.expected_posterior_variance(0.7 * rd.p_in(d, 5.0, 10.0), 1 / 25.0, 1.5)
    np.testing.assert_allclose(got, want, rtol=0, atol=25.0 * rd.VAR_AFTER_MAX_REL_ERROR)
    # a plan passing 11 m from the mean: the paper (the count at the mean) predicts no
    # change, 25 m^2, though the object is detected with probability 0.42 (V = 14.7 m^2);
    # 8 m away it predicts 0.49 m^2 (two poses in range of the mean) against 8.9 m^2
    for off, paper_v in ((11.0, 25.0), (8.0, 0.49)):
        P = line(20, 4.0, off)
        _, _, mc_v, se_v = mc_plan(np.zeros(2), 25.0, P, 10.0, 1.0, n=100_000)
        paper = 1 / predicted_information(np.array([1 / 25.0]), P, np.zeros((1, 2)), 10.0, 1.0)[0]
        assert paper == pytest.approx(paper_v, abs=0.01)
        got = float(rd.expected_variance_after(np.zeros(2), 25.0, P, 10.0, 1.0, 1.0))
        assert abs(got - mc_v) <= 25.0 * rd.VAR_AFTER_MAX_REL_ERROR + 4 * se_v
        assert abs(paper - mc_v) > 8.0


def test_variance_weights():
    h = rd.variance_weights(4.0, 1.0, 0.5, 6)
    np.testing.assert_allclose(h, 1 / (0.25 + 4.0 * np.arange(7)), rtol=1e-14)
    h = rd.variance_weights(4.0, 0.7, 0.5, 6)
    n = 5
    want = sum(math.comb(n, k) * 0.7**k * 0.3 ** (n - k) / (0.25 + 4.0 * k) for k in range(n + 1))
    assert h[n] == pytest.approx(want, rel=1e-13)
    assert h[0] == pytest.approx(4.0, rel=1e-14) and np.all(np.diff(h) < 0)
    # the compiled table agrees
    np.testing.assert_allclose(rd._variance_table(0.25, 4.0, 0.7, 6), h, rtol=1e-12)


def test_bench_estimators_runs_and_ranks():
    table = rd.bench_estimators(n_cases=12, mc_draws=20_000, repeats=1, verbose=False)
    assert table["rays 64"]["p_max"] < table["independent 1-prod(1-P_t)"]["p_max"] / 5
    assert table["rays 64"]["p_ref_max"] <= rd.P_ANY_TYPICAL_ERROR


def test_the_batch_kernel_is_the_scalar_one_for_every_pair():
    from tests.oracles.detection import p_detected_any_batch, p_detected_any_kernel

    rng = np.random.default_rng(4)
    means, var = rng.uniform(0, 40, (5, 2)), rng.uniform(1, 30, 5)
    poses = np.ascontiguousarray(rng.uniform(0, 40, (3, 12, 2)))
    out = np.empty((3, 5))
    p_detected_any_batch(means, var, poses, 10.0, 0.7, 16, out)
    for k in range(3):
        for i in range(5):
            assert out[k, i] == p_detected_any_kernel(means[i, 0], means[i, 1], var[i], poses[k], 10.0, 0.7, 16)
    assert 0.0 < out.min() and out.max() < 1.0


def test_the_detection_prediction_benchmark_runs_small():
    from tests.oracles.bench import bench_detection_prediction

    rows = bench_detection_prediction(samples=4, escorts=1, horizon=5, rays=(8,), repeats=1)
    assert rows[0]["rays"] == 8 and rows[0]["pairs"] == 4 * 20 and rows[0]["poses_per_pair"] == 5
    assert rows[0]["seconds_per_iteration"] > 0

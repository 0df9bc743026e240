"""escortopt.rewards against hand computations of the formulas of docs/model.md, The system."""

import math
import zlib

import numpy as np
import pytest
from scipy import stats

from escortopt import rewards as rw
from escortopt import satisfaction as sat
from escortopt.belief import Belief, visit_counts
from escortopt.methods import ESCORT_METHODS
from escortopt.rewards import EscortModel

P_O, R_O, R_S, SIGMA = 0.95, 3.0, 10.0, 0.8  # sigma != 1 so a missing sigma^-2 shows


def h_direct(p):
    """h(p) in nats, written with log1p so that it is accurate for p -> 0 as well."""
    if p == 0.0 or p == 1.0:
        return 0.0
    return -p * math.log(p) - (1 - p) * math.log1p(-p)


# ---------------------------------------------------------------- binary entropy

def test_binary_entropy_against_scipy():
    p = np.linspace(1e-6, 1 - 1e-6, 101)
    got = rw.binary_entropy_from_log(np.log(p))
    ref = np.array([stats.entropy([q, 1 - q]) for q in p])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
    assert got.max() == pytest.approx(math.log(2), rel=1e-6)  # at p = 1/2


@pytest.mark.parametrize("log_p,ref", [
    (0.0, 0.0),                                             # p = 1
    (-1e-300, 1e-300 * (1 - math.log(1e-300))),             # p = 1 - 1e-300 (q log q dominates)
    (-1e-12, None),                                         # p = 1 - q, q ~ 1e-12
    (-800.0, 0.0),                                          # p underflows to 0
    (-np.inf, 0.0),                                         # p = 0
])
def test_binary_entropy_edge_values(log_p, ref):
    got = float(rw.binary_entropy_from_log(np.array(log_p)))
    assert math.isfinite(got) and got >= 0.0
    if ref is None:  # p = 1 - q, q ~ 1e-12: h ~ q (1 - log q)
        q = -math.expm1(log_p)
        ref = -(1 - q) * log_p - q * math.log(q)
    assert got == pytest.approx(ref, rel=1e-9, abs=0)


def test_binary_entropy_clamps_positive_log_p_and_is_vectorised():
    got = rw.binary_entropy_from_log(np.array([[0.0, 1e-12, 5.0], [-math.log(2), -1.0, -np.inf]]))
    assert got.shape == (2, 3) and np.all(np.isfinite(got))
    np.testing.assert_array_equal(got[0], 0.0)
    assert got[1, 0] == pytest.approx(math.log(2), rel=1e-14)
    assert got[1, 1] == pytest.approx(h_direct(math.exp(-1.0)), rel=1e-12)


@pytest.mark.parametrize("log_p", [-40.0, -100.0, -700.0])
def test_binary_entropy_accurate_for_tiny_p(log_p):
    p = math.exp(log_p)
    ref = -p * log_p - (1 - p) * math.log1p(-p)  # = p (1 - log p) to first order
    assert float(rw.binary_entropy_from_log(np.array(log_p))) == pytest.approx(ref, rel=1e-9, abs=0)


# ---------------------------------------------------------------- escort rewards by hand

def closed_avoid_prob(X, mean, var):
    """P_avoid(X | belief) = prod_tau prod_i (1 - P_O r^2/(r^2+s_i^2) exp(-d^2 / (2 (r^2+s_i^2))))."""
    p = 1.0
    for x in X:
        for m, v in zip(mean, var, strict=True):
            b = R_O**2 + v
            d2 = (x[0] - m[0]) ** 2 + (x[1] - m[1]) ** 2
            p *= 1 - P_O * R_O**2 / b * math.exp(-d2 / (2 * b))
    return p


def make_problem(rng, K, A, T, N):
    """Objects near the PA path so the rewards are non-trivial."""
    mean = np.stack([rng.uniform(15, 45, N), rng.uniform(42, 58, N)], -1)
    info = rng.uniform(1 / 25, 2.0, N)
    t = np.arange(1, T + 1)
    pa = np.empty((K, A, T, 2))
    pa[..., 0] = 10 + 2.0 * t * rng.uniform(0.8, 1.2, (K, A, 1))
    pa[..., 1] = 50 + rng.normal(0, 3, (K, A, 1)) + rng.normal(0, 0.5, (K, A, T)).cumsum(-1)
    counts = rng.integers(0, 4, size=(K, N)).astype(float)
    info_pred = info + counts / SIGMA**2
    return Belief(mean, info), pa, info_pred


@pytest.mark.parametrize("A", [1, 2])
def test_escort_rewards_by_hand(A):
    rng = np.random.default_rng(100 + A)
    K, T, N = 6, 8, 5
    belief, pa, info_pred = make_problem(rng, K, A, T, N)
    si = rw.escort_reward("si", pa, belief, info_pred, P_O, R_O)
    se = rw.escort_reward("se", pa, belief, info_pred, P_O, R_O)
    mi = rw.escort_reward("mi-ucb", pa, belief, info_pred, P_O, R_O)
    assert si.shape == se.shape == mi.shape == (K,)
    for k in range(K):
        si_ref = se_ref = 0.0
        for a in range(A):
            p_cur = closed_avoid_prob(pa[k, a], belief.mean, 1 / belief.info)
            p_pred = closed_avoid_prob(pa[k, a], belief.mean, 1 / info_pred[k])
            si_ref += p_pred - p_cur
            se_ref += h_direct(p_cur) - h_direct(p_pred)
        # 1/2 (log det Lambda' - log det Lambda) with 2 x 2 blocks lambda I
        mi_ref = 0.5 * sum(2 * math.log(info_pred[k, i]) - 2 * math.log(belief.info[i]) for i in range(N))
        assert si[k] == pytest.approx(si_ref, rel=1e-9, abs=1e-14)
        assert se[k] == pytest.approx(se_ref, rel=1e-9, abs=1e-14)
        assert mi[k] == pytest.approx(mi_ref, rel=1e-12)
    assert np.any(np.abs(si) > 1e-6) and np.any(np.abs(se) > 1e-6)


def test_escort_rewards_exact_estimator_by_grid():
    """SI with the 'exact' estimator against an independent fine-grid integral per object."""
    rng = np.random.default_rng(7)
    K, A, T, N = 2, 1, 5, 2
    belief, pa, info_pred = make_problem(rng, K, A, T, N)

    def grid_prob(X, m, v, n=401):
        g = np.linspace(-8, 8, n)
        Z1, Z2 = np.meshgrid(g, g, indexing="ij")
        w = np.exp(-0.5 * (Z1**2 + Z2**2)) / (2 * np.pi) * (g[1] - g[0]) ** 2
        ox, oy = m[0] + math.sqrt(v) * Z1, m[1] + math.sqrt(v) * Z2
        f = np.ones_like(Z1)
        for x in X:
            f *= 1 - P_O * np.exp(-((ox - x[0]) ** 2 + (oy - x[1]) ** 2) / (2 * R_O**2))
        return float((f * w).sum())

    si = rw.escort_reward("si", pa, belief, info_pred, P_O, R_O, estimator="exact", points=20)
    for k in range(K):
        p_cur = math.prod(grid_prob(pa[k, 0], belief.mean[i], 1 / belief.info[i]) for i in range(N))
        p_pred = math.prod(grid_prob(pa[k, 0], belief.mean[i], 1 / info_pred[k, i]) for i in range(N))
        assert si[k] == pytest.approx(p_pred - p_cur, abs=1e-5)


def test_escort_reward_unknown_method():
    rng = np.random.default_rng(0)
    belief, pa, info_pred = make_problem(rng, 2, 1, 3, 2)
    with pytest.raises(ValueError):
        rw.escort_reward("entropy", pa, belief, info_pred, P_O, R_O)
    with pytest.raises(ValueError):
        rw.EscortScorer("entropy", belief, pa, np.zeros((2, 2)), EscortModel(R_S, SIGMA, P_O, R_O))


def test_pa_reward_is_log_avoid_plus_log_reach():
    rng = np.random.default_rng(3)
    belief, pa, _ = make_problem(rng, 3, 1, 6, 4)
    goal, r_d = (90.0, 50.0), 25.0
    got = rw.pa_reward(pa[:, 0], belief, goal, P_O, R_O, r_d)
    for k in range(3):
        ref = math.log(closed_avoid_prob(pa[k, 0], belief.mean, 1 / belief.info)) + \
            sum(-((x[0] - goal[0]) ** 2 + (x[1] - goal[1]) ** 2) / (2 * r_d**2) for x in pa[k, 0])
        assert got[k] == pytest.approx(ref, rel=1e-10)
    ex = rw.pa_reward(pa[:, 0], belief, goal, P_O, R_O, r_d, estimator="exact", points=8)
    np.testing.assert_allclose(ex, sat.log_avoid_exact(pa[:, 0], belief.mean, belief.variance, P_O, R_O, 8)
                               + sat.log_reach(pa[:, 0], goal, r_d), rtol=1e-12)


# ---------------------------------------------------------------- scorer

@pytest.mark.parametrize("method", ESCORT_METHODS)
@pytest.mark.parametrize("estimator", ["closed", "exact"])
@pytest.mark.parametrize("A", [1, 2])
def test_scorer_equals_escort_reward(method, estimator, A):
    rng = np.random.default_rng([zlib.crc32(method.encode()), A, len(estimator)])
    K, T, N = 12, 7, 6
    belief, pa, _ = make_problem(rng, K, A, T, N)
    other = rng.integers(0, 3, size=(K, N)).astype(float)
    own = np.stack([10 + 4.0 * np.arange(1, T + 1) + rng.normal(0, 2, (K, T)),
                    50 + rng.normal(0, 8, (K, 1)) + rng.normal(0, 1, (K, T))], -1)
    scorer = rw.EscortScorer(method, belief, pa, other, EscortModel(R_S, SIGMA, P_O, R_O, estimator, points=5))
    got = scorer(own)
    # predicted information computed here, from the explicit in-range rule on the means
    d = np.linalg.norm(own[:, :, None, :] - belief.mean[None, None], axis=-1)  # (K, T, N)
    info_pred = belief.info + (other + (d < R_S).sum(1)) / SIGMA**2
    np.testing.assert_allclose(scorer.predicted_info(own), info_pred, rtol=1e-14)
    ref = rw.escort_reward(method, pa, belief, info_pred, P_O, R_O, estimator, points=5)
    assert got.shape == (K,)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-14)
    assert np.any(got != 0)


@pytest.mark.parametrize("method", ESCORT_METHODS)
@pytest.mark.parametrize("estimator", ["closed", "exact"])
def test_plan_that_measures_nothing_scores_zero(method, estimator):
    rng = np.random.default_rng(55)
    K, A, T, N = 5, 2, 6, 4
    belief, pa, _ = make_problem(rng, K, A, T, N)
    far = np.full((K, T, 2), -1000.0)  # no pose within range of any mean
    assert np.all(visit_counts(far, belief.mean, R_S) == 0)
    scorer = rw.EscortScorer(method, belief, pa, np.zeros((K, N)), EscortModel(R_S, SIGMA, P_O, R_O, estimator, 4))
    np.testing.assert_array_equal(scorer(far), 0.0)
    ref = rw.escort_reward(method, pa, belief, np.tile(belief.info, (K, 1)), P_O, R_O, estimator, points=4)
    np.testing.assert_array_equal(ref, 0.0)


def test_mi_ucb_non_negative():
    rng = np.random.default_rng(77)
    K, A, T, N = 40, 1, 10, 20
    belief, pa, _ = make_problem(rng, K, A, T, N)
    own = rng.uniform(0, 100, size=(K, T, 2))
    other = rng.integers(0, 3, size=(K, N)).astype(float)
    r = rw.EscortScorer("mi-ucb", belief, pa, other, EscortModel(R_S, SIGMA, P_O, R_O))(own)
    assert np.all(r >= 0) and np.any(r > 0)
    # and it grows with every extra in-range pose
    r2 = rw.EscortScorer("mi-ucb", belief, pa, other + 1, EscortModel(R_S, SIGMA, P_O, R_O))(own)
    assert np.all(r2 > r)

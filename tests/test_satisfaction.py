"""escortopt.satisfaction against independent integrals and explicit loops.

References: scipy dblquad / a fine tensor trapezoid grid over o ~ N(mu, s^2 I), seeded
Monte Carlo, and plain Python loops over tau and objects written from docs/model.md's formulas.
"""

import math

import numpy as np
import pytest
from scipy import integrate

from escortopt import satisfaction as sat

P_O, R_O = 0.95, 3.0


def p_avoid(x, o, p_o=P_O, r_o=R_O):
    return 1.0 - p_o * math.exp(-((x[0] - o[0]) ** 2 + (x[1] - o[1]) ** 2) / (2 * r_o**2))


def dblquad_expected_avoid(x, mu, var, p_o=P_O, r_o=R_O):
    s = math.sqrt(var)

    def integrand(oy, ox):
        dens = math.exp(-((ox - mu[0]) ** 2 + (oy - mu[1]) ** 2) / (2 * var)) / (2 * math.pi * var)
        return p_avoid(x, (ox, oy), p_o, r_o) * dens

    val, _ = integrate.dblquad(integrand, mu[0] - 12 * s, mu[0] + 12 * s,
                               mu[1] - 12 * s, mu[1] + 12 * s, epsabs=1e-11, epsrel=1e-11)
    return val


def grid_log_avoid_one(P, mu, var, p_o=P_O, r_o=R_O, n=801, half_width=9.0):
    """log E_o[prod_tau P_avoid(x_tau, o)] for one object, by a fine trapezoid grid."""
    s = math.sqrt(var)
    g = np.linspace(-half_width, half_width, n)
    h = g[1] - g[0]
    Z1, Z2 = np.meshgrid(g, g, indexing="ij")
    ox, oy = mu[0] + s * Z1, mu[1] + s * Z2
    w = np.exp(-0.5 * (Z1**2 + Z2**2)) / (2 * np.pi) * h * h
    lf = np.zeros_like(Z1)
    for x in P:
        lf += np.log1p(-p_o * np.exp(-((ox - x[0]) ** 2 + (oy - x[1]) ** 2) / (2 * r_o**2)))
    return math.log(float((np.exp(lf) * w).sum()))


@pytest.mark.parametrize("x,mu,var,p_o,r_o", [
    ((0.0, 0.0), (0.0, 0.0), 25.0, 0.95, 3.0),
    ((1.0, -2.0), (0.5, 0.5), 1.0, 0.95, 3.0),
    ((10.0, 3.0), (2.0, 1.0), 4.0, 0.5, 2.0),
    ((5.0, 5.0), (5.5, 4.0), 0.01, 0.99, 1.5),
    ((30.0, 50.0), (20.0, 55.0), 16.0, 0.95, 3.0),
])
def test_expected_avoid_matches_dblquad(x, mu, var, p_o, r_o):
    got = sat.expected_avoid(np.array(x), np.array(mu), var, p_o, r_o)
    ref = dblquad_expected_avoid(x, mu, var, p_o, r_o)
    assert got == pytest.approx(ref, rel=1e-8, abs=1e-10)


def test_expected_avoid_broadcasts_and_monte_carlo():
    rng = np.random.default_rng(7)
    x = rng.uniform(0, 10, size=(6, 2))
    mu = rng.uniform(0, 10, size=(6, 2))
    var = rng.uniform(0.5, 9.0, size=6)
    got = sat.expected_avoid(x, mu, var, P_O, R_O)
    assert got.shape == (6,)
    n = 400_000
    for k in range(6):
        o = mu[k] + math.sqrt(var[k]) * rng.standard_normal((n, 2))
        f = 1 - P_O * np.exp(-((x[k] - o) ** 2).sum(-1) / (2 * R_O**2))
        se = f.std() / math.sqrt(n)
        assert abs(got[k] - f.mean()) < 5 * se + 1e-12


def explicit_log_avoid_closed(P, mean, var, p_o=P_O, r_o=R_O):
    total = 0.0
    for tau in range(len(P)):
        for i in range(len(mean)):
            b = r_o**2 + var[i]
            d2 = (P[tau][0] - mean[i][0]) ** 2 + (P[tau][1] - mean[i][1]) ** 2
            total += math.log(1.0 - p_o * r_o**2 / b * math.exp(-d2 / (2 * b)))
    return total


def test_log_avoid_closed_equals_double_loop():
    rng = np.random.default_rng(8)
    K, A, T, N = 3, 2, 7, 5
    P = rng.uniform(0, 30, size=(K, A, T, 2))
    mean = rng.uniform(0, 30, size=(N, 2))
    var = rng.uniform(0.1, 25, size=N)
    got = sat.log_avoid_closed(P, mean, var, P_O, R_O)
    assert got.shape == (K, A)
    for k in range(K):
        for a in range(A):
            assert got[k, a] == pytest.approx(explicit_log_avoid_closed(P[k, a], mean, var), rel=1e-12)
    # per-sample variances (..., N)
    var_k = rng.uniform(0.1, 25, size=(K, A, N))
    got = sat.log_avoid_closed(P, mean, var_k, P_O, R_O)
    for k in range(K):
        for a in range(A):
            assert got[k, a] == pytest.approx(explicit_log_avoid_closed(P[k, a], mean, var_k[k, a]), rel=1e-12)
    # broadcast (K, 1, N) against A
    got = sat.log_avoid_closed(P, mean, var_k[:, :1], P_O, R_O)
    for a in range(A):
        assert got[1, a] == pytest.approx(explicit_log_avoid_closed(P[1, a], mean, var_k[1, 0]), rel=1e-12)
    # dispatcher
    np.testing.assert_array_equal(sat.log_avoid(P, mean, var, P_O, R_O, "closed"),
                                  sat.log_avoid_closed(P, mean, var, P_O, R_O))


def test_no_objects_gives_zero():
    P = np.zeros((4, 3, 2))
    for f in (lambda: sat.log_avoid_closed(P, np.zeros((0, 2)), np.zeros(0), P_O, R_O),
              lambda: sat.log_avoid_exact(P, np.zeros((0, 2)), np.zeros(0), P_O, R_O),
              lambda: sat.log_avoid_known(P, np.zeros((0, 2)), P_O, R_O)):
        out = f()
        assert out.shape == (4,) and np.all(out == 0)


def test_unknown_estimator_raises():
    with pytest.raises(ValueError):
        sat.log_avoid(np.zeros((3, 2)), np.zeros((1, 2)), np.ones(1), P_O, R_O, estimator="mc")


# one object, a short straight trajectory passing 0.5 m beside its mean
MU1 = np.array([[0.0, 0.5]])
VAR1 = np.array([4.0])
P_SHORT = np.stack([np.linspace(-6, 6, 5), np.zeros(5)], -1)


def test_log_avoid_exact_converges_to_monte_carlo():
    ref_grid = grid_log_avoid_one(P_SHORT, MU1[0], VAR1[0])
    # independent seeded Monte Carlo of E_o[prod_tau P_avoid(x_tau, o)]
    rng = np.random.default_rng(2024)
    n = 200_000
    o = MU1[0] + math.sqrt(VAR1[0]) * rng.standard_normal((n, 2))
    prod = np.ones(n)
    for x in P_SHORT:
        prod *= 1 - P_O * np.exp(-((o - x) ** 2).sum(-1) / (2 * R_O**2))
    mc, se = prod.mean(), prod.std() / math.sqrt(n)
    assert abs(math.exp(ref_grid) - mc) < 4 * se  # the grid reference agrees with MC

    errs = {}
    for pts in (4, 8, 16, 24):
        got = float(sat.log_avoid_exact(P_SHORT, MU1, VAR1, P_O, R_O, points=pts))
        errs[pts] = abs(got - ref_grid)
        if pts >= 16:
            assert abs(math.exp(got) - mc) < 4 * se
    assert errs[24] < 1e-7
    assert errs[16] < 1e-4
    assert errs[24] < errs[16] < errs[4]
    assert errs[8] < 2 * errs[4]


def test_log_avoid_exact_batched_matches_per_sample():
    rng = np.random.default_rng(9)
    K, A, T, N = 3, 2, 5, 3
    P = rng.uniform(0, 20, size=(K, A, T, 2))
    mean = rng.uniform(0, 20, size=(N, 2))
    var = rng.uniform(0.5, 9, size=(K, A, N))
    got = sat.log_avoid_exact(P, mean, var, P_O, R_O, points=10)
    assert got.shape == (K, A)
    k, a = 2, 1
    # independent product over objects of the fine-grid per-object integrals
    ref = sum(grid_log_avoid_one(P[k, a], mean[i], var[k, a, i], n=601) for i in range(N))
    assert got[k, a] == pytest.approx(ref, abs=2e-3)
    # each batch entry equals the unbatched call
    for k in range(K):
        for a in range(A):
            single = sat.log_avoid_exact(P[k, a], mean, var[k, a], P_O, R_O, points=10)
            assert got[k, a] == pytest.approx(float(single), rel=1e-12)
    np.testing.assert_array_equal(sat.log_avoid(P, mean, var, P_O, R_O, "exact", 10), got)


def test_closed_form_bias_direction_and_growth_with_density():
    """Measured: the closed form (product of expectations) is BELOW the exact value for a
    densely sampled trajectory near an object, and the gap grows with the sampling density."""
    gaps = []
    for T in (5, 20, 80):
        P = np.stack([np.linspace(-6, 6, T), np.zeros(T)], -1)
        exact = grid_log_avoid_one(P, MU1[0], VAR1[0])
        closed = float(sat.log_avoid_closed(P, MU1, VAR1, P_O, R_O))
        gaps.append(exact - closed)
    assert all(g > 0 for g in gaps), gaps
    assert gaps[0] < gaps[1] < gaps[2]
    assert gaps[2] > 10.0  # ~41 nats for 80 points: the closed form is far too pessimistic
    # the quadrature estimator tracks the exact value for the dense trajectory
    P = np.stack([np.linspace(-6, 6, 80), np.zeros(80)], -1)
    exact = grid_log_avoid_one(P, MU1[0], VAR1[0])
    assert float(sat.log_avoid_exact(P, MU1, VAR1, P_O, R_O, points=24)) == pytest.approx(exact, abs=1e-2)


def test_log_reach_against_formula():
    rng = np.random.default_rng(10)
    P = rng.uniform(0, 100, size=(4, 2, 6, 2))
    goal, r_d = (90.0, 50.0), 25.0
    got = sat.log_reach(P, goal, r_d)
    assert got.shape == (4, 2)
    for idx in np.ndindex(4, 2):
        ref = sum(-((x[0] - goal[0]) ** 2 + (x[1] - goal[1]) ** 2) / (2 * r_d**2) for x in P[idx])
        assert got[idx] == pytest.approx(ref, rel=1e-12)
    assert float(sat.log_reach(np.array([[90.0, 50.0]]), goal, r_d)) == 0.0


def test_log_avoid_known_against_loop():
    rng = np.random.default_rng(12)
    P = rng.uniform(0, 20, size=(3, 8, 2))
    objs = rng.uniform(0, 20, size=(4, 2))
    got = sat.log_avoid_known(P, objs, P_O, R_O)
    for k in range(3):
        ref = sum(math.log(p_avoid(x, o)) for x in P[k] for o in objs)
        assert got[k] == pytest.approx(ref, rel=1e-12)
    np.testing.assert_allclose(sat.avoid_known(P[0, 0], objs[0], P_O, R_O), p_avoid(P[0, 0], objs[0]), rtol=1e-14)


def test_known_objects_limit():
    """With the variance -> 0 both estimators tend to the known-object value."""
    rng = np.random.default_rng(13)
    P = rng.uniform(0, 20, size=(3, 8, 2))
    objs = rng.uniform(0, 20, size=(4, 2))
    known = sat.log_avoid_known(P, objs, P_O, R_O)
    errs = []
    for v in (1e-2, 1e-4, 1e-8):
        closed = sat.log_avoid_closed(P, objs, np.full(4, v), P_O, R_O)
        exact = sat.log_avoid_exact(P, objs, np.full(4, v), P_O, R_O, points=4)
        errs.append(np.abs(closed - known).max())
        assert np.abs(exact - known).max() < 100 * v
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-6

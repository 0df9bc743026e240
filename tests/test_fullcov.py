"""Full-covariance PA reward (the groundwork of the negative-information belief): the numba kernel
:func:`escortopt.kernels.pa_reward_full` and the CasADi twins
:func:`escortopt.symbolic.log_avoid_full` / :func:`escortopt.symbolic.pa_reward_full`
give the numpy reference's numbers (:func:`escortopt.detection.log_avoid_closed_full` +
:func:`escortopt.satisfaction.log_reach`), and the isotropic ones for ``cov = var I``."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from escortopt import detection as det
from escortopt import dynamics, kernels
from escortopt import satisfaction as sat
from escortopt import symbolic as sym
from tests.oracles.bench import bench_pa_reward_full

P_O, R_O, R_D = 0.95, 3.0, 25.0
GOAL = np.array([50.0, 40.0])
PRUNED_TERM = 4.3e-18  # bound on one pruned term (kernels module docstring)


def spd(rng, N, cond_max=100.0, scale=(0.05, 30.0)):
    """N random SPD 2x2 covariances: the larger eigenvalue log-uniform on ``scale``, the
    condition number log-uniform up to ``cond_max``, a uniform orientation."""
    big = np.exp(rng.uniform(*np.log(scale), N))
    small = big / np.exp(rng.uniform(0, np.log(cond_max), N))
    th = rng.uniform(0, np.pi, N)
    c, s = np.cos(th), np.sin(th)
    Q = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2) rotations
    return np.einsum("nij,nj,nkj->nik", Q, np.stack([big, small], -1), Q)


def reference(P, mean, cov, goal=GOAL, p_o=P_O, r_o=R_O, r_d=R_D):
    return det.log_avoid_closed_full(P, mean, cov, p_o, r_o) + sat.log_reach(P, goal, r_d)


def scene(seed, K=150, T=12, N=15, spread=100.0, cond_max=100.0):
    """Samples over a square of side ``spread``; half the objects among them, half up to
    three times farther out (mostly culled)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, spread, (K, T, 2))
    mean = np.concatenate([rng.uniform(0, spread, (N - N // 2, 2)), rng.uniform(-spread, 2 * spread, (N // 2, 2))])
    return rng, P, mean, spd(rng, N, cond_max)


def to_entries(cov):
    """(N, 2, 2) -> (3, N) = (s_xx, s_xy, s_yy): the symbolic functions' covariance input."""
    return np.stack([cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]])


# --- kernel ---------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(4))
def test_kernel_matches_numpy_reference(seed):
    # K spans several culling blocks (and a partial last one)
    _, P, mean, cov = scene(seed, K=2 * kernels.BLOCK + 22)
    assert np.linalg.cond(cov).max() > 20
    ref = reference(P, mean, cov)
    np.testing.assert_allclose(kernels.pa_reward_full(P, mean, cov, GOAL, P_O, R_O, R_D), ref, rtol=1e-9, atol=0)
    # the avoid part alone (a reach term of ~0): 1e-9 of it, or 1e-12 where it is nearly 0
    # (a log of a product of factors near 1 keeps the product's absolute rounding, T N eps)
    la = det.log_avoid_closed_full(P, mean, cov, P_O, R_O)
    assert la.min() < -1
    np.testing.assert_allclose(kernels.pa_reward_full(P, mean, cov, GOAL, P_O, R_O, 1e12), la, rtol=1e-9, atol=1e-12)


def test_kernel_objects_near_the_path_and_long_products():
    # objects sitting on the samples with P_O near 1: the product would underflow unflushed
    rng = np.random.default_rng(9)
    P = rng.normal(0, 0.2, (5, 30, 2))
    mean = rng.normal(0, 0.5, (300, 2))
    cov = spd(rng, 300, 100.0, (1e-3, 4.0))
    la = det.log_avoid_closed_full(P, mean, cov, 0.9999, R_O)
    assert la.max() < -1000  # exp of this underflows
    np.testing.assert_allclose(kernels.pa_reward_full(P, mean, cov, np.zeros(2), 0.9999, R_O, 1e12), la, rtol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_kernel_is_the_isotropic_kernel_for_isotropic_covariances(seed):
    rng, P, mean, _ = scene(seed, K=kernels.BLOCK + 9)
    var = np.exp(rng.uniform(np.log(1e-4), np.log(100), len(mean)))
    got = kernels.pa_reward_full(P, mean, var[:, None, None] * np.eye(2), GOAL, P_O, R_O, R_D)
    np.testing.assert_allclose(got, kernels.pa_reward(P, mean, var, GOAL, P_O, R_O, R_D), rtol=1e-12, atol=0)


def test_every_term_pruned_leaves_the_reach_term():
    # objects 1 km away: every block culled, the result the reach term exactly, and the
    # numpy reference within the pruning bound of it
    rng = np.random.default_rng(5)
    P = rng.uniform(0, 50, (70, 20, 2))
    mean = 1000.0 + rng.uniform(0, 50, (20, 2))
    cov = spd(rng, 20, 100.0, (1.0, 100.0))
    got = kernels.pa_reward_full(P, mean, cov, GOAL, P_O, R_O, R_D)
    reach = kernels.pa_reward_full(P, np.zeros((0, 2)), np.zeros((0, 2, 2)), GOAL, P_O, R_O, R_D)
    np.testing.assert_array_equal(got, reach)
    np.testing.assert_allclose(reach, sat.log_reach(P, GOAL, R_D), rtol=1e-14)
    assert np.all(np.abs(got - reference(P, mean, cov)) <= 20 * 20 * PRUNED_TERM + 1e-13 * np.abs(got))


def test_terms_just_past_the_threshold_along_the_narrow_axis_are_pruned():
    # S = diag(1, 100): B = diag(10, 109).  The samples lie on the x axis at z just past
    # PRUNE_Z, where the eigenvalue bound (d^2 / (2 * 109)) is far from culling them: the
    # per-term test prunes each, within the stated bound of the reference
    cov = np.tile(np.diag([1.0, 100.0]), (20, 1, 1))
    d = np.sqrt(2 * 10.0 * (kernels.PRUNE_Z + 1e-9))
    P = np.array([[[d, 0.0]] * 20, [[-d, 0.0]] * 20])
    mean = np.zeros((20, 2))
    got = kernels.pa_reward_full(P, mean, cov, np.zeros(2), P_O, R_O, 1e12)
    ref = det.log_avoid_closed_full(P, mean, cov, P_O, R_O)
    assert np.all(got == pytest.approx(0.0, abs=1e-20))  # pruned, not culled: the box bound is ~3.7
    assert np.all((ref < 0) & (np.abs(got - ref) <= 20 * 20 * PRUNED_TERM))
    # along the wide axis at the same distance the terms are large and kept
    Py = P[..., ::-1].copy()
    np.testing.assert_allclose(kernels.pa_reward_full(Py, mean, cov, np.zeros(2), P_O, R_O, 1e12),
                               det.log_avoid_closed_full(Py, mean, cov, P_O, R_O), rtol=1e-9)


def test_culling_changes_no_result():
    # objects just beyond the culling distance of a block's box in the direction of the
    # largest eigenvalue: the block culls them, and the samples evaluated one by one
    # (boxes of one trajectory) or all together give the same numbers as the reference
    rng = np.random.default_rng(13)
    cov = spd(rng, 12, 100.0, (1.0, 50.0))
    P = rng.uniform(0, 20, (kernels.BLOCK, 10, 2))
    lam_max = np.linalg.eigvalsh(cov)[:, 1] + R_O**2
    reach = np.sqrt(2 * lam_max * kernels.PRUNE_Z * (1 + 1e-6))
    ang = rng.uniform(0, 2 * np.pi, 12)
    mean = np.stack([20 + reach * np.abs(np.cos(ang)), 20 + reach * np.abs(np.sin(ang))], -1)
    together = kernels.pa_reward_full(P, mean, cov, GOAL, P_O, R_O, 1e12)
    one_by_one = np.concatenate([kernels.pa_reward_full(P[k:k + 1], mean, cov, GOAL, P_O, R_O, 1e12)
                                 for k in range(len(P))])
    np.testing.assert_array_equal(together, one_by_one)
    ref = det.log_avoid_closed_full(P, mean, cov, P_O, R_O)
    assert np.all(np.abs(together - ref) <= 10 * 12 * PRUNED_TERM)
    # and with objects inside the box everything still agrees, culled or not
    mean[:4] = rng.uniform(0, 20, (4, 2))
    together = kernels.pa_reward_full(P, mean, cov, GOAL, P_O, R_O, 1e12)
    one_by_one = np.concatenate([kernels.pa_reward_full(P[k:k + 1], mean, cov, GOAL, P_O, R_O, 1e12)
                                 for k in range(len(P))])
    ref = det.log_avoid_closed_full(P, mean, cov, P_O, R_O)
    np.testing.assert_allclose(together, ref, rtol=1e-9)
    np.testing.assert_allclose(one_by_one, together, rtol=1e-13)


def test_kernel_rejects_covariances_that_are_not_psd():
    P = np.zeros((2, 3, 2))
    with pytest.raises(ValueError, match="positive semi-definite"):
        kernels.pa_reward_full(P, np.zeros((1, 2)), np.array([[[1.0, 2.0], [2.0, 1.0]]]), GOAL, P_O, R_O, R_D)
    with pytest.raises(ValueError, match="covariances"):
        kernels.pa_reward_full(P, np.zeros((2, 2)), np.eye(2)[None], GOAL, P_O, R_O, R_D)


@st.composite
def _problem(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    K = draw(st.integers(1, 80))
    T = draw(st.integers(1, 15))
    N = draw(st.integers(0, 12))
    cond = draw(st.floats(1.0, 1e3))
    p_o = draw(st.floats(0.0, 0.99))
    r_o = draw(st.floats(0.3, 10.0))
    spread = draw(st.floats(1.0, 200.0))
    return seed, K, T, N, cond, p_o, r_o, spread


@settings(max_examples=60, deadline=None)
@given(_problem())
def test_kernel_equals_numpy_for_random_spd_covariances(problem):
    seed, K, T, N, cond, p_o, r_o, spread = problem
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, spread, (K, T, 2))
    mean = rng.uniform(-0.5 * spread, 1.5 * spread, (N, 2))
    cov = spd(rng, N, cond, (1e-3, 100.0))
    goal = rng.uniform(0, spread, 2)
    ref = reference(P, mean, cov, goal, p_o, r_o, R_D)
    got = kernels.pa_reward_full(P, mean, cov, goal, p_o, r_o, R_D)
    # atol: per term, a pruned term or the rounding of a factor near 1 (which a log of the
    # product keeps absolutely, however small the total)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=T * N * (PRUNED_TERM + 2.3e-16))


def test_bench_runs_and_reports_both_kernels():
    out = bench_pa_reward_full(K=70, T=5, N=4, repeats=1)
    assert set(out) == {"spread", "near"} and all(v["full_s"] > 0 and v["isotropic_s"] > 0 for v in out.values())


# --- symbolic -------------------------------------------------------------------------

def sym_scene(seed, T=6, N=4):
    rng = np.random.default_rng(seed)
    mean = np.stack([rng.uniform(12, 35, N), rng.uniform(40, 60, N)], -1)
    cov = spd(rng, N, 100.0, (0.5, 30.0))
    x0 = np.array([10.0, 50.0, rng.uniform(-0.3, 0.3)])
    U = rng.uniform(-0.4, 0.4, T)
    return rng, mean, cov, x0, U


def num(x):
    return np.array(ca.DM(x).full(), dtype=float)


def test_symbolic_names_and_shapes():
    f = sym.log_avoid_full(3, 2)
    assert f.name_in() == ["X", "mean", "covariance", "P_O", "r_O"] and f.name_out() == ["log_p_avoid"]
    assert f.size_in("covariance") == (3, 2)
    g = sym.pa_reward_full(4, 3)
    assert g.name_in() == [*sym.pa_reward(4, 3).name_in()[:3], "covariance", *sym.pa_reward(4, 3).name_in()[4:]]
    assert g.name_out() == ["reward"] and g.size_in("covariance") == (3, 3) and g.size_in("mean") == (2, 3)


@pytest.mark.parametrize("seed", range(3))
def test_symbolic_log_avoid_full_matches_numpy(seed):
    rng, mean, cov, *_ = sym_scene(seed, N=5)
    P = np.stack([np.linspace(10, 40, 7), rng.uniform(45, 55, 7)], -1)
    got = float(sym.log_avoid_full(7, 5)(P.T, mean.T, to_entries(cov), P_O, R_O))
    ref = float(det.log_avoid_closed_full(P, mean, cov, P_O, R_O))
    assert ref < -1e-3  # the path passes near the objects
    assert got == pytest.approx(ref, rel=1e-9, abs=0)


@pytest.mark.parametrize("seed", range(3))
def test_symbolic_pa_reward_full_matches_numpy_and_kernel(seed):
    _, mean, cov, x0, U = sym_scene(seed)
    T, N = len(U), len(mean)
    got = float(sym.pa_reward_full(T, N)(x0=x0, U=U, mean=mean.T, covariance=to_entries(cov), goal=GOAL, speed=4.0,
                                         dt=1.0, u_max=0.6, P_O=P_O, r_O=R_O, r_D=R_D)["reward"])
    P = dynamics.rollout(x0, U[None], 4.0, 1.0, 0.6)[:, 1:, :2]
    ref = float(reference(P, mean, cov)[0])
    assert got == pytest.approx(ref, rel=1e-9, abs=0)
    assert float(kernels.pa_reward_full(P, mean, cov, GOAL, P_O, R_O, R_D)[0]) == pytest.approx(got, rel=1e-9, abs=0)
    # the expression helper composes with the positions directly
    X = ca.SX.sym("X", 2, T)
    expr = ca.Function("e", [X], [sym.pa_reward_full_expr(X, mean.T, to_entries(cov), GOAL, P_O, R_O, R_D)])
    assert float(expr(P[0].T)) == pytest.approx(ref, rel=1e-9, abs=0)


@pytest.mark.parametrize("seed", range(2))
def test_symbolic_full_is_the_isotropic_one_for_isotropic_covariances(seed):
    rng, mean, _, x0, U = sym_scene(seed)
    T, N = len(U), len(mean)
    var = rng.uniform(0.5, 25.0, N)
    entries = np.stack([var, np.zeros(N), var])
    args = dict(x0=x0, U=U, mean=mean.T, goal=GOAL, speed=4.0, dt=1.0, u_max=0.6, P_O=P_O, r_O=R_O, r_D=R_D)
    full = float(sym.pa_reward_full(T, N)(covariance=entries, **args)["reward"])
    iso = float(sym.pa_reward(T, N)(variance=var, **args)["reward"])
    assert full == pytest.approx(iso, rel=1e-12, abs=0)
    P = rng.uniform(10, 40, (T, 2))
    assert float(sym.log_avoid_full(T, N)(P.T, mean.T, entries, P_O, R_O)) == pytest.approx(
        float(sym.log_avoid(T, N)(P.T, mean.T, var, P_O, R_O)), rel=1e-12, abs=0)


def _fd_check(fun, x, grad, h=1e-6, tol=1e-6):
    for j in range(len(x)):
        e = np.zeros_like(x)
        e[j] = h
        fd = (fun(x + e) - fun(x - e)) / (2 * h)
        assert fd == pytest.approx(grad[j], rel=tol, abs=tol)


def test_symbolic_pa_reward_full_gradient_against_finite_differences():
    _, mean, cov, x0, u0 = sym_scene(4)
    T, N = len(u0), len(mean)
    f = sym.pa_reward_full(T, N)
    entries = to_entries(cov)
    U, C = ca.SX.sym("U", T), ca.SX.sym("C", 3, N)
    r = f(x0, U, mean.T, C, GOAL, 4.0, 1.0, 0.6, P_O, R_O, R_D)
    g = ca.Function("g", [U, C], [ca.gradient(r, U), ca.gradient(r, ca.vec(C))])
    gU, gC = (num(v).ravel() for v in g(u0, entries))
    assert np.all(np.isfinite(gU)) and np.any(gU != 0) and np.any(gC != 0)

    def value(u, c):
        return float(f(x0, u, mean.T, c, GOAL, 4.0, 1.0, 0.6, P_O, R_O, R_D))

    _fd_check(lambda u: value(u, entries), u0, gU)  # u0 inside the clip range: differentiable
    # with respect to the covariance entries too (column-major, as ca.vec orders them)
    _fd_check(lambda c: value(u0, c.reshape(N, 3).T), entries.T.ravel(), gC)

"""escortopt.symbolic on moving objects (docs/model.md): every CasADi twin agrees with the numpy
reference (escortopt.motion, escortopt.rewards.MovingEscortScorer) to 1e-9.

The escorts' rewards are compared with the hard range indicator (the reference's), and
the smooth one where it is saturated (every pose at least 0.1 m from a range edge, a
sharpness of 1000/m: the logistic is 0 or 1 in floating point there), as tests/test_symbolic.py
does for the static rewards.  Sizes are small (T <= 6, N <= 3) to keep the build times low.
"""

import casadi as ca
import numpy as np
import pytest

from escortopt import dynamics, motion
from escortopt import symbolic as sym
from escortopt.rewards import EscortModel, MovingEscortScorer

SEEDS = [0, 1, 2]
V, DT, U_MAX, Q = 4.0, 1.0, 0.6, 0.05
P_O, R_O, R_D, R_S, SIGMA = 0.95, 3.0, 25.0, 10.0, 0.8  # sigma != 1 on purpose
GOAL = np.array([90.0, 50.0])
MODEL = EscortModel(R_S, SIGMA, P_O, R_O)


def num(x):
    return np.array(ca.DM(x).full(), dtype=float)


def random_C(rng, N):
    """(N, 3) positive definite (c_pp, c_pv, c_vv) rows."""
    pp, vv = rng.uniform(0.5, 25.0, N), rng.uniform(0.05, 0.5, N)
    pv = rng.uniform(-0.8, 0.8, N) * np.sqrt(pp * vv)
    return np.stack([pp, pv, vv], -1)


def scene(rng, N, T):
    """A moving belief near the escorts' path and its track over T steps."""
    mean = np.stack([rng.uniform(14, 34, N), rng.uniform(42, 58, N)], -1)
    velocity = rng.uniform(-1.0, 1.0, (N, 2))
    C = random_C(rng, N)
    return mean, velocity, C, motion.track(mean, velocity, C, T, DT, Q)


def escorts(rng, T, B):
    x0_E = np.stack([np.full(B, 10.0), 50 + rng.uniform(-6, 6, B), rng.uniform(-0.4, 0.4, B)])  # (3, B)
    U_E = rng.uniform(-0.6, 0.6, (T, B))
    P = [dynamics.rollout(x0_E[:, b], U_E[:, b][None], V, DT, U_MAX)[0, 1:, :2] for b in range(B)]  # (T, 2) each
    return x0_E, U_E, P


def pa_path(rng, T):
    return dynamics.rollout(np.array([10.0, 50.0, 0.0]), rng.uniform(-0.6, 0.6, (1, T)), 2.0, DT, U_MAX)[0, 1:, :2]


# ---------------------------------------------------------------- names and layout

@pytest.mark.parametrize("f,ins,outs", [
    (lambda: sym.track(3, 2), ["mean", "velocity", "C", "dt", "q", "a"], ["mean_t", "var_t"]),
    (lambda: sym.log_avoid_moving(3, 2), ["X", "mean_t", "var_t", "P_O", "r_O"], ["log_p_avoid"]),
    (lambda: sym.pa_reward_moving(3, 2), ["x0", "U", "mean_t", "var_t", "goal", "speed", "dt", "u_max", "P_O",
                                          "r_O", "r_D"], ["reward"]),
    (lambda: sym.smoothed_variance(3), ["C", "counts", "dt", "q", "sigma", "a"], ["variance"]),
    (lambda: sym.causal_variance(3, 1), ["C", "counts", "dt", "q", "sigma", "a"], ["variance"]),
    (lambda: sym.counted_variance(3, 2, 2, 1), ["x0_E", "U_E", "mean_t", "C", "speed", "dt", "u_max", "q", "R_S",
                                                "sigma", "sharpness", "a"], ["var_t"]),
    (lambda: sym.mi_ucb_reward_moving(2, 2, 2), ["x0_E", "U_E", "mean_t", "var_t", "C", "speed", "dt", "u_max",
                                                 "q", "R_S", "sigma", "sharpness", "a"], ["reward"]),
    (lambda: sym.si_reward_moving(2, 2, 2), ["X_A", "x0_E", "U_E", "mean_t", "var_t", "C", "speed", "dt",
                                             "u_max", "q", "R_S", "sigma", "P_O", "r_O", "sharpness", "a"], ["reward"]),
    (lambda: sym.se_reward_moving(2, 2, 2), ["X_A", "x0_E", "U_E", "mean_t", "var_t", "C", "speed", "dt",
                                             "u_max", "q", "R_S", "sigma", "P_O", "r_O", "sharpness", "a"], ["reward"]),
])
def test_documented_names(f, ins, outs):
    f = f()
    assert f.name_in() == ins
    assert f.name_out() == outs


@pytest.mark.parametrize("seed", SEEDS)
def test_track(seed):
    rng = np.random.default_rng(seed)
    T, N = 5, 3
    mean, velocity, C, tr = scene(rng, N, T)
    out = sym.track(T, N)(mean=mean.T, velocity=velocity.T, C=C.T, dt=DT, q=Q)
    mean_t, var_t = sym.track_values(tr)
    np.testing.assert_allclose(num(out["mean_t"]), mean_t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(num(out["var_t"]), var_t, rtol=1e-12, atol=1e-12)
    # the layout: step t's means in columns (t-1) N .. t N - 1
    assert mean_t[:, 2 * N + 1] == pytest.approx(tr.mean[2, 1])


# ---------------------------------------------------------------- the PA's term

@pytest.mark.parametrize("seed", SEEDS)
def test_pa_reward_moving(seed):
    rng = np.random.default_rng([seed, 1])
    T, N = 6, 3
    _, _, _, tr = scene(rng, N, T)
    x0, U = np.array([10.0, 50.0, 0.1]), rng.uniform(-0.6, 0.6, T)
    X = dynamics.rollout(x0, U[None], 2.0, DT, U_MAX)[0, 1:, :2]  # (T, 2)
    mean_t, var_t = sym.track_values(tr)
    ref = float(motion.pa_reward_moving(X[None], tr, GOAL, P_O, R_O, R_D)[0])
    got = float(sym.pa_reward_moving(T, N)(x0, U, mean_t, var_t, GOAL, 2.0, DT, U_MAX, P_O, R_O, R_D))
    assert got == pytest.approx(ref, rel=1e-10, abs=1e-9)
    la = float(sym.log_avoid_moving(T, N)(X.T, mean_t, var_t, P_O, R_O))
    ref_la = float(motion.moving_avoid_terms(X[None], tr.mean, tr.var[None], P_O, R_O).sum())
    assert la == pytest.approx(ref_la, rel=1e-10, abs=1e-9)
    assert ref_la < -1e-3  # not vacuous: the path passes near the moving objects


# ---------------------------------------------------------------- the smoother

@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("fractional", [False, True])
def test_smoothed_variance(seed, fractional):
    rng = np.random.default_rng([seed, 2, fractional])
    T, M = 6, 8
    C = random_C(rng, M)
    counts = rng.uniform(0, 2, (M, T)) if fractional else rng.integers(0, 3, (M, T)).astype(float)
    counts[0] = 0.0  # no look at all: the prediction itself
    ref = motion.smoothed_variance(C, counts, DT, Q, SIGMA**2)
    f = sym.smoothed_variance(T)
    got = np.stack([num(f(C[m], counts[m], DT, Q, SIGMA, 0.0)).ravel() for m in range(M)])
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)
    tr = motion.track(np.zeros((1, 2)), np.zeros((1, 2)), C[:1], T, DT, Q)
    np.testing.assert_allclose(got[0], tr.var[:, 0], rtol=1e-12)


def test_smoothed_variance_of_a_static_object_is_the_papers():
    """v = 0 with no velocity uncertainty and (almost) no process noise: 1 / (lambda + n / sigma^2)."""
    T, lam = 5, 0.2
    counts = np.array([0.0, 1.0, 0.0, 2.0, 1.0])
    got = num(sym.smoothed_variance(T)([1 / lam, 0.0, 1e-14], counts, DT, 1e-14, SIGMA, 0.0)).ravel()
    np.testing.assert_allclose(got, 1 / (lam + counts.sum() / SIGMA**2), rtol=1e-6)


# ---------------------------------------------------------------- the escorts' rewards

def numpy_rewards(tr, P, X_A):
    """The numpy reference (MovingEscortScorer): escort 0's positions own, the rest mates."""
    mates = sum((motion.look_counts(p[None], tr.mean, R_S) for p in P[1:]), np.zeros((1, *tr.var.shape)))
    out = {}
    for method in ("mi-ucb", "si", "se"):
        scorer = MovingEscortScorer(method, tr, X_A[None, None], mates, MODEL, "numpy")
        out[method] = float(scorer(P[0][None])[0])
    return out


def symbolic_rewards(T, N, B, tr, x0_E, U_E, X_A, indicator, sharpness):
    mean_t, var_t = sym.track_values(tr)
    common = dict(x0_E=x0_E, U_E=U_E, mean_t=mean_t, var_t=var_t, C=tr.C.T, speed=V, dt=DT, u_max=U_MAX, q=Q,
                  R_S=R_S, sigma=SIGMA, sharpness=sharpness)
    out = {"mi-ucb": float(sym.mi_ucb_reward_moving(T, N, B, indicator)(**common)["reward"])}
    for name, method in (("si_reward_moving", "si"), ("se_reward_moving", "se")):
        f = getattr(sym, name)(T, N, B, indicator)
        out[method] = float(f(X_A=X_A.T, P_O=P_O, r_O=R_O, **common)["reward"])
    return out


def edge_margin(P, tr):
    """The smallest |distance - R_S| of any escort pose to any object's mean at its step."""
    d = np.concatenate([np.linalg.norm(p[:, None, :] - tr.mean, axis=-1).ravel() for p in P])
    return float(np.abs(d - R_S).min())


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("B", [1, 2])
def test_escort_rewards_hard(seed, B):
    rng = np.random.default_rng([seed, 3, B])
    T, N = 5, 3
    _, _, _, tr = scene(rng, N, T)
    x0_E, U_E, P = escorts(rng, T, B)
    X_A = pa_path(rng, T)
    ref = numpy_rewards(tr, P, X_A)
    got = symbolic_rewards(T, N, B, tr, x0_E, U_E, X_A, "hard", 3.0)
    for method in ref:
        assert got[method] == pytest.approx(ref[method], rel=1e-9, abs=1e-12), method


def test_escort_rewards_nonzero_case_covered():
    """The comparison above is not vacuous: the escorts look, and SI, SE and MI-UCB move."""
    vals = {m: [] for m in ("mi-ucb", "si", "se")}
    for seed in SEEDS:
        for B in (1, 2):
            rng = np.random.default_rng([seed, 3, B])
            _, _, _, tr = scene(rng, 3, 5)
            _, _, P = escorts(rng, 5, B)
            for m, v in numpy_rewards(tr, P, pa_path(rng, 5)).items():
                vals[m].append(v)
    for m, v in vals.items():
        assert max(abs(x) for x in v) > 1e-4, m


@pytest.mark.parametrize("seed", SEEDS)
def test_saturated_smooth_indicator_is_the_hard_one(seed):
    rng = np.random.default_rng([seed, 4])
    T, N, B = 5, 3, 2
    _, _, _, tr = scene(rng, N, T)
    x0_E, U_E, P = escorts(rng, T, B)
    X_A = pa_path(rng, T)
    if edge_margin(P, tr) < 0.1:
        pytest.skip("a pose within 0.1 m of a range edge: the smooth indicator is not saturated there")
    ref = numpy_rewards(tr, P, X_A)
    got = symbolic_rewards(T, N, B, tr, x0_E, U_E, X_A, "smooth", 1000.0)
    for method in ref:
        assert got[method] == pytest.approx(ref[method], rel=1e-9, abs=1e-12), method


@pytest.mark.parametrize("name", ["mi_ucb_reward_moving", "si_reward_moving", "se_reward_moving"])
def test_smooth_escort_reward_gradient(name):
    rng = np.random.default_rng(6)
    T, N, B = 4, 2, 1
    _, _, _, tr = scene(rng, N, T)
    x0_E, _, _ = escorts(rng, T, B)
    X_A = pa_path(rng, T)
    mean_t, var_t = sym.track_values(tr)
    U = ca.SX.sym("U", T, B)
    kw = dict(x0_E=x0_E, U_E=U, mean_t=mean_t, var_t=var_t, C=tr.C.T, speed=V, dt=DT, u_max=U_MAX, q=Q, R_S=R_S,
              sigma=SIGMA, sharpness=1.0)
    if name != "mi_ucb_reward_moving":
        kw.update(X_A=X_A.T, P_O=P_O, r_O=R_O)
    r = getattr(sym, name)(T, N, B, "smooth")(**kw)["reward"]
    g, fr = ca.Function("g", [U], [ca.gradient(r, U)]), ca.Function("r", [U], [r])
    u0 = rng.uniform(-0.4, 0.4, T)
    grad = num(g(u0)).ravel()
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)
    h = 1e-6
    for j in range(T):
        e = np.zeros(T)
        e[j] = h
        fd = (float(fr(u0 + e)) - float(fr(u0 - e))) / (2 * h)
        assert fd == pytest.approx(grad[j], rel=1e-4, abs=1e-6)

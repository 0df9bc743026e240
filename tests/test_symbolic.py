"""escortopt.symbolic: every CasADi Function agrees with its numpy twin to 1e-9.

Sizes are small (T <= 6, N <= 3, points <= 3) to keep the SX build time low.
"""

import itertools
import math

import casadi as ca
import numpy as np
import pytest

from escortopt import dynamics, rewards
from escortopt import satisfaction as sat
from escortopt import symbolic as sym
from escortopt.belief import Belief, predicted_information

SEEDS = [0, 1, 2]
V, DT, U_MAX = 4.0, 1.0, 0.6
P_O, R_O, R_D, R_S, SIGMA = 0.95, 3.0, 25.0, 10.0, 0.8  # sigma != 1 on purpose
GOAL = np.array([90.0, 50.0])


def num(x):
    return np.array(ca.DM(x).full(), dtype=float)


def scene(rng, N):
    mean = np.stack([rng.uniform(12, 35, N), rng.uniform(40, 60, N)], -1)  # (N, 2)
    info = rng.uniform(1 / 25, 2.0, N)
    return mean, info


# ---------------------------------------------------------------- documented names

@pytest.mark.parametrize("f,ins,outs", [
    (lambda: sym.unicycle_step, ["state", "turn_rate", "speed", "dt"], ["next_state"]),
    (lambda: sym.expected_avoid, ["position", "object_mean", "object_variance", "P_O", "r_O"], ["p_avoid"]),
    (lambda: sym.binary_entropy, ["log_p"], ["h"]),
    (lambda: sym.rollout(3), ["x0", "U", "speed", "dt", "u_max"], ["X"]),
    (lambda: sym.log_avoid(3, 2), ["X", "mean", "variance", "P_O", "r_O"], ["log_p_avoid"]),
    (lambda: sym.log_avoid_exact(2, 1, 2), ["X", "mean", "variance", "P_O", "r_O"], ["log_p_avoid"]),
    (lambda: sym.log_reach(3), ["X", "goal", "r_D"], ["log_p_reach"]),
    (lambda: sym.pa_reward(3, 2), ["x0", "U", "mean", "variance", "goal", "speed", "dt", "u_max",
                                   "P_O", "r_O", "r_D"], ["reward"]),
    (lambda: sym.predicted_information(3, 2), ["P_E", "mean", "info", "R_S", "sigma", "sharpness"],
     ["info_pred"]),
    (lambda: sym.mi_ucb_reward(2, 2, 2), ["x0_E", "U_E", "mean", "info", "speed", "dt", "u_max", "R_S",
                                          "sigma", "sharpness"], ["reward"]),
    (lambda: sym.si_reward(2, 2, 2), ["X_A", "x0_E", "U_E", "mean", "info", "speed", "dt", "u_max", "R_S",
                                      "sigma", "P_O", "r_O", "sharpness"], ["reward"]),
    (lambda: sym.se_reward(2, 2, 2), ["X_A", "x0_E", "U_E", "mean", "info", "speed", "dt", "u_max", "R_S",
                                      "sigma", "P_O", "r_O", "sharpness"], ["reward"]),
])
def test_documented_names(f, ins, outs):
    f = f()
    assert f.name_in() == ins
    assert f.name_out() == outs


def test_documented_shapes():
    f = sym.pa_reward(4, 3)
    assert f.size_in("U") == (4, 1) and f.size_in("mean") == (2, 3) and f.size_in("variance") == (3, 1)
    assert sym.rollout(4).size_out("X") == (3, 5)
    assert sym.mi_ucb_reward(4, 3, 2).size_in("U_E") == (4, 2)
    assert sym.mi_ucb_reward(4, 3, 2).size_in("x0_E") == (3, 2)
    assert sym.si_reward(4, 3, 2).size_in("X_A") == (2, 4)
    assert sym.predicted_information(5, 3).size_in("P_E") == (2, 5)


# ---------------------------------------------------------------- size-free functions

@pytest.mark.parametrize("seed", SEEDS)
def test_unicycle_step(seed):
    rng = np.random.default_rng(seed)
    for u in [0.0, 1e-9, -3e-5, 1e-4, *rng.uniform(-2, 2, 5)]:
        state = rng.uniform([-50, -50, -7], [50, 50, 7])
        v, dt = rng.uniform(0.5, 5), rng.uniform(0.1, 3)
        got = num(sym.unicycle_step(state, u, v, dt)).ravel()
        ref = dynamics.step(state, np.array(u), v, dt, np.inf)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_expected_avoid(seed):
    rng = np.random.default_rng(seed)
    for _ in range(10):
        x, mu = rng.uniform(0, 20, 2), rng.uniform(0, 20, 2)
        var, p_o, r_o = rng.uniform(0.01, 30), rng.uniform(0.1, 0.99), rng.uniform(0.5, 5)
        got = float(sym.expected_avoid(x, mu, var, p_o, r_o))
        ref = float(sat.expected_avoid(x, mu, var, p_o, r_o))
        assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_binary_entropy():
    lps = [0.0, -1e-300, -1e-12, -0.1, -math.log(2), -1.0, -5.0, -40.0, -800.0, -np.inf,
           *np.random.default_rng(0).uniform(-30, 0, 20)]
    for lp in lps:
        got = float(sym.binary_entropy(lp))
        ref = float(rewards.binary_entropy_from_log(np.array(lp)))
        assert math.isfinite(got)
        assert got == pytest.approx(ref, rel=1e-9, abs=0)


# ---------------------------------------------------------------- horizon functions

@pytest.mark.parametrize("seed", SEEDS)
def test_rollout(seed):
    rng = np.random.default_rng(seed)
    T = 6
    x0 = rng.uniform([0, 0, -3], [100, 100, 3])
    U = rng.uniform(-1.2, 1.2, T)  # beyond u_max: clipped in both
    U[0] = 0.0
    got = num(sym.rollout(T)(x0, U, V, DT, U_MAX))
    ref = dynamics.rollout(x0, U[None], V, DT, U_MAX)[0].T
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_log_avoid_closed(seed):
    rng = np.random.default_rng(seed)
    T, N = 5, 3
    mean, info = scene(rng, N)
    P = np.stack([np.linspace(10, 40, T), rng.uniform(45, 55, T)], -1)
    got = float(sym.log_avoid(T, N)(P.T, mean.T, 1 / info, P_O, R_O))
    ref = float(sat.log_avoid_closed(P, mean, 1 / info, P_O, R_O))
    assert got == pytest.approx(ref, rel=1e-10, abs=1e-9)
    assert ref < -1e-3  # the path passes near the objects


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("points", [2, 3])
def test_log_avoid_exact(seed, points):
    rng = np.random.default_rng(seed)
    T, N = 4, 2
    mean, info = scene(rng, N)
    P = np.stack([np.linspace(10, 40, T), rng.uniform(45, 55, T)], -1)
    got = float(sym.log_avoid_exact(T, N, points)(P.T, mean.T, 1 / info, P_O, R_O))
    ref = float(sat.log_avoid_exact(P, mean, 1 / info, P_O, R_O, points))
    assert got == pytest.approx(ref, rel=1e-10, abs=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_log_reach(seed):
    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 100, (6, 2))
    got = float(sym.log_reach(6)(P.T, GOAL, R_D))
    assert got == pytest.approx(float(sat.log_reach(P, GOAL, R_D)), rel=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("estimator,points", [("closed", 6), ("exact", 3)])
def test_pa_reward(seed, estimator, points):
    rng = np.random.default_rng(seed)
    T, N = 5, 3
    mean, info = scene(rng, N)
    x0 = np.array([10.0, 50.0, rng.uniform(-0.3, 0.3)])
    U = rng.uniform(-1, 1, T)
    f = sym.pa_reward(T, N, estimator, points)
    got = float(f(x0=x0, U=U, mean=mean.T, variance=1 / info, goal=GOAL, speed=2.0, dt=DT, u_max=U_MAX,
                  P_O=P_O, r_O=R_O, r_D=R_D)["reward"])
    P = dynamics.rollout(x0, U[None], 2.0, DT, U_MAX)[0, 1:, :2]
    ref = float(rewards.pa_reward(P, Belief(mean, info), GOAL, P_O, R_O, R_D, estimator, points))
    assert got == pytest.approx(ref, rel=1e-10, abs=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_predicted_information_hard(seed):
    rng = np.random.default_rng(seed)
    P, N = 6, 3
    mean, info = scene(rng, N)
    PE = mean[rng.integers(0, N, P)] + rng.normal(0, 8, (P, 2))  # some in range, some not
    got = num(sym.predicted_information(P, N, "hard")(PE.T, mean.T, info, R_S, SIGMA, 1.0)).ravel()
    ref = predicted_information(info, PE, mean, R_S, SIGMA)
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    assert np.any(ref > info) and np.any(ref < info + P / SIGMA**2)


def test_smooth_indicator_approaches_hard():
    rng = np.random.default_rng(9)
    P, N = 6, 3
    mean, info = scene(rng, N)
    PE = mean[rng.integers(0, N, P)] + rng.normal(0, 8, (P, 2))
    d = np.linalg.norm(PE[:, None] - mean[None], axis=-1)
    PE[np.abs(d - R_S).min(1) < 0.5] += 100.0  # keep every pose >= 0.5 m off the range edge
    hard = num(sym.predicted_information(P, N, "hard")(PE.T, mean.T, info, R_S, SIGMA, 0.0)).ravel()
    smooth = sym.predicted_information(P, N, "smooth")
    errs = [np.abs(num(smooth(PE.T, mean.T, info, R_S, SIGMA, k)).ravel() - hard).max()
            for k in (0.5, 1.0, 5.0, 20.0, 100.0)]
    assert all(a > b or b == 0.0 for a, b in itertools.pairwise(errs)), errs
    assert errs[0] > 1e-2 and errs[-1] < 1e-9
    # the smooth indicator is 1/2 exactly at the range edge
    on_edge = (mean[0] + np.array([R_S, 0.0]))[:, None]
    val = num(sym.predicted_information(1, N, "smooth")(on_edge, mean.T, info, R_S, SIGMA, 7.0)).ravel()
    assert val[0] == pytest.approx(info[0] + 0.5 / SIGMA**2, rel=1e-12)


def _escort_inputs(rng, T, N, B):
    mean, info = scene(rng, N)
    x0_E = np.stack([np.full(B, 10.0), 50 + rng.uniform(-8, 8, B), rng.uniform(-0.5, 0.5, B)])  # (3, B)
    U_E = rng.uniform(-1, 1, (T, B))
    x0_A = np.array([10.0, 50.0, 0.0])
    X_A = dynamics.rollout(x0_A, rng.uniform(-0.6, 0.6, (1, T)), 2.0, DT, U_MAX)[0, 1:, :2]  # (T, 2)
    return mean, info, x0_E, U_E, X_A


def _numpy_info_pred(mean, info, x0_E, U_E):
    pos = np.concatenate([dynamics.rollout(x0_E[:, b], U_E[:, b][None], V, DT, U_MAX)[0, 1:, :2]
                          for b in range(x0_E.shape[1])])  # (B*T, 2)
    return predicted_information(info, pos, mean, R_S, SIGMA)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("B", [1, 2])
def test_escort_rewards_hard(seed, B):
    rng = np.random.default_rng([seed, B])
    T, N = 5, 3
    mean, info, x0_E, U_E, X_A = _escort_inputs(rng, T, N, B)
    info_pred = _numpy_info_pred(mean, info, x0_E, U_E)
    belief = Belief(mean, info)
    pa_P = X_A[None, None]  # (K=1, A=1, T, 2)
    common = dict(x0_E=x0_E, U_E=U_E, mean=mean.T, info=info, speed=V, dt=DT, u_max=U_MAX,
                  R_S=R_S, sigma=SIGMA, sharpness=3.0)
    got = float(sym.mi_ucb_reward(T, N, B)(**common)["reward"])
    ref = float(rewards.escort_reward("mi-ucb", pa_P, belief, info_pred[None], P_O, R_O)[0])
    assert got == pytest.approx(ref, rel=1e-10, abs=1e-9)
    for name, method in (("si_reward", "si"), ("se_reward", "se")):
        f = getattr(sym, name)(T, N, B)
        got = float(f(X_A=X_A.T, P_O=P_O, r_O=R_O, **common)["reward"])
        ref = float(rewards.escort_reward(method, pa_P, belief, info_pred[None], P_O, R_O)[0])
        assert got == pytest.approx(ref, rel=1e-9, abs=1e-12), name


def test_escort_rewards_nonzero_case_covered():
    """The comparison above is not vacuous: some seeds measure objects near the PA path."""
    vals = []
    for seed in SEEDS:
        rng = np.random.default_rng([seed, 2])
        mean, info, x0_E, U_E, X_A = _escort_inputs(rng, 5, 3, 2)
        ip = _numpy_info_pred(mean, info, x0_E, U_E)
        vals.append(float(rewards.escort_reward("se", X_A[None, None], Belief(mean, info), ip[None], P_O, R_O)[0]))
    assert max(abs(v) for v in vals) > 1e-4


# ---------------------------------------------------------------- gradients

def _fd_check(fun, x, grad, h=1e-6, tol=1e-5):
    for j in range(len(x)):
        e = np.zeros_like(x)
        e[j] = h
        fd = (fun(x + e) - fun(x - e)) / (2 * h)
        assert fd == pytest.approx(grad[j], rel=tol, abs=tol)


@pytest.mark.parametrize("estimator,points", [("closed", 6), ("exact", 2)])
def test_pa_reward_gradient_finite_and_correct(estimator, points):
    rng = np.random.default_rng(4)
    T, N = 4, 2
    mean, info = scene(rng, N)
    f = sym.pa_reward(T, N, estimator, points)
    U = ca.SX.sym("U", T)
    x0 = np.array([10.0, 50.0, 0.1])
    r = f(x0, U, mean.T, 1 / info, GOAL, 2.0, DT, U_MAX, P_O, R_O, R_D)
    g = ca.Function("g", [U], [ca.gradient(r, U)])
    u0 = rng.uniform(-0.4, 0.4, T)  # inside the clip range: differentiable
    grad = num(g(u0)).ravel()
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)
    _fd_check(lambda u: float(f(x0, u, mean.T, 1 / info, GOAL, 2.0, DT, U_MAX, P_O, R_O, R_D)), u0, grad)
    # the jacobian() of the Function itself evaluates finite as well
    J = f.jacobian()
    out = J(x0, u0, mean.T, 1 / info, GOAL, 2.0, DT, U_MAX, P_O, R_O, R_D, 0.0)
    assert all(np.all(np.isfinite(num(o))) for o in out)


@pytest.mark.parametrize("name", ["mi_ucb_reward", "si_reward", "se_reward"])
def test_smooth_escort_reward_gradient(name):
    rng = np.random.default_rng(6)
    T, N, B = 3, 2, 1
    mean, info, x0_E, _, X_A = _escort_inputs(rng, T, N, B)
    f = getattr(sym, name)(T, N, B, "smooth")
    U = ca.SX.sym("U", T, B)
    kw = dict(x0_E=x0_E, U_E=U, mean=mean.T, info=info, speed=V, dt=DT, u_max=U_MAX, R_S=R_S,
              sigma=SIGMA, sharpness=1.0)
    if name != "mi_ucb_reward":
        kw.update(X_A=X_A.T, P_O=P_O, r_O=R_O)
    r = f(**kw)["reward"]
    g = ca.Function("g", [U], [ca.gradient(r, U)])
    fr = ca.Function("r", [U], [r])
    u0 = rng.uniform(-0.4, 0.4, T)
    grad = num(g(u0)).ravel()
    assert np.all(np.isfinite(grad)) and np.any(grad != 0)
    _fd_check(lambda u: float(fr(u)), u0, grad, tol=1e-4)


def test_binary_entropy_gradient_finite():
    lp = ca.SX.sym("lp")
    g = ca.Function("g", [lp], [ca.gradient(sym.binary_entropy(lp), lp)])
    for x in [-1e-6, -0.1, -math.log(2), -3.0, -30.0]:
        val = float(g(x))
        assert math.isfinite(val)
        p = math.exp(x)
        # dh/dlog p = p * (log(1-p) - log p)
        assert val == pytest.approx(p * (math.log1p(-p) - x), rel=1e-6, abs=1e-12)


def test_binary_entropy_accurate_for_tiny_p():
    lp = -40.0
    p = math.exp(lp)
    ref = -p * lp - (1 - p) * math.log1p(-p)
    assert float(sym.binary_entropy(lp)) == pytest.approx(ref, rel=1e-9, abs=0)

"""The robot models of :mod:`escortopt.robots` against references written here.

The references are independent of the module: a fine fixed-step RK4 of the kinematic
bicycle's ODE (integrated piecewise at the switching time where the speed is clipped),
dense sampling of that path for the swept-arc clearance, a plain numpy loop for a robot
given as a CasADi step function, and :mod:`escortopt.dynamics` for the unicycle.
"""

import itertools
import math

import casadi as ca
import numpy as np
import pytest

from escortopt import dynamics, kernels
from escortopt.robots import Bicycle, CasadiRobot, Unicycle

# ----------------------------------------------------------------------------- references


def _beta(delta, l_f, l_r):
    return math.atan(l_r / (l_f + l_r) * math.tan(delta))


def _bicycle_rhs(z, a, beta, l_r):
    _x, _y, psi, v = z
    return np.array([v * math.cos(psi + beta), v * math.sin(psi + beta), v / l_r * math.sin(beta), a])


def _rk4(z, a, beta, l_r, T, n):
    """n RK4 steps of the bicycle ODE over [0, T] with v' = a; all n+1 states."""
    out = np.empty((n + 1, 4))
    out[0] = z
    if T <= 0.0:
        out[:] = z
        return out
    h = T / n
    for i in range(n):
        k1 = _bicycle_rhs(z, a, beta, l_r)
        k2 = _bicycle_rhs(z + 0.5 * h * k1, a, beta, l_r)
        k3 = _bicycle_rhs(z + 0.5 * h * k2, a, beta, l_r)
        k4 = _bicycle_rhs(z + h * k3, a, beta, l_r)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[i + 1] = z
    return out


def rk4_bicycle_path(state, a, delta, dt, l_f, l_r, v_max, n=2000):
    """The states along one step of the bicycle (speed clipped to [0, v_max] inside the
    step), by RK4 integrated piecewise at the switching time: v' = a while 0 < v < v_max,
    v' = 0 once the speed has reached a bound it is pushed against."""
    z = np.array(state, dtype=float)
    beta = _beta(delta, l_f, l_r)
    v0 = z[3]
    if a < 0 and v0 + a * dt < 0:
        t_switch = -v0 / a  # comes to a stop
    elif a > 0 and v0 + a * dt > v_max:
        t_switch = (v_max - v0) / a  # reaches the top speed
    else:
        return _rk4(z, a, beta, l_r, dt, n)
    n1 = round(n * t_switch / dt)
    n1 = min(max(n1, 1 if t_switch > 0 else 0), n - 1)
    first = _rk4(z, a, beta, l_r, t_switch, max(n1, 1))[: n1 + 1] if n1 > 0 else z[None]
    z = first[-1].copy()
    z[3] = 0.0 if a < 0 else v_max  # at the bound (RK4 is exact for v linear in t)
    second = _rk4(z, 0.0, beta, l_r, dt - t_switch, n - n1)
    return np.concatenate([first, second[1:]])


def rk4_bicycle(state, a, delta, dt, l_f, l_r, v_max, n=2000):
    return rk4_bicycle_path(state, a, delta, dt, l_f, l_r, v_max, n)[-1]


def dense_distance(path_xy, points):
    """Minimum distance from each point to the sample points of a path, and the largest
    gap between consecutive samples (the sampling's resolution)."""
    d = np.sqrt(((points[:, None, :] - path_xy[None, :, :]) ** 2).sum(-1)).min(axis=1)
    gap = np.linalg.norm(np.diff(path_xy, axis=0), axis=1).max()
    return d, gap


def default_bicycle(**kw):
    p = dict(l_f=0.8, l_r=0.8, delta_max=0.46, a_min=-3.0, a_max=2.0, v_max=10.0, v_start=0.0)
    p.update(kw)
    return Bicycle(**p)


def casadi_step_function(model):
    """A CasADi Function built from the model's sym_step, parameters as one vector."""
    x, u, dt = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("dt")
    p = ca.SX.sym("p", len(model.param_names))
    return ca.Function("f", [x, u, dt, p], [model.sym_step(x, u, dt, p)])


def casadi_rollout(model, x0, U, dt):
    """Positions (K, T, 2) of U (K, T, nu) stepping the CasADi twin."""
    f, pv = casadi_step_function(model), model.param_values()
    K, T = U.shape[:2]
    out = np.empty((K, T, 2))
    for k in range(K):
        x = np.asarray(x0, float)
        for t in range(T):
            x = np.asarray(f(x, U[k, t], dt, pv), float).ravel()
            out[k, t] = x[:2]
    return out


# ------------------------------------------------------------------- 1. exact step vs RK4

STEP_CASES = [
    # (state, (a, delta), dt, model kwargs)
    ((1.0, -2.0, 0.3, 5.0), (0.5, 0.0), 0.8, {}),  # straight
    ((1.0, -2.0, 0.3, 5.0), (0.0, 0.0), 0.8, {}),  # straight, a = 0
    ((0.0, 0.0, -1.2, 4.0), (1.0, 0.3), 1.0, {}),  # left
    ((0.0, 0.0, -1.2, 4.0), (1.0, -0.3), 1.0, {}),  # right
    ((3.0, 4.0, 2.0, 6.0), (-1.5, 0.46), 1.2, {}),  # full lock left, braking (no stop)
    ((3.0, 4.0, 2.0, 6.0), (-1.5, -0.46), 1.2, {}),  # full lock right
    ((5.0, 5.0, 0.1, 7.0), (0.3, 1e-7), 1.0, {}),  # tiny steering
    ((5.0, 5.0, 0.1, 7.0), (0.3, -1e-7), 1.0, {}),
    ((5.0, 5.0, 0.1, 7.0), (0.0, 1e-12), 1.0, {}),
    ((0.0, 0.0, 0.7, 3.0), (0.0, 0.25), 0.5, {}),  # a = 0, turning
    ((-2.0, 1.0, 3.0, 8.0), (1.0, 1.1), 1.5, dict(delta_max=1.2, v_max=20.0)),  # large steering
    ((-2.0, 1.0, 3.0, 8.0), (-2.0, -1.15), 2.0, dict(delta_max=1.2, v_max=20.0, l_f=1.2, l_r=0.6)),
    ((0.0, 0.0, 0.0, 9.0), (0.5, 0.4), 2.5, dict(l_f=0.5, l_r=1.1, v_max=20.0)),  # sweep beyond pi
]


@pytest.mark.parametrize("state,u,dt,kw", STEP_CASES)
def test_bicycle_step_matches_rk4(state, u, dt, kw):
    m = default_bicycle(**kw)
    a, delta = u
    assert m.a_min <= a <= m.a_max and abs(delta) <= m.delta_max
    assert 0.0 < state[3] + a * dt < m.v_max  # the speed stays inside its range
    ref = rk4_bicycle(state, a, delta, dt, m.l_f, m.l_r, m.v_max)
    got = m.step(np.array(state), np.array(u), dt)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_bicycle_step_clips_steering_and_acceleration():
    m = default_bicycle()
    state = np.array([0.0, 0.0, 0.5, 5.0])
    np.testing.assert_array_equal(m.step(state, [9.0, 2.0], 0.7), m.step(state, [m.a_max, m.delta_max], 0.7))
    np.testing.assert_array_equal(m.step(state, [-9.0, -2.0], 0.7), m.step(state, [m.a_min, -m.delta_max], 0.7))
    ref = rk4_bicycle(state, m.a_max, m.delta_max, 0.7, m.l_f, m.l_r, m.v_max)
    np.testing.assert_allclose(m.step(state, [9.0, 2.0], 0.7), ref, rtol=0, atol=1e-9)


# --------------------------------------------------------------- 2. piecewise speed clip

CLIP_CASES = [
    # (state, (a, delta), dt, expected end speed)
    ((0.0, 0.0, 0.2, 3.0), (-3.0, 0.3), 2.0, 0.0),  # stops at t* = 1 inside the step
    ((0.0, 0.0, 0.2, 3.0), (-3.0, 0.0), 2.0, 0.0),  # stops, straight
    ((1.0, 2.0, -0.5, 1.0), (-2.5, -0.46), 0.9, 0.0),  # stops at t* = 0.4
    ((0.0, 0.0, 0.2, 8.0), (2.0, 0.2), 2.0, 10.0),  # reaches v_max at t* = 1
    ((0.0, 0.0, 0.2, 8.0), (2.0, -0.46), 3.0, 10.0),  # reaches v_max at t* = 1, long step
    ((0.0, 0.0, 0.2, 8.0), (2.0, 0.0), 1.5, 10.0),
    ((4.0, -1.0, 1.0, 10.0), (1.0, 0.35), 1.3, 10.0),  # starts at v_max, a > 0
    ((4.0, -1.0, 1.0, 10.0), (2.0, 0.0), 1.3, 10.0),
    ((4.0, -1.0, 1.0, 0.0), (-1.0, 0.35), 1.3, 0.0),  # starts at rest, a < 0: stays put
    ((4.0, -1.0, 1.0, 0.0), (-3.0, 0.0), 1.3, 0.0),
]


@pytest.mark.parametrize("state,u,dt,v_end", CLIP_CASES)
def test_bicycle_speed_clipped_piecewise(state, u, dt, v_end):
    m = default_bicycle()
    a, delta = u
    ref = rk4_bicycle(state, a, delta, dt, m.l_f, m.l_r, m.v_max)
    assert ref[3] == pytest.approx(v_end, abs=1e-12)
    got = m.step(np.array(state), np.array(u), dt)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert got[3] == v_end
    # the same through the batched rollout and the compiled kernel
    U = np.array(u, float)[None, None, :]
    np.testing.assert_allclose(m.rollout(np.array(state), U, dt)[0, 1], ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.positions(np.array(state), U, dt, fast=True)[0, 0], ref[:2], rtol=0, atol=1e-9)


def test_bicycle_clipped_step_is_not_the_unclipped_one():
    """The reference would catch a model that let the speed go negative (the RK4 of the
    unclipped ODE drives backwards after the stop)."""
    m = default_bicycle()
    state, a, delta, dt = (0.0, 0.0, 0.2, 3.0), -3.0, 0.3, 2.0
    beta = _beta(delta, m.l_f, m.l_r)
    unclipped = _rk4(np.array(state), a, beta, m.l_r, dt, 2000)[-1]
    clipped = rk4_bicycle(state, a, delta, dt, m.l_f, m.l_r, m.v_max)
    assert np.linalg.norm(unclipped[:2] - clipped[:2]) > 1.0
    np.testing.assert_allclose(m.step(np.array(state), [a, delta], dt), clipped, rtol=0, atol=1e-9)


def test_multi_step_rollout_matches_rk4():
    """A whole control sequence crossing both speed bounds, step by step against RK4."""
    m = default_bicycle()
    U = np.array([[2.0, 0.3], [2.0, -0.2], [2.0, 0.46], [1.0, 0.0], [-3.0, -0.46], [-3.0, 0.1], [-3.0, 0.4],
                  [-1.0, 0.2], [2.0, -0.3], [2.0, 0.1]])
    dt = 1.5
    z = np.array([0.0, 0.0, 0.4, 6.0])
    ref = [z]
    for a, d in U:
        z = rk4_bicycle(z, a, d, dt, m.l_f, m.l_r, m.v_max, n=1000)
        ref.append(z)
    ref = np.array(ref)
    assert ref[:, 3].max() == m.v_max and ref[:, 3].min() == 0.0  # both bounds visited
    X = m.rollout(ref[0], U[None], dt)[0]
    np.testing.assert_allclose(X, ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.positions(ref[0], U[None], dt, fast=True)[0], ref[1:, :2], rtol=0, atol=1e-9)


# ------------------------------------------- 3. numpy rollout vs compiled kernel vs CasADi

def _random_inside(rng, K, T, dt, v0, m, lo, hi):
    """Controls whose speed stays strictly inside (0, v_max), steering within bounds."""
    A = rng.uniform(lo, hi, (K, T))
    D = rng.uniform(-m.delta_max, m.delta_max, (K, T))
    v = v0 + dt * np.cumsum(A, axis=1)
    assert v.min() > 0.05 and v.max() < m.v_max - 0.05
    return np.stack([A, D], axis=-1)


@pytest.mark.parametrize("seed", range(3))
def test_rollout_kernel_casadi_agree_inside_speed_range(seed):
    rng = np.random.default_rng(seed)
    m = default_bicycle(v_max=20.0)
    dt, T, K = 0.4, 15, 100
    x0 = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3), 8.0])
    U = _random_inside(rng, K, T, dt, x0[3], m, -1.0, 1.0)
    U[0, :, 1] = 0.0  # straight
    U[1, :, 1] = 1e-7  # the sinc limit
    U[2, ::2, 1] = -1e-9
    U[3, :, 1] = m.delta_max  # full lock
    ref = m.rollout(x0, U, dt)
    np.testing.assert_allclose(m.positions(x0, U, dt, fast=True), ref[:, 1:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(casadi_rollout(m, x0, U, dt), ref[:, 1:, :2], rtol=0, atol=1e-9)
    # the exported step function (parameters as separate scalars) is the same map
    f = m.step_function()
    for k in (0, 1, 3, 50):
        np.testing.assert_allclose(np.asarray(f(ref[k, 5], U[k, 5], dt, *m.param_values()), float).ravel(),
                                   ref[k, 6], rtol=0, atol=1e-9)
    # the numpy rollout is the one-step map repeated
    for k in (0, 1, 3, 50):
        x = x0
        for t in range(T):
            x = m.step(x, U[k, t], dt)
            np.testing.assert_allclose(ref[k, t + 1], x, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(2))
def test_rollout_kernel_casadi_agree_large_steps(seed):
    """|h| = k s / 2 > 0.5: the kernel's libm branch (not the polynomials)."""
    rng = np.random.default_rng(10 + seed)
    m = default_bicycle(v_max=25.0, delta_max=0.8)
    dt, T, K = 1.5, 6, 100
    x0 = np.array([0.0, 0.0, rng.uniform(-3, 3), 9.0])
    U = _random_inside(rng, K, T, dt, x0[3], m, -0.8, 0.8)
    U[:20, :, 1] = rng.choice([-1, 1], (20, T)) * rng.uniform(0.6, 0.8, (20, T))
    X = m.rollout(x0, U, dt)
    beta = np.arctan(m.l_r / (m.l_f + m.l_r) * np.tan(U[..., 1]))
    h = 0.5 * np.sin(beta) / m.l_r * (X[:, :-1, 3] * dt + 0.5 * U[..., 0] * dt * dt)
    assert (np.abs(h) > 0.5).sum() > 50 and (np.abs(h) > 1.5).any()
    assert (np.abs(h) <= 0.5).any()  # both branches
    np.testing.assert_allclose(m.positions(x0, U, dt, fast=True), X[:, 1:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(casadi_rollout(m, x0, U, dt), X[:, 1:, :2], rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_rollout_kernel_agree_clipped(seed):
    """Controls beyond the bounds, speeds hitting 0 and v_max, big and small steps."""
    rng = np.random.default_rng(20 + seed)
    m = default_bicycle()
    K, T = 100, 15
    for dt in (0.3, 1.0, 2.5):
        x0 = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-3, 3), rng.uniform(2, 8)])
        U = np.stack([rng.uniform(-6, 5, (K, T)), rng.uniform(-1.2, 1.2, (K, T))], axis=-1)
        U[0, :, 0] = 10.0  # flat out: saturates
        U[1, :, 0] = -10.0  # brakes to a stop and stays
        U[2, :, 0] = 0.0
        X = m.rollout(x0, U, dt)
        assert X[:, :, 3].min() == 0.0 and X[:, :, 3].max() == m.v_max
        np.testing.assert_array_equal(X, m.rollout(x0, m.clip(U), dt))
        np.testing.assert_allclose(m.positions(x0, U, dt, fast=True), X[:, 1:, :2], rtol=0, atol=1e-9)
        np.testing.assert_allclose(m.positions(x0, U, dt, fast=False), X[:, 1:, :2], rtol=0, atol=0)
    # a start speed outside [0, v_max] is clipped by both
    for v_start in (-2.0, 14.0):
        x0 = np.array([0.0, 0.0, 0.3, v_start])
        X = m.rollout(x0, U, 0.5)
        np.testing.assert_allclose(m.positions(x0, U, 0.5, fast=True), X[:, 1:, :2], rtol=0, atol=1e-9)
        x0c = x0.copy()
        x0c[3] = min(max(v_start, 0.0), m.v_max)
        np.testing.assert_allclose(X[:, 1:], m.rollout(x0c, U, 0.5)[:, 1:], rtol=0, atol=0)


def test_kernel_called_directly_matches():
    m = default_bicycle(l_f=1.1, l_r=0.5, delta_max=0.6, a_min=-4.0, a_max=3.0, v_max=12.0)
    rng = np.random.default_rng(7)
    U = np.stack([rng.uniform(-5, 4, (40, 12)), rng.uniform(-0.8, 0.8, (40, 12))], axis=-1)
    x0 = np.array([1.0, 2.0, 0.3, 4.0])
    P = kernels.bicycle_positions(x0, U, 0.9, 1.1, 0.5, 0.6, -4.0, 3.0, 12.0)
    assert P.shape == (40, 12, 2)
    np.testing.assert_allclose(P, m.rollout(x0, U, 0.9)[:, 1:, :2], rtol=0, atol=1e-9)


# -------------------------------------------------------------- 4. swept-arc clearance

CLEARANCE_CASES = [
    # (state, (a, delta), dt, model kwargs)
    ((0.0, 0.0, 0.3, 2.0), (2.0, 0.3), 1.5, {}),  # accelerating, left
    ((1.0, -1.0, -0.6, 4.0), (-3.0, -0.4), 2.0, {}),  # brakes to a stop, right
    ((0.0, 0.0, 1.0, 8.0), (2.0, 0.46), 2.0, {}),  # saturates, full lock
    ((0.0, 0.0, 1.0, 8.0), (2.0, 0.0), 2.0, {}),  # saturates, straight
    ((0.0, 0.0, 0.0, 9.0), (1.0, 0.46), 2.2, dict(v_max=20.0)),  # sweep beyond pi
    ((2.0, 3.0, -2.0, 10.0), (0.5, -0.46), 2.5, dict(v_max=20.0)),  # beyond a full circle
    ((0.0, 0.0, 0.5, 5.0), (0.0, 1e-7), 1.0, {}),  # (nearly) straight
    ((0.0, 0.0, 0.5, 0.0), (-1.0, 0.3), 1.0, {}),  # at rest: the path is one point
]


@pytest.mark.parametrize("state,u,dt,kw", CLEARANCE_CASES)
def test_bicycle_clearance_matches_dense_sampling(state, u, dt, kw):
    m = default_bicycle(**kw)
    a, delta = u
    path = rk4_bicycle_path(state, a, delta, dt, m.l_f, m.l_r, m.v_max, n=20000)[:, :2]
    beta = _beta(delta, m.l_f, m.l_r)
    k = math.sin(beta) / m.l_r
    th0 = state[2] + beta
    p0 = np.array(state[:2])
    rng = np.random.default_rng(int(1e6 * (abs(sum(state)) + abs(sum(u)) + dt)))
    lo, hi = path.min(axis=0) - 3.0, path.max(axis=0) + 3.0
    pts = [rng.uniform(lo, hi, (300, 2)),  # around the path, both sides
           path[rng.integers(0, len(path), 40)] + rng.normal(0, 0.05, (40, 2)),  # close to it
           path[rng.integers(0, len(path), 10)],  # on it
           p0 + 1e4 * rng.normal(size=(5, 2)),  # far away
           p0 - 2.0 * np.array([math.cos(th0), math.sin(th0)])[None]]  # behind the start
    if abs(k) > 1e-3:
        centre = p0 + (1 / k) * np.array([-math.sin(th0), math.cos(th0)])
        pts.append(centre + rng.normal(0, 0.05, (10, 2)))  # near the centre of the turn
        pts.append(centre[None])
    pts = np.concatenate(pts)
    ref, gap = dense_distance(path, pts)
    got = m.clearance(np.array(state), np.array(u), dt, pts)
    assert got.shape == (len(pts),)
    assert gap < 2e-3
    # The arc formula takes |distance to the centre| - radius: on a nearly straight arc
    # (radius 1/k up to 1e10 m) that cancellation loses about eps / |k| (2e-9 m here).
    cancel = 1e-9 + (8 * np.finfo(float).eps / abs(k) if abs(k * dt) > 0 else 0.0)
    assert np.all(ref - got >= -cancel), (ref - got).min()  # never above the true clearance
    assert np.all(ref - got <= gap + 1e-9), (ref - got).max()  # within the resolution


def test_bicycle_clearance_empty_and_clipped_controls():
    m = default_bicycle()
    state = np.array([0.0, 0.0, 0.0, 5.0])
    assert m.clearance(state, [1.0, 0.2], 1.0, np.zeros((0, 2))).shape == (0,)
    pts = np.random.default_rng(3).uniform(-10, 10, (50, 2))
    np.testing.assert_array_equal(m.clearance(state, [9.0, 3.0], 1.0, pts),
                                  m.clearance(state, [m.a_max, m.delta_max], 1.0, pts))


# --------------------------------------------------------------------- 5. the unicycle

@pytest.mark.parametrize("seed", range(3))
def test_unicycle_wraps_dynamics_exactly(seed):
    rng = np.random.default_rng(100 + seed)
    v, u_max, dt = rng.uniform(1, 5), rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.5)
    m = Unicycle(v, u_max)
    K, T = 30, 12
    U = rng.uniform(-1.5 * u_max, 1.5 * u_max, (K, T))
    U[0] = 0.0
    x0 = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-3, 3)])
    U3 = U[..., None]
    for k in range(3):
        np.testing.assert_array_equal(m.step(x0, U3[k, 0], dt), dynamics.step(x0, U[k, 0], v, dt, u_max))
        np.testing.assert_array_equal(m.step(x0, float(U[k, 1]), dt), dynamics.step(x0, U[k, 1], v, dt, u_max))
    np.testing.assert_array_equal(m.rollout(x0, U3, dt), dynamics.rollout(x0, U, v, dt, u_max))
    np.testing.assert_array_equal(m.positions(x0, U3, dt), dynamics.rollout(x0, U, v, dt, u_max)[:, 1:, :2])
    np.testing.assert_array_equal(m.positions(x0, U3, dt, fast=True), kernels.rollout_positions(x0, U, v, dt, u_max))
    pts = rng.uniform(-60, 60, (40, 2))
    for k in range(3):
        np.testing.assert_array_equal(m.clearance(x0, U3[k, 0], dt, pts),
                                      dynamics.min_distance_along_step(x0, U[k, 0], v, dt, u_max, pts))
    for T_ in (1, 7, 20):
        assert m.reach(x0, T_, dt) == v * dt * T_
    assert m.speed(x0) == v and m.start(1, 2, 3).tolist() == [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(m.lower, [-u_max])
    np.testing.assert_array_equal(m.upper, [u_max])


# ------------------------------------------------------------------------ 6. CasadiRobot

W_MAX, A_MIN, A_MAX, GAIN = 0.7, -2.0, 1.5, 0.9


def _uni_rhs_ca(z, u, g):
    return ca.vertcat(z[3] * ca.cos(z[2]), z[3] * ca.sin(z[2]), g * u[0], u[1])


def unicycle_speed_function(mx=False):
    """(state (x, y, theta, v), control (turn rate, acceleration), dt, p = [gain]) ->
    next state: one RK4 step of x' = v cos th, y' = v sin th, th' = g w, v' = a."""
    S = ca.MX if mx else ca.SX
    z, u, dt, p = S.sym("state", 4), S.sym("control", 2), S.sym("dt"), S.sym("p", 1)
    k1 = _uni_rhs_ca(z, u, p[0])
    k2 = _uni_rhs_ca(z + dt / 2 * k1, u, p[0])
    k3 = _uni_rhs_ca(z + dt / 2 * k2, u, p[0])
    k4 = _uni_rhs_ca(z + dt * k3, u, p[0])
    return ca.Function("uni_speed", [z, u, dt, p], [z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)],
                       ["state", "control", "dt", "p"], ["next_state"])


def _uni_rhs_np(z, u, g):
    return np.array([z[3] * math.cos(z[2]), z[3] * math.sin(z[2]), g * u[0], u[1]])


def uni_step_np(z, u, dt, g):
    k1 = _uni_rhs_np(z, u, g)
    k2 = _uni_rhs_np(z + dt / 2 * k1, u, g)
    k3 = _uni_rhs_np(z + dt / 2 * k2, u, g)
    k4 = _uni_rhs_np(z + dt * k3, u, g)
    return z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def make_casadi_robot(fn=None, **kw):
    args = dict(lower=[-W_MAX, A_MIN], upper=[W_MAX, A_MAX], params=[GAIN], start_extra=[2.0], max_speed=6.0)
    args.update(kw)
    return CasadiRobot(unicycle_speed_function() if fn is None else fn, **args)


@pytest.mark.parametrize("mx", [False, True])
def test_casadi_robot_rollout_matches_numpy_loop(mx):
    m = make_casadi_robot(unicycle_speed_function(mx))
    assert m.nx == 4 and m.nu == 2 and len(m.param_names) == 1
    rng = np.random.default_rng(5)
    K, T, dt = 40, 10, 0.6
    U = np.stack([rng.uniform(-1.5, 1.5, (K, T)), rng.uniform(-3, 3, (K, T))], axis=-1)  # some clipped
    x0 = np.array([3.0, -4.0, 0.8, 2.5])
    X = m.rollout(x0, U, dt)
    assert X.shape == (K, T + 1, 4)
    Uc = np.stack([np.clip(U[..., 0], -W_MAX, W_MAX), np.clip(U[..., 1], A_MIN, A_MAX)], axis=-1)
    ref = np.empty_like(X)
    for k in range(K):
        z = x0.copy()
        ref[k, 0] = z
        for t in range(T):
            z = uni_step_np(z, Uc[k, t], dt, GAIN)
            ref[k, t + 1] = z
    np.testing.assert_allclose(X, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.positions(x0, U, dt), ref[:, 1:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.positions(x0, U, dt, fast=True), ref[:, 1:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.step(x0, U[0, 0], dt), ref[0, 1], rtol=0, atol=1e-12)
    # a second batch size and horizon through the cache, and back
    np.testing.assert_allclose(m.rollout(x0, U[:3, :4], dt), ref[:3, :5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.rollout(x0, U, dt), ref, rtol=0, atol=1e-12)
    # the symbolic twin
    np.testing.assert_allclose(np.asarray(m.sym_step(x0, Uc[0, 0], dt, m.param_values()), float).ravel(),
                               ref[0, 1], rtol=0, atol=1e-12)
    assert m.start(1.0, 2.0, 0.5).tolist() == [1.0, 2.0, 0.5, 2.0]
    assert m.reach(x0, 5, dt) == pytest.approx(6.0 * dt * 5)


def _dense_unicycle_path(z, u, dt, n):
    h = dt / n
    out = np.empty((n + 1, 2))
    out[0] = z[:2]
    for i in range(n):
        z = uni_step_np(z, u, h, GAIN)
        out[i + 1] = z[:2]
    return out


@pytest.mark.parametrize("u", [(0.5, 1.0), (-0.7, -1.5), (0.0, 0.5), (0.7, 0.0)])
def test_casadi_robot_clearance_within_substep_travel(u):
    substeps = 20
    m = make_casadi_robot(substeps=substeps)
    state, dt = np.array([1.0, 1.0, 0.4, 3.0]), 2.0
    u = np.array(u)
    path = _dense_unicycle_path(state.copy(), u, dt, 20000)
    rng = np.random.default_rng(11)
    lo, hi = path.min(axis=0) - 2.0, path.max(axis=0) + 2.0
    pts = np.concatenate([rng.uniform(lo, hi, (300, 2)), path[rng.integers(0, len(path), 20)],
                          state[None, :2] + 500.0 * rng.normal(size=(3, 2))])
    ref, gap = dense_distance(path, pts)
    got = m.clearance(state, u, dt, pts)
    v_top = max(state[3], state[3] + u[1] * dt)
    travel = v_top * dt / substeps
    assert np.abs(got - ref).max() <= travel + gap
    # and clearly better than just the end points would be (the check sees the whole step)
    ends = np.minimum(np.linalg.norm(pts - path[0], axis=1), np.linalg.norm(pts - path[-1], axis=1))
    assert (ends - ref).max() > 2 * (travel + gap)
    assert m.clearance(state, u, dt, np.zeros((0, 2))).shape == (0,)
    # exactly: the distance to the polyline through the model's own sub-step points
    z, corners = state.copy(), [state[:2].copy()]
    for _ in range(substeps):
        z = uni_step_np(z, u, dt / substeps, GAIN)
        corners.append(z[:2])
    corners = np.array(corners)
    poly = np.full(len(pts), np.inf)
    for a, b in itertools.pairwise(corners):
        seg = b - a
        t = np.clip((pts - a) @ seg / max(seg @ seg, 1e-300), 0.0, 1.0)
        poly = np.minimum(poly, np.linalg.norm(pts - (a + t[:, None] * seg), axis=1))
    np.testing.assert_allclose(got, poly, rtol=0, atol=1e-9)
    # more sub-steps: closer to the dense reference (the chords' sagitta shrinks)
    fine = make_casadi_robot(substeps=200).clearance(state, u, dt, pts)
    assert np.abs(fine - ref).max() <= v_top * dt / 200 + gap
    if u[0] != 0.0:
        assert np.abs(fine - ref).max() < np.abs(got - ref).max()


def test_casadi_robot_bad_constructions():
    z, u, dt, p = ca.SX.sym("z", 4), ca.SX.sym("u", 2), ca.SX.sym("dt"), ca.SX.sym("p", 1)
    two_in = ca.Function("f", [z, u], [z])
    five_in = ca.Function("f", [z, u, dt, p, ca.SX.sym("q")], [z])
    two_out = ca.Function("f", [z, u, dt], [z, z])
    z2 = ca.SX.sym("z", 2)
    small_state = ca.Function("f", [z2, u, dt], [z2 + dt * u])
    resize = ca.Function("f", [z, u, dt], [z[:3]])
    bounds = dict(lower=[-1, -1], upper=[1, 1])
    for fn in (two_in, five_in, two_out):
        with pytest.raises(ValueError, match="inputs"):
            CasadiRobot(fn, start_extra=[0.0], **bounds)
    with pytest.raises(ValueError, match="maps 2 states"):
        CasadiRobot(small_state, **bounds)
    with pytest.raises(ValueError, match="maps 4 states to 3"):
        CasadiRobot(resize, start_extra=[0.0], **bounds)
    good = unicycle_speed_function()
    for params in ([], [1.0, 2.0]):
        with pytest.raises(ValueError, match="parameters"):
            CasadiRobot(good, params=params, start_extra=[0.0], **bounds)
    no_params = ca.Function("f", [z, u, dt], [z])
    with pytest.raises(ValueError, match="parameters"):
        CasadiRobot(no_params, params=[1.0], start_extra=[0.0], **bounds)
    for extra in ([], [1.0, 2.0]):
        with pytest.raises(ValueError, match="start_extra"):
            CasadiRobot(good, params=[1.0], start_extra=extra, **bounds)
    # the good ones build
    CasadiRobot(good, params=[1.0], start_extra=[0.0], **bounds)
    CasadiRobot(no_params, start_extra=[0.0], **bounds)


def test_casadi_robot_without_params_and_three_states():
    z, u, dt = ca.SX.sym("z", 3), ca.SX.sym("u", 1), ca.SX.sym("dt")
    fn = ca.Function("uni", [z, u, dt], [z + dt * ca.vertcat(2.0 * ca.cos(z[2]), 2.0 * ca.sin(z[2]), u[0])])
    m = CasadiRobot(fn, lower=[-0.5], upper=[0.5])
    U = np.random.default_rng(0).uniform(-1, 1, (5, 6, 1))
    x0 = np.array([0.0, 1.0, 0.2])
    X = m.rollout(x0, U, 0.3)
    for k in range(5):
        zz = x0.copy()
        for t in range(6):
            w = min(max(U[k, t, 0], -0.5), 0.5)
            zz = zz + 0.3 * np.array([2.0 * math.cos(zz[2]), 2.0 * math.sin(zz[2]), w])
            np.testing.assert_allclose(X[k, t + 1], zz, rtol=0, atol=1e-12)
    assert m.reach(x0, 4, 0.3) == math.inf and math.isnan(m.speed(x0))


def test_casadi_robot_load(tmp_path):
    fn = unicycle_speed_function()
    path = tmp_path / "robot.casadi"
    fn.save(str(path))
    m = CasadiRobot.load(str(path), lower=[-W_MAX, A_MIN], upper=[W_MAX, A_MAX], params=[GAIN], start_extra=[2.0])
    m2 = CasadiRobot.load(path, lower=[-W_MAX, A_MIN], upper=[W_MAX, A_MAX], params=[GAIN], start_extra=[2.0])
    ref = make_casadi_robot()
    U = np.random.default_rng(1).uniform(-1, 1, (8, 5, 2))
    x0 = np.array([0.0, 0.0, 0.1, 2.0])
    np.testing.assert_array_equal(m.rollout(x0, U, 0.5), ref.rollout(x0, U, 0.5))
    np.testing.assert_array_equal(m2.rollout(x0, U, 0.5), ref.rollout(x0, U, 0.5))
    assert m.nx == 4 and m.nu == 2 and m.param_values().tolist() == [GAIN]
    with pytest.raises(ValueError):
        CasadiRobot.load(str(path), lower=[-1, -1], upper=[1, 1], params=[], start_extra=[2.0])


# ------------------------------------------------------------------------- 7. reach

@pytest.mark.parametrize("v0", [0.0, 3.0, 9.5, 10.0])
def test_bicycle_reach_is_an_upper_bound(v0):
    m = default_bicycle()
    rng = np.random.default_rng(int(v0 * 10))
    K, T = 200, 12
    for dt in (0.3, 1.0):
        x0 = np.array([5.0, -3.0, rng.uniform(-3, 3), v0])
        U = np.stack([rng.uniform(-4, 3, (K, T)), rng.uniform(-0.6, 0.6, (K, T))], axis=-1)
        U[:50, :, 0] = rng.uniform(1.5, 2.0, (50, T))  # mostly flat out
        U[50:60, :, 1] = rng.uniform(-0.02, 0.02, (10, T))  # nearly straight
        U[60, :, :] = [m.a_max, 0.0]
        for fast in (False, True):
            P = m.positions(x0, U, dt, fast=fast)
            d = np.linalg.norm(P - x0[:2], axis=-1)  # (K, T)
            for t_ in range(1, T + 1):
                assert d[:, :t_].max() <= m.reach(x0, t_, dt) + 1e-9
        # full acceleration straight ahead attains it, at every horizon
        Ustraight = np.broadcast_to([m.a_max, 0.0], (1, T, 2))
        P = m.positions(x0, Ustraight, dt)
        for t_ in range(1, T + 1):
            # independent path length: speed rises at a_max until v_max
            tt = t_ * dt
            ts = (m.v_max - v0) / m.a_max
            L = v0 * tt + 0.5 * m.a_max * tt**2 if tt <= ts else v0 * ts + 0.5 * m.a_max * ts**2 + m.v_max * (tt - ts)
            assert m.reach(x0, t_, dt) == pytest.approx(L, abs=1e-9)
            assert np.linalg.norm(P[0, t_ - 1] - x0[:2]) == pytest.approx(m.reach(x0, t_, dt), abs=1e-9)


# ------------------------------------------------------------------ 8. turning radius

def test_bicycle_turning_radius():
    for l_f, l_r, dm in ((0.8, 0.8, 0.46), (1.2, 0.6, 0.5), (0.5, 1.5, 0.3)):
        m = default_bicycle(l_f=l_f, l_r=l_r, delta_max=dm)
        k = math.sin(math.atan(l_r / (l_f + l_r) * math.tan(dm))) / l_r
        assert m.turning_radius == pytest.approx(1 / k, rel=1e-12)
        # a full-lock circle has that radius: RK4 over a quarter turn, distance from centre
        v, dt = 3.0, (math.pi / 2) / (k * 3.0)
        z = rk4_bicycle((0.0, 0.0, 0.0, v), 0.0, dm, dt, l_f, l_r, 100.0, n=2000)
        beta = _beta(dm, l_f, l_r)
        centre = m.turning_radius * np.array([-math.sin(beta), math.cos(beta)])
        assert np.linalg.norm(z[:2] - centre) == pytest.approx(m.turning_radius, abs=1e-9)
    m = default_bicycle()
    assert m.turning_radius == pytest.approx(3.33, abs=0.01)
    assert 3.32 < m.turning_radius < 3.34


# ------------------------------------------------------------------ 9. a user's robot in an episode


def _counter_robot_file(path, nan_from: float | None = None, gain: float = 2.0):
    """A unicycle at ``gain`` m/s with a clock as its 4th state; from the clock ``nan_from`` on
    its step returns NaN (a square root of a negative number)."""
    x, u, dt = ca.SX.sym("state", 4), ca.SX.sym("control", 1), ca.SX.sym("dt")
    y = x[1] + gain * dt * ca.sin(x[2])
    if nan_from is not None:
        y = y + 1e-12 * ca.sqrt(nan_from - 0.5 - x[3])
    nxt = ca.vertcat(x[0] + gain * dt * ca.cos(x[2]), y, x[2] + dt * u[0], x[3] + dt)
    ca.Function("clock_unicycle", [x, u, dt], [nxt]).save(str(path))
    return str(path)


def _casadi_pa_config(step_file, time_limit=6.0, **robot):
    from escortopt.params import Config

    return Config.from_dict({
        "method": "blind", "escorts": 0, "task": {"time_limit": time_limit}, "planner": {"horizon": 4, "rounds": 1},
        "solvers": {"cem": {"samples": 16, "elites": 4, "iterations": 1}},
        "robots": {"pa": {"model": "casadi", "step_file": step_file, "control_lower": [-0.6],
                          "control_upper": [0.6], "start_extra": [0.0], **robot}}})


def test_a_robot_step_that_returns_nan_stops_the_episode_naming_robot_and_step(tmp_path):
    from escortopt.params import ConfigError
    from escortopt.simulation import NonFiniteState, run_episode
    from escortopt.solvers import team_planner

    cfg = _casadi_pa_config(_counter_robot_file(tmp_path / "robot.casadi", nan_from=3.0), max_speed=2.0)
    with pytest.raises(NonFiniteState) as exc:
        run_episode(cfg, team_planner("cem"))
    msg = str(exc.value)
    assert isinstance(exc.value, ConfigError)  # bad input, found when the robot first steps
    assert msg.startswith("robots.pa.step_file ") and "robot 0 (pa)" in msg and "step 3 (t = 3 s)" in msg, msg
    assert "non-finite" in msg and "nan" in msg and "\n" not in msg, msg


def test_a_nan_robot_is_one_line_from_the_command_line_and_writes_no_episode(tmp_path, capsys):
    from escortopt.studies.cli import main

    step = _counter_robot_file(tmp_path / "robot.casadi", nan_from=3.0)
    config = tmp_path / "c.toml"
    config.write_text(f'method = "blind"\n[task]\ntime_limit = 6.0\n[planner]\nhorizon = 4\nrounds = 1\n'
                      f'[solvers.cem]\nsamples = 16\nelites = 4\niterations = 1\n'
                      f'[robots.pa]\nmodel = "casadi"\nstep_file = "{step}"\ncontrol_lower = [-0.6]\n'
                      f'control_upper = [0.6]\nstart_extra = [0.0]\n')
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: robots.pa.step_file ") and "non-finite" in err and err.count("\n") == 1, err
    assert not (tmp_path / "out" / "episode.json").exists()


def test_an_episode_of_a_robot_without_a_speed_is_valid_json(tmp_path):
    """Its speed is unknown (no speed_index, no max_speed): null in the record, not NaN."""
    import json

    from escortopt.simulation import run_episode
    from escortopt.solvers import team_planner

    cfg = _casadi_pa_config(_counter_robot_file(tmp_path / "robot.casadi"), time_limit=3.0)
    data = run_episode(cfg, team_planner("cem")).to_dict()
    assert data["record"]["speeds"] == [[None]] * 3
    json.loads(json.dumps(data, allow_nan=False))


def test_an_edited_robot_file_is_the_new_robot(tmp_path):
    """The model is read from the file's content: after an edit the same path gives the new robot."""
    from escortopt.robots import robot_model

    path = tmp_path / "robot.casadi"
    x0, u = np.array([0.0, 0.0, 0.0, 0.0]), np.array([0.0])
    _counter_robot_file(path, gain=2.0)
    first = robot_model(_casadi_pa_config(str(path)).robots.pa)
    np.testing.assert_allclose(first.step(x0, u, 1.0)[:2], [2.0, 0.0])
    _counter_robot_file(path, gain=3.0)
    again = robot_model(_casadi_pa_config(str(path)).robots.pa)
    np.testing.assert_allclose(again.step(x0, u, 1.0)[:2], [3.0, 0.0])


def test_a_study_run_of_a_robot_without_a_speed_is_an_ok_record(tmp_path):
    """Its PA speeds are unknown: None in the study record (JSON has no NaN), not an error."""
    from escortopt.studies.sweep import Study, run_one

    cfg = _casadi_pa_config(_counter_robot_file(tmp_path / "robot.casadi"), time_limit=3.0)
    rec = run_one(Study("speedless", cfg, axes={"method": ["blind"]}, envs=1).runs()[0].to_dict())
    assert rec["status"] == "ok", rec.get("error")
    assert rec["pa_speed_min"] is None and rec["pa_speed_mean"] is None
    from escortopt.studies.store import ResultStore

    ResultStore(tmp_path / "results.jsonl").append(rec)  # storable as it is

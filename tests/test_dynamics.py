"""escortopt.dynamics against independent integrations of the unicycle.

References are written here, not taken from the module: a fine fixed-step RK4 of
x' = v cos(th), y' = v sin(th), th' = u, and the closed-form circular arc
x(s) = x0 + (v/u)(sin(th0 + u s) - sin th0), y(s) = y0 - (v/u)(cos(th0 + u s) - cos th0).
"""

import zlib

import numpy as np
import pytest

from escortopt import dynamics


def rk4(state, u, v, dt, n=1000):
    """Fixed-step RK4 over one period with the turn rate held at u (no clipping here)."""
    def f(s):
        return np.array([v * np.cos(s[2]), v * np.sin(s[2]), u])

    s = np.array(state, dtype=float)
    h = dt / n
    for _ in range(n):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def arc_points(state, u, v, dt, n=20_000):
    """n+1 points of the exact path of one step (closed-form circle / segment)."""
    x, y, th = state
    s = np.linspace(0.0, dt, n + 1)
    if abs(u) * dt > 1e-3:
        return np.stack([x + v / u * (np.sin(th + u * s) - np.sin(th)),
                         y - v / u * (np.cos(th + u * s) - np.cos(th))], -1)
    # nearly straight: the same circle with the differences of sines/cosines written by
    # the half-angle identities (no cancellation); sin(a)/a by its Taylor series
    a = 0.5 * u * s
    chord = v * s * (1 - a**2 / 6 + a**4 / 120)
    return np.stack([x + chord * np.cos(th + a), y + chord * np.sin(th + a)], -1)


# (state, u, v, dt, u_max): u=0, both signs, tiny rates, large sweeps, wrapped headings
STEP_CASES = [
    ((0.0, 0.0, 0.0), 0.0, 2.0, 1.0, 0.6),
    ((10.0, 50.0, 0.3), 0.4, 2.0, 1.0, 0.6),
    ((10.0, 50.0, -2.0), -0.55, 4.0, 1.0, 0.6),
    ((-3.0, 7.0, 9.0), 1e-7, 4.0, 1.0, 0.6),
    ((1.0, 2.0, -7.5), -3e-5, 4.0, 2.0, 0.6),
    ((5.0, 5.0, 1.0), 2.5, 3.0, 2.0, 3.0),   # sweep 5 rad
    ((0.0, 0.0, 3.1), -4.0, 1.0, 2.0, 5.0),  # sweep -8 rad (> one turn)
    ((2.0, -1.0, 0.0), 0.3, 2.0, 0.1, 0.6),
]


@pytest.mark.parametrize("state,u,v,dt,u_max", STEP_CASES)
def test_step_matches_fine_rk4(state, u, v, dt, u_max):
    got = dynamics.step(np.array(state), np.array(u), v, dt, u_max)
    ref = rk4(state, u, v, dt)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


def test_step_random_against_rk4():
    rng = np.random.default_rng(11)
    for _ in range(10):
        state = rng.uniform([-50, -50, -10], [50, 50, 10])
        v, dt, u_max = rng.uniform(0.5, 5), rng.uniform(0.1, 2.0), rng.uniform(0.2, 2.0)
        u = rng.uniform(-u_max, u_max)
        got = dynamics.step(state, np.array(u), v, dt, u_max)
        np.testing.assert_allclose(got, rk4(state, u, v, dt), rtol=0, atol=1e-9)


def test_step_zero_turn_is_straight_line():
    rng = np.random.default_rng(1)
    states = rng.uniform([-20, -20, -4], [20, 20, 4], size=(50, 3))
    v, dt = 2.0, 1.5
    got = dynamics.step(states, np.zeros(50), v, dt, 0.6)
    ref = np.stack([states[:, 0] + v * dt * np.cos(states[:, 2]),
                    states[:, 1] + v * dt * np.sin(states[:, 2]),
                    states[:, 2]], -1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    # the distance travelled is exactly v dt for any turn rate (the arc length)
    u = rng.uniform(-0.6, 0.6, size=50)
    nxt = dynamics.step(states, u, v, dt, 0.6)
    chord = np.linalg.norm(nxt[:, :2] - states[:, :2], axis=1)
    a = 0.5 * u * dt
    np.testing.assert_allclose(chord, v * dt * np.abs(np.sin(a) / a), rtol=1e-12)


def test_step_batched_matches_scalar():
    rng = np.random.default_rng(2)
    states = rng.uniform([-20, -20, -4], [20, 20, 4], size=(4, 6, 3))
    u = rng.uniform(-1, 1, size=(4, 6))
    got = dynamics.step(states, u, 3.0, 0.7, 0.8)
    assert got.shape == (4, 6, 3)
    for idx in np.ndindex(4, 6):
        np.testing.assert_allclose(got[idx], rk4(states[idx], np.clip(u[idx], -0.8, 0.8), 3.0, 0.7),
                                   rtol=0, atol=1e-9)


@pytest.mark.parametrize("u", [0.61, 2.0, 100.0, -0.7, -50.0])
def test_step_clips_turn_rate(u):
    state = np.array([1.0, -2.0, 0.4])
    u_max = 0.6
    got = dynamics.step(state, np.array(u), 2.0, 1.0, u_max)
    ref = rk4(state, np.sign(u) * u_max, 2.0, 1.0)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert abs(got[2] - state[2]) == pytest.approx(u_max * 1.0, abs=1e-15)


def test_rollout_equals_repeated_step_and_rk4():
    rng = np.random.default_rng(3)
    K, T, v, dt, u_max = 5, 12, 4.0, 1.0, 0.6
    x0 = rng.uniform([0, 0, -3], [100, 100, 3], size=(K, 3))
    U = rng.uniform(-1.0, 1.0, size=(K, T))  # some beyond u_max: clipped
    U[0] = 0.0
    U[1, ::2] = 1e-8
    X = dynamics.rollout(x0, U, v, dt, u_max)
    assert X.shape == (K, T + 1, 3)
    np.testing.assert_array_equal(X[:, 0], x0)
    s = x0.copy()
    for t in range(T):
        s = dynamics.step(s, U[:, t], v, dt, u_max)
        np.testing.assert_allclose(X[:, t + 1], s, rtol=0, atol=1e-10)
    # and against RK4 of the clipped controls for one row (independent of step)
    s = x0[2].copy()
    for t in range(T):
        s = rk4(s, float(np.clip(U[2, t], -u_max, u_max)), v, dt, n=300)
        np.testing.assert_allclose(X[2, t + 1], s, rtol=0, atol=1e-8)


def test_rollout_broadcasts_single_start_state():
    rng = np.random.default_rng(4)
    U = rng.uniform(-0.6, 0.6, size=(3, 7))
    x0 = np.array([10.0, 50.0, 0.0])
    X = dynamics.rollout(x0, U, 2.0, 1.0, 0.6)
    X3 = dynamics.rollout(np.tile(x0, (3, 1)), U, 2.0, 1.0, 0.6)
    np.testing.assert_array_equal(X, X3)
    # speed is constant: consecutive positions are one arc of length v dt apart
    assert np.all(np.linalg.norm(np.diff(X[:, :, :2], axis=1), axis=-1) <= 2.0 + 1e-12)


def _dense_min(state, u, v, dt, u_max, pts):
    uc = float(np.clip(u, -u_max, u_max))
    arc = arc_points(state, uc, v, dt)
    return np.sqrt(((pts[:, None, :] - arc[None]) ** 2).sum(-1).min(1)), arc


def _points_around(rng, state, u, v, dt, u_max):
    """Random points: near the arc inside/outside, near the centre, far, and on the arc."""
    uc = float(np.clip(u, -u_max, u_max))
    arc = arc_points(state, uc, v, dt, n=200)
    pts = [rng.uniform(-3 * v * dt, 3 * v * dt, size=(20, 2)) + np.array(state[:2])]
    # points offset along the local normal of the arc: both sides (inside / outside)
    idx = rng.integers(0, len(arc), size=20)
    th = state[2] + uc * np.linspace(0, dt, 201)[idx]
    normal = np.stack([-np.sin(th), np.cos(th)], -1)
    off = rng.uniform(-2.0, 2.0, size=(20, 1))
    pts.append(arc[idx] + off * normal)
    pts.append(arc[rng.integers(0, len(arc), size=5)])  # on the arc
    if uc != 0.0 and abs(v / uc) < 1e3:
        centre = np.array(state[:2]) + v / uc * np.array([-np.sin(state[2]), np.cos(state[2])])
        pts.append(centre + rng.normal(0, 0.2, size=(3, 2)))
        pts.append(centre[None])
    return np.concatenate(pts)


MIN_DIST_CASES = [
    ((0.0, 0.0, 0.0), 0.0, 2.0, 1.0, 0.6),
    ((10.0, 50.0, 0.7), 0.5, 4.0, 1.0, 0.6),
    ((10.0, 50.0, 2.0), -0.5, 4.0, 1.0, 0.6),
    ((3.0, -4.0, -2.5), 1.5, 2.0, 1.0, 0.6),    # clipped to 0.6
    ((3.0, -4.0, 8.0), -1.5, 2.0, 1.0, 0.6),    # clipped to -0.6, wrapped heading
    ((0.0, 0.0, 1.0), 2.0, 2.0, 2.0, 3.0),      # sweep 4 rad (> pi)
    ((0.0, 0.0, -1.0), -2.5, 2.0, 2.0, 3.0),    # sweep -5 rad
    ((0.0, 0.0, 0.2), 4.0, 2.0, 2.0, 5.0),      # sweep 8 rad (> 2 pi): a full circle
    ((5.0, 5.0, 0.3), 1e-6, 4.0, 1.0, 0.6),     # nearly straight
    ((5.0, 5.0, 0.3), -1e-10, 4.0, 1.0, 0.6),   # straight branch
]


@pytest.mark.parametrize("state,u,v,dt,u_max", MIN_DIST_CASES)
def test_min_distance_along_step_matches_dense_sampling(state, u, v, dt, u_max):
    rng = np.random.default_rng(zlib.crc32(repr((state, u)).encode()))
    pts = _points_around(rng, state, u, v, dt, u_max)
    got = dynamics.min_distance_along_step(np.array(state), u, v, dt, u_max, pts)
    ref, arc = _dense_min(state, u, v, dt, u_max, pts)
    assert got.shape == (len(pts),)
    # the exact minimum is never above a sampled one, and sampling is fine (spacing ~ 1e-4 m)
    assert np.all(got <= ref + 1e-9), np.max(got - ref)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-3)
    # never above the end-point distances
    ends = np.minimum(np.linalg.norm(pts - arc[0], axis=1), np.linalg.norm(pts - arc[-1], axis=1))
    assert np.all(got <= ends + 1e-12)


def test_min_distance_along_step_random():
    rng = np.random.default_rng(5)
    for _ in range(15):
        state = tuple(rng.uniform([-30, -30, -7], [30, 30, 7]))
        u_max = rng.uniform(0.2, 2.0)
        u = rng.choice([0.0, rng.uniform(-1.5 * u_max, 1.5 * u_max)])
        v, dt = rng.uniform(0.5, 5.0), rng.uniform(0.2, 2.0)
        pts = _points_around(rng, state, u, v, dt, u_max)
        got = dynamics.min_distance_along_step(np.array(state), u, v, dt, u_max, pts)
        ref, arc = _dense_min(state, u, v, dt, u_max, pts)
        assert np.all(got <= ref + 1e-9)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-3)
        ends = np.minimum(np.linalg.norm(pts - arc[0], axis=1), np.linalg.norm(pts - arc[-1], axis=1))
        assert np.all(got <= ends + 1e-12)


def test_min_distance_sees_the_middle_of_the_arc():
    """A point at the arc's middle is at distance 0 while both end points are far."""
    state = np.array([0.0, 0.0, 0.0])
    v, dt, u = 4.0, 2.0, 0.6
    mid = arc_points(tuple(state), u, v, dt, n=2)[1]
    got = dynamics.min_distance_along_step(state, u, v, dt, 0.6, mid[None])
    assert got[0] < 1e-9
    assert np.linalg.norm(mid) > 3.0


def test_min_distance_empty_points():
    out = dynamics.min_distance_along_step(np.zeros(3), 0.1, 2.0, 1.0, 0.6, np.zeros((0, 2)))
    assert out.shape == (0,)


@pytest.mark.parametrize("u", [0.0, 1e-5, 0.5, -0.5, -3.0])
def test_arc_reference_matches_rk4(u):
    """The dense-sampling reference itself is the RK4 path (checks the test's own helper)."""
    state, v, dt = (1.0, 2.0, 0.7), 3.0, 1.5
    arc = arc_points(state, u, v, dt, n=4)
    for k, frac in enumerate(np.linspace(0, 1, 5)):
        ref = rk4(state, u, v, dt * frac, n=400) if frac > 0 else np.array(state)
        np.testing.assert_allclose(arc[k], ref[:2], rtol=0, atol=1e-9)
